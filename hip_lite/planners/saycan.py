"""SayCan in the closed loop: the LM's M most likely candidates, each weighed by the skill's affordance on the
current frame, and the best one executed by the scripted pick-and-place motion (`baselines.saycan`).

Unlike the "(oracle subgoals)" rows it chooses its own subgoals, as HiP does: its task level is the same LM's
likelihood, grounded by the skill's heatmaps instead of f_phi.
"""
from __future__ import annotations

import numpy as np

from hip_lite.baselines import saycan
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.core.timing import Timer
from hip_lite.envs import get_domain
from hip_lite.envs.oracle import waypoint_states
from hip_lite.envs.robot import actions_from_states
from hip_lite.planners.base import Planner, SubgoalPlan
from hip_lite.task import language
from hip_lite.task.proposer import LMProposer


class SayCanPlanner(Planner):
    name = "saycan"

    def __init__(self, env: str, scale: str = "full"):
        if env not in saycan.DOMAINS:
            raise ValueError(f"saycan runs on {', '.join(saycan.DOMAINS)} only (as in the paper: kitchen-tasks has "
                             f"no pick-and-place primitive), not {env!r}")
        self.M = get_domain(env).num_candidates
        self.proposer = LMProposer(language.load_released(), env)
        self.skill = saycan.load_skill(env, scale)
        self.carry_z = get_domain(env).carry_z

    def reset(self, env, task, goal: str) -> None:
        super().reset(env, task, goal)
        self.executed: list[str] = []

    def plan(self, obs: np.ndarray, timer: Timer) -> SubgoalPlan | None:
        with timer("candidate_generation"):
            proposals = self.proposer.most_likely(self.goal, self.M)
            # SayCan's LLM reads the steps already taken, so it does not propose them again; ours reads the goal
            # alone, so the executed steps are left out here (all of them once nothing else is left)
            proposals = [c for c in proposals if c[0] not in self.executed] or proposals
        if not proposals:
            return None
        candidates, log_p = [w for w, _ in proposals], np.array([s for _, s in proposals])
        with timer("subgoal_classification"):
            logits = self.skill.heatmaps(obs, candidates)
            scores = log_p + self.skill.affordances(logits)
        best = int(np.argmax(scores))
        self.executed.append(candidates[best])
        with timer("action_planning"):
            actions = scripted_motion(self.env, logits[best].argmax(-1).numpy(), self.carry_z)
        return SubgoalPlan(candidates[best], actions, info={"candidates": candidates, "scores": scores.tolist(),
                                                            "lm_log_p": log_p.tolist()})


def scripted_motion(env, pixels: np.ndarray, carry_z: float) -> np.ndarray:
    """The skill's motion planner: the depth at the pick and place pixels (flat indices) as table points, then
    the oracle's pick-and-place waypoints through them as T-1 actions."""
    camera = env.camera
    depth = camera.render_depth(env.client)
    rows, cols = np.divmod(np.asarray(pixels), camera.width)
    pick, surface = (camera.unproject(c + 0.5, r + 0.5, depth[r, c]) for r, c in zip(rows, cols))
    return actions_from_states(waypoint_states(env, saycan.pick_and_place(pick, surface, carry_z), FRAMES_PER_SUBGOAL))
