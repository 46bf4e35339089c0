"""The replay check: the oracle's rendered rollout as a perfect video plan, actions from p_psi."""
from __future__ import annotations

import numpy as np

from hip_lite.action.inverse_dynamics import load_released
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.core.timing import Timer
from hip_lite.envs.oracle import imagined_rollout
from hip_lite.planners.base import SubgoalPlan
from hip_lite.planners.oracle import OraclePlanner


class ReplayPlanner(OraclePlanner):
    """Isolates action planning: the oracle's subgoal and its *rendered* rollout serve as a perfect
    video plan; the learned inverse dynamics p_psi turns that video into the executed actions.

    The rollout is imagined by running the oracle in the simulator and then restoring the state.
    """

    def __init__(self, env: str, encoder: str, T: int = FRAMES_PER_SUBGOAL, inverse_dynamics=None):
        super().__init__(env, T)
        self.name = f"replay-{encoder}"
        # the released p_psi, or any other (the pretraining study checks each of its runs this way)
        self.inverse_dynamics = load_released(env, encoder) if inverse_dynamics is None else inverse_dynamics

    def plan(self, obs: np.ndarray, timer: Timer) -> SubgoalPlan | None:
        with timer("subgoal_selection"):
            subgoal = self.env.next_subgoal()
        if subgoal is None:
            return None
        with timer("visual_planning"):  # here: render the oracle's rollout, then undo it
            try:
                video = imagined_rollout(self.env, subgoal, obs, self.T)
            except ValueError:   # earlier learned actions broke the scene (e.g. painted a block wrongly)
                return None      # the oracle has no plan from here: the episode ends as a failure
        with timer("action_planning"):
            actions = self.inverse_dynamics.predict_actions(video)
        return SubgoalPlan(subgoal, actions, video=video)
