"""Table 1's goal-conditioned policies with oracle subgoals, in the closed loop.

The paper gives these baselines the oracle's subgoals: each call reads the simulator's next subgoal w, as
`hip-oracle-subgoals` does, and returns a `ClosedLoopPlan` in which the policy acts on every new frame for
the T-1 steps one subgoal gets. So the rows of Table 1 that say "(oracle subgoals)" differ only in what
turns (x_t, w) into actions.
"""
from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from hip_lite.baselines import action_diffuser, gato, trajectory_transformer, transformer_bc
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.core.timing import Timer
from hip_lite.planners.base import ClosedLoopPlan, Planner


class Policy(Protocol):
    """What a goal-conditioned baseline gives the closed loop."""

    def start(self, subgoal: str) -> Callable[[np.ndarray], np.ndarray]:
        """A fresh attempt at w: frame x_t -> the next actions (K >= 1, 7); a sequence model keeps its history
        in it."""


POLICIES: dict[str, Callable[[str, str], Policy]] = {   # name -> (env, scale) -> the policy
    "transformer-bc": transformer_bc.load_policy,
    "gato": gato.load_policy,
    "trajectory-transformer": trajectory_transformer.load_policy,
    "action-diffuser": action_diffuser.load_policy,
}


class OracleSubgoalPolicyPlanner(Planner):
    """The simulator's next subgoal w, attempted by `policy` in closed loop for `steps` actions."""

    def __init__(self, name: str, policy: Policy, steps: int = FRAMES_PER_SUBGOAL - 1):
        self.name, self.policy, self.steps = name, policy, steps

    @classmethod
    def of(cls, name: str, env: str, scale: str) -> "OracleSubgoalPolicyPlanner":
        """The planner of baseline `name` (a key of POLICIES) for `env`, evaluated at `scale`."""
        return cls(name, POLICIES[name](env, scale))

    def plan(self, obs: np.ndarray, timer: Timer) -> ClosedLoopPlan | None:
        with timer("subgoal_selection"):
            subgoal = self.env.next_subgoal()
        if subgoal is None:
            return None
        return ClosedLoopPlan(subgoal, act=self.policy.start(subgoal), steps=self.steps)
