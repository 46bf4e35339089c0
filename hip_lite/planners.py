"""Planners: given the current observation, produce the next subgoal's open-loop actions.

Algorithm 1 of the paper runs one planner call per subgoal: choose w, imagine tau_x, infer the
T-1 actions, execute them, observe again. The oracle is the first planner; HiP and its ablations
join it as their components land.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

from hip_lite.envs.base import TabletopEnv
from hip_lite.oracle import oracle_states
from hip_lite.robot import actions_from_states
from hip_lite.scales import FRAMES_PER_SUBGOAL
from hip_lite.timing import Timer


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


class OraclePlanner(Planner):
    """Privileged: reads the simulator for the next subgoal and scripts IK waypoints to achieve it."""

    name = "oracle"

    def __init__(self, env: str | None = None, T: int = FRAMES_PER_SUBGOAL):
        self.T = T

    def plan(self, obs: np.ndarray, timer: Timer) -> SubgoalPlan | None:
        with timer("subgoal_selection"):
            subgoal = self.env.next_subgoal()
        if subgoal is None:
            return None
        with timer("action_planning"):
            actions = actions_from_states(oracle_states(self.env, subgoal, self.T))
        return SubgoalPlan(subgoal, actions)


class ReplayPlanner(OraclePlanner):
    """Isolates action planning: the oracle's subgoal and its *rendered* rollout serve as a perfect
    video plan; the learned inverse dynamics p_psi turns that video into the executed actions.

    The rollout is imagined by running the oracle in the simulator and then restoring the state.
    """

    def __init__(self, env: str, encoder: str, T: int = FRAMES_PER_SUBGOAL):
        from hip_lite.inverse_dynamics import load_released

        super().__init__(env, T)
        self.name = f"replay-{encoder}"
        self.inverse_dynamics = load_released(env, encoder)

    def plan(self, obs: np.ndarray, timer: Timer) -> SubgoalPlan | None:
        with timer("subgoal_selection"):
            subgoal = self.env.next_subgoal()
        if subgoal is None:
            return None
        with timer("visual_planning"):  # here: render the oracle's rollout, then undo it
            snap = self.env.snapshot()
            video = np.stack([obs] + self.env.execute(actions_from_states(oracle_states(self.env, subgoal, self.T))))
            self.env.restore(snap)
        with timer("action_planning"):
            actions = self.inverse_dynamics.predict_actions(video)
        return SubgoalPlan(subgoal, actions, video=video)


PLANNERS = {
    "oracle": OraclePlanner,
    "replay-resnet": lambda env: ReplayPlanner(env, "resnet"),
    "replay-vit": lambda env: ReplayPlanner(env, "vit"),
}


def make_planner(name: str, env: str) -> Planner:
    """The planner called `name` for domain `env`; raises ValueError listing the valid names."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; valid planners: {', '.join(PLANNERS)}")
    return PLANNERS[name](env)
