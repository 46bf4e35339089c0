"""Why did an episode fail? Wrong subgoal, bad video plan, or bad actions (notebook 05's gallery).

`DiagnosedPlanner` wraps any planner and, before each call, keeps what only the simulator knows:
a snapshot and the oracle's next subgoal. The planner itself never sees them. After the episode,
`failure_cause` finds the first subgoal that went wrong and tests it causally: if the chosen subgoal
was not the oracle's, the task planner is to blame; otherwise the inverse dynamics is given the
oracle's rendered rollout instead of the generated plan, from the same snapshot: if that succeeds,
the video plan was the problem, else the actions were.

`RetryProbe` asks a different question of the failed plans themselves: does a plan after a failed one fail
because of the scene the failure left (a block dropped beside its target, another object moved), or because
the subgoal fails from where it started? It plans each failed subgoal again from the snapshot taken before the
failure, a fresh sample, and lets the oracle try it from the scene the failure left.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from hip_lite.core.parallel import progress_enabled
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.core.timing import Timer
from hip_lite.envs.oracle import imagined_rollout, oracle_states
from hip_lite.envs.robot import actions_from_states
from hip_lite.planners.base import Planner, SubgoalPlan
from hip_lite.planners.episodes import run_episode
from hip_lite.planners.evaluation import completion_after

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


class RetryProbe(DiagnosedPlanner):
    """A `DiagnosedPlanner` that, after each executed plan that failed to complete its subgoal, tries two things
    and undoes both: `inner` plans that subgoal again from the snapshot before the failure (the same scene, a
    fresh sample), and the oracle carries it out from the scene the failure left. `probes` keeps one record
    per failed plan, across episodes. The extra samples move the inner planner's seeds on, so the episodes
    themselves differ from an unprobed run's by sampling alone."""

    def __init__(self, inner: Planner, T: int = FRAMES_PER_SUBGOAL):
        super().__init__(inner)
        self.T, self.probes = T, []

    def plan(self, obs: np.ndarray, timer: Timer) -> SubgoalPlan | None:
        self._probe_last()
        return super().plan(obs, timer)

    def finish(self) -> list[Step]:
        self._probe_last()
        return super().finish()

    def _probe_last(self) -> None:
        self._judge_last()
        last = self.steps[-1] if self.steps else None
        if last is None or last.plan is None or last.completed or last.held_before or last.snapshot is None:
            return
        env, subgoal = self.env, last.plan.subgoal
        after = env.snapshot()
        env.restore(last.snapshot)
        last.snapshot = None                   # used up
        again = self.inner.plan(last.observation, Timer())        # None: the planner would stop here
        if again is not None:
            env.execute(again.actions, render=False)
        retried = again is not None and again.subgoal == subgoal and bool(env.subgoal_done(subgoal))
        env.restore(after)
        self.probes.append({"subgoal": subgoal, "retry_from_before": retried,
                            "oracle_from_after": self._oracle_completes(subgoal)})

    def _oracle_completes(self, subgoal: str) -> bool:
        """Whether the oracle completes `subgoal` from the current scene (False when it has no plan from here)."""
        snap = self.env.snapshot()
        try:
            self.env.execute(actions_from_states(oracle_states(self.env, subgoal, self.T)), render=False)
            return bool(self.env.subgoal_done(subgoal))
        except ValueError:
            return False
        finally:
            self.env.restore(snap)


def retry_probe(domain, planner: Planner, tasks, progress: bool = False) -> dict:
    """`RetryProbe` over `tasks`: how often a failed plan's subgoal completes when planned again from the scene
    before the failure, and when the oracle carries it out from the scene after; with the episodes' own plans
    after a failed plan beside them. (completed, plans) pairs throughout; `progress`: a bar on stderr."""
    probe, rows = RetryProbe(planner), []
    with domain.make_env() as env:
        for task in tqdm(tasks, desc=f"retry probe, {planner.name}", unit="episode",
                         disable=not (progress and progress_enabled())):
            rows.append(run_episode(domain, env, probe, task).as_dict())
            probe.finish()
    after_failed = completion_after([{"results": rows}])["after a failed plan"]
    n = len(probe.probes)
    return {"failed plans": n,
            "planned again from the scene before": (sum(p["retry_from_before"] for p in probe.probes), n),
            "the oracle from the scene after": (sum(p["oracle_from_after"] for p in probe.probes), n),
            "the episodes' plans after a failed plan": after_failed, "probes": probe.probes}
