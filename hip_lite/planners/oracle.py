"""The oracle planner: privileged simulator state for the subgoal, scripted IK for the actions."""
from __future__ import annotations

import numpy as np

from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.core.timing import Timer
from hip_lite.envs.oracle import oracle_states
from hip_lite.envs.robot import actions_from_states
from hip_lite.planners.base import Planner, SubgoalPlan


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
