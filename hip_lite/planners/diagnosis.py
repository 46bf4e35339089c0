"""Why did an episode fail? Wrong subgoal, bad video plan, or bad actions (notebook 05's gallery).

`DiagnosedPlanner` wraps any planner and, before each call, keeps what only the simulator knows:
a snapshot and the oracle's next subgoal. The planner itself never sees them. After the episode,
`failure_cause` finds the first subgoal that went wrong and tests it causally: if the chosen subgoal
was not the oracle's, the task planner is to blame; otherwise the inverse dynamics is given the
oracle's rendered rollout instead of the generated plan, from the same snapshot: if that succeeds,
the video plan was the problem, else the actions were.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hip_lite.core.timing import Timer
from hip_lite.envs.oracle import imagined_rollout
from hip_lite.planners.base import Planner, SubgoalPlan

CAUSES = ("wrong subgoal", "bad video", "bad actions", "out of subgoals")


@dataclass
class Step:
    snapshot: object
    observation: np.ndarray
    oracle_subgoal: str | None
    plan: SubgoalPlan | None = None
    held_before: bool | None = None     # the chosen subgoal's effect held before its plan ran
    completed: bool | None = None       # as `run_episode` counts it: held after the plan ran and not before


class DiagnosedPlanner(Planner):
    def __init__(self, inner: Planner):
        self.inner, self.name = inner, inner.name

    def reset(self, env, task, goal: str) -> None:
        super().reset(env, task, goal)
        self.inner.reset(env, task, goal)
        self.steps: list[Step] = []

    def plan(self, obs: np.ndarray, timer: Timer) -> SubgoalPlan | None:
        self._judge_last()
        step = Step(self.env.snapshot(), obs, self.env.next_subgoal())
        step.plan = self.inner.plan(obs, timer)
        if step.plan is not None:
            step.held_before = bool(self.env.subgoal_done(step.plan.subgoal))
        self.steps.append(step)
        return step.plan

    def finish(self) -> list[Step]:
        """Call after the episode: judges the last subgoal and returns the steps."""
        self._judge_last()
        return self.steps

    def _judge_last(self) -> None:
        last = self.steps[-1] if self.steps else None
        if last is not None and last.plan is not None and last.completed is None:
            last.completed = not last.held_before and bool(self.env.subgoal_done(last.plan.subgoal))


def failure_cause(env, steps: list[Step], inverse_dynamics, T: int) -> tuple[str, int | None]:
    """(cause, index of the first bad step) for a failed episode; restores the env's final state.
    Call once per episode: it restores (and so uses up) the snapshot of the step it tests."""
    final = env.snapshot()
    try:
        for i, step in enumerate(steps):
            if step.plan is None:
                break
            if step.plan.subgoal != step.oracle_subgoal:
                return "wrong subgoal", i
            if step.completed:
                continue
            env.restore(step.snapshot)
            try:
                video = imagined_rollout(env, step.oracle_subgoal, step.observation, T)
            except ValueError:
                return "bad actions", i
            env.execute(inverse_dynamics.predict_actions(video), render=False)
            return ("bad video" if env.subgoal_done(step.oracle_subgoal) else "bad actions"), i
        return "out of subgoals", None
    finally:
        env.restore(final)
