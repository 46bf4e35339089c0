"""The planner interface: given the current observation, produce the next subgoal's plan.

Algorithm 1 of the paper runs one planner call per subgoal: choose w, imagine tau_x, infer the
T-1 actions, execute them open loop, observe again (`SubgoalPlan`). Table 1's goal-conditioned
policies act in closed loop instead, a_t ~ p(a_t | x_t, w): their plan for a subgoal is a policy,
queried on each new frame for the next actions until the subgoal's T-1 steps ran (`ClosedLoopPlan`).
Either way one call attempts one subgoal for T-1 steps, so every planner gets the same time per subgoal.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.core.timing import Timer
from hip_lite.envs.base import TabletopEnv
from hip_lite.envs.clips import execute_recorded


@dataclass
class SubgoalPlan:
    subgoal: str
    actions: np.ndarray                   # (T-1, 7), the paper's action semantics
    video: np.ndarray | None = None       # (T, H, W, 3) imagined observations, if the planner has them
    info: dict = field(default_factory=dict)

    def execute(self, env: TabletopEnv, obs: np.ndarray, timer: Timer, record: bool) -> tuple[list, list]:
        """Run the actions open loop from `obs`: the observations and states from `obs` on (T each)."""
        with timer("action_execution"):
            return execute_recorded(env, obs, self.actions, render_all=record)


@dataclass
class ClosedLoopPlan(SubgoalPlan):
    """A subgoal attempted in closed loop: `act(frame)` returns the next actions (K >= 1, 7) from the latest
    frame, and is asked again after they ran, until `steps` actions did. `actions` then holds them all."""
    actions: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    act: Callable[[np.ndarray], np.ndarray] | None = None
    steps: int = FRAMES_PER_SUBGOAL - 1

    def execute(self, env: TabletopEnv, obs: np.ndarray, timer: Timer, record: bool) -> tuple[list, list]:
        frames, states, done = [obs], [env.state()], []
        while len(done) < self.steps:
            with timer("action_planning"):
                chunk = np.asarray(self.act(frames[-1]))[:self.steps - len(done)]
            if not len(chunk):
                raise ValueError("a closed-loop policy returned no action")
            with timer("action_execution"):     # the last frame of a chunk is what the policy reads next
                chunk_frames, chunk_states = execute_recorded(env, frames[-1], chunk, render_all=record)
            frames += chunk_frames[1:]
            states += chunk_states[1:]
            done += list(chunk)
        self.actions = np.array(done)
        return frames, states


class Planner(abc.ABC):
    name: str

    def reset(self, env: TabletopEnv, task, goal: str) -> None:
        """Start an episode on `task` with language goal `goal`."""
        self.env, self.task, self.goal = env, task, goal

    @abc.abstractmethod
    def plan(self, obs: np.ndarray, timer: Timer) -> SubgoalPlan | None:
        """The next subgoal's plan, or None when the planner considers the goal reached."""
