"""Failure diagnosis: each cause is found when it is the one planted."""
import numpy as np

from hip_lite.core.scales import FRAMES_PER_SUBGOAL as T
from hip_lite.envs.oracle import oracle_states
from hip_lite.envs.robot import actions_from_states
from hip_lite.planners import OraclePlanner, SubgoalPlan
from hip_lite.planners.diagnosis import DiagnosedPlanner, failure_cause
from hip_lite.planners.episodes import run_episode


class StandStill(OraclePlanner):
    """Names a subgoal (the oracle's, or a wrong one) but does not move."""

    def __init__(self, wrong: bool = False):
        super().__init__()
        self.name, self.wrong = "stand-still", wrong

    def plan(self, obs, timer):
        subgoal = self.env.next_subgoal()
        if self.wrong:
            subgoal = [w for w in self.env.domain.plan_of(self.task) if w != subgoal][-1]
        return SubgoalPlan(subgoal, np.zeros((T - 1, 7)))


class FakeInverseDynamics:
    """Ignores the video: zeros (bad actions), or the oracle's actions from the env's current state."""

    def __init__(self, env=None):
        self.env = env

    def predict_actions(self, video):
        if self.env is None:
            return np.zeros((len(video) - 1, 7))
        return actions_from_states(oracle_states(self.env, self.env.next_subgoal(), len(video)))


def _episode(domain, env, planner):
    task = domain.sample_tasks("unseen", 1, 0)[0]
    diagnosed = DiagnosedPlanner(planner)
    result = run_episode(domain, env, diagnosed, task)
    return result, diagnosed.finish()


def test_the_oracle_has_nothing_to_diagnose(paint_block):
    with paint_block.make_env() as env:
        result, steps = _episode(paint_block, env, OraclePlanner())
    assert result.success == 1.0 and all(s.achieved and s.plan.subgoal == s.oracle_subgoal for s in steps)
    assert result.progress == 1.0


def test_a_plan_that_does_not_move_completes_no_subgoal(paint_block):
    with paint_block.make_env() as env:
        result, _ = _episode(paint_block, env, StandStill())
    assert result.subgoals and not any(result.completed)   # the premise of notebook 05's ci floor
    assert result.progress == 0.0


def test_each_planted_cause_is_found(paint_block):
    with paint_block.make_env() as env:
        _, steps = _episode(paint_block, env, StandStill(wrong=True))
        assert failure_cause(env, steps, FakeInverseDynamics(), T) == ("wrong subgoal", 0)
        _, steps = _episode(paint_block, env, StandStill())
        assert failure_cause(env, steps, FakeInverseDynamics(), T) == ("bad actions", 0)
        _, steps = _episode(paint_block, env, StandStill())   # a snapshot can be restored once: run again
        final = env.state()
        assert failure_cause(env, steps, FakeInverseDynamics(env), T) == ("bad video", 0)
        assert np.allclose(env.state(), final)   # the diagnosis leaves the final state as it was
