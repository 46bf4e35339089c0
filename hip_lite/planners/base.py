"""The planner interface: given the current observation, produce the next subgoal's open-loop actions.

Algorithm 1 of the paper runs one planner call per subgoal: choose w, imagine tau_x, infer the
T-1 actions, execute them, observe again.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

from hip_lite.core.timing import Timer
from hip_lite.envs.base import TabletopEnv


@dataclass
class SubgoalPlan:
    subgoal: str
    actions: np.ndarray                   # (T-1, 7), the paper's action semantics
    video: np.ndarray | None = None       # (T, H, W, 3) imagined observations, if the planner has them
    info: dict = field(default_factory=dict)


class Planner(abc.ABC):
    name: str

    def reset(self, env: TabletopEnv, task, goal: str) -> None:
        """Start an episode on `task` with language goal `goal`."""
        self.env, self.task, self.goal = env, task, goal

    @abc.abstractmethod
    def plan(self, obs: np.ndarray, timer: Timer) -> SubgoalPlan | None:
        """The next subgoal's plan, or None when the planner considers the goal reached."""
