"""Table 1's baselines: the closed loop that runs their policies."""
import numpy as np

from hip_lite.core.timing import Timer
from hip_lite.planners import ClosedLoopPlan


def test_a_closed_loop_plan_asks_its_policy_on_each_new_frame(paint_block, paint_env):
    """Chunks of 4 actions over a subgoal's 15 steps: asked 4 times, each with the frame the last chunk ended on."""
    obs = paint_env.reset(paint_block.sample_tasks("unseen", 1, 0)[0])
    seen = []

    def act(frame):
        seen.append(frame)
        return np.zeros((4, 7))

    plan = ClosedLoopPlan("place white block in red bowl", act=act, steps=15)
    timer = Timer()
    frames, states = plan.execute(paint_env, obs, timer, record=True)
    assert len(frames) == len(states) == 16 and plan.actions.shape == (15, 7)
    assert [id(f) for f in seen] == [id(frames[i]) for i in (0, 4, 8, 12)]
    assert timer.summary()["action_planning"]["calls"] == 4
