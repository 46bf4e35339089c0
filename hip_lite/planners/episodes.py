"""One closed-loop episode (Algorithm 1's outer loop): plan a subgoal, execute it, observe."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.core.timing import Timer
from hip_lite.envs.base import Domain, TabletopEnv
from hip_lite.envs.clips import Clip
from hip_lite.envs.oracle import accepts_next
from hip_lite.planners.base import Planner


@dataclass
class EpisodeResult:
    goal: str
    success: float
    subgoals: list[str]
    completed: list[bool]       # per subgoal: its effect holds after its plan ran and did not before
    progress: float             # fraction of the oracle's plan for the task reached (see `run_episode`)
    timer: Timer
    clips: list[Clip] = field(default_factory=list)
    valid: list[bool] | None = None   # per subgoal, when judged: a step the oracle would have taken from there
    recoverable: list[bool] | None = None   # per subgoal, when judged: some step of the plan was valid from there

    def as_dict(self) -> dict:
        judged = {} if self.valid is None else {"valid": self.valid, "recoverable": self.recoverable}
        return {"goal": self.goal, "success": self.success, "subgoals": self.subgoals,
                "completed": self.completed, **judged, "progress": self.progress, "timing": self.timer.summary()}


def run_episode(domain: Domain, env: TabletopEnv, planner: Planner, task, record: bool = False,
                judge: bool = False) -> EpisodeResult:
    """Run `planner` on `task` until success, the planner stops, or the subgoal budget is spent.

    Besides success, the episode's `progress`: the fraction of the oracle's plan for the task whose
    subgoals held after some executed plan and not at the start, a partial credit that tells planners
    apart when few tasks succeed (kitchen-tasks' success is already such a fraction). With `judge`, each
    chosen subgoal is also judged before its plan runs: would the oracle take it as a next step from that
    scene (`oracle.accepts_next`, on a restored copy of the scene; the planner never learns the verdict)."""
    timer = Timer()
    goal = domain.goal_text(task)
    obs = env.reset(task)
    planner.reset(env, task, goal)
    reached = {w: False for w in domain.plan_of(task) if not env.subgoal_done(w)}
    subgoals, completed, clips = [], [], []
    valid, recoverable = ([], []) if judge else (None, None)
    for _ in range(domain.max_subgoals):
        if env.success() >= 1.0:
            break
        plan = planner.plan(obs, timer)
        if plan is None:
            break
        subgoals.append(plan.subgoal)
        held_before = env.subgoal_done(plan.subgoal)
        if judge:
            valid.append(bool(accepts_next(env, plan.subgoal, FRAMES_PER_SUBGOAL)))
            recoverable.append(valid[-1] or any_valid_step(env, FRAMES_PER_SUBGOAL))
        frames, states = plan.execute(env, obs, timer, record)   # open loop, or closed loop (planners.base)
        obs = frames[-1]
        completed.append(not held_before and bool(env.subgoal_done(plan.subgoal)))
        reached.update({w: True for w in reached if not reached[w] and env.subgoal_done(w)})
        if record:
            clips.append(Clip(plan.subgoal, np.stack(frames), np.stack(states).astype(np.float32), plan.video))
    progress = float(np.mean(list(reached.values()))) if reached else 1.0   # nothing left to do at the start
    return EpisodeResult(goal, float(env.success()), subgoals, completed, progress, timer, clips, valid, recoverable)


def any_valid_step(env: TabletopEnv, T: int) -> bool:
    """Whether any subgoal of the task's plan is still a valid next step (`accepts_next`) from the current scene:
    False where it can no longer be finished (a block painted the wrong colour, one knocked off the table)."""
    return any(accepts_next(env, w, T) for w in env.plan())
