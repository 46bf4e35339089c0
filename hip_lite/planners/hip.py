"""HiP (Algorithm 1): LM proposals grounded by f_phi, a guided video plan, actions from p_psi.

The three levels are trained separately and meet only here, at inference. Each call plans one
subgoal from the current observation; the episode loop (episodes.run_episode) executes the actions
open loop, observes again and calls back until the goal holds or the subgoal budget is spent.
"""
from __future__ import annotations

import zlib

import numpy as np

from hip_lite.action.inverse_dynamics import load_released as load_inverse_dynamics
from hip_lite.core.timing import Timer
from hip_lite.envs import get_domain
from hip_lite.planners.base import Planner, SubgoalPlan
from hip_lite.task import language, subgoal_classifier
from hip_lite.task.proposer import LMProposer
from hip_lite.visual.video_planner import BestOfK, VideoPlanner


class HiPPlanner(Planner):
    """The full hierarchy and its ablations.

    subgoals="learned": the LM proposes M candidates and f_phi picks one (task-plan refinement);
    subgoals="random": one of the LM's candidates at random (no task-plan refinement);
    subgoals="oracle": the simulator's next subgoal (isolates the visual and action levels).
    omega_prime: weight of g_psi's gradient in the sampler (0 turns visual plan refinement off).
    plan_candidates: above 1, refine by selection as well: that many video plans, the one the grounding
    head agrees with (video_planner.BestOfK).
    """

    SUBGOAL_SOURCES = ("learned", "random", "oracle")

    def __init__(self, env: str, name: str = "hip", subgoals: str = "learned", omega_prime: float = 1.0,
                 encoder: str = "resnet", seed: int = 0, plan_candidates: int = 1):
        if subgoals not in self.SUBGOAL_SOURCES:
            raise ValueError(f"unknown subgoal source {subgoals!r}; valid: {', '.join(self.SUBGOAL_SOURCES)}")
        self.name, self.subgoals, self.seed = name, subgoals, seed
        self.M = get_domain(env).num_candidates
        lm = language.load_released()
        self.proposer = LMProposer(lm, env)
        self.classifier = subgoal_classifier.load_released(env, lm) if subgoals == "learned" else None
        self.text = subgoal_classifier.TextFeatures.of(self.classifier, lm) if self.classifier else None
        self.video = VideoPlanner.released(env, lm, omega_prime=omega_prime)
        self.inverse_dynamics = load_inverse_dynamics(env, encoder)
        if plan_candidates > 1:
            self.video = BestOfK(self.video, self.inverse_dynamics, env, plan_candidates)

    def reset(self, env, task, goal: str) -> None:
        super().reset(env, task, goal)
        self.calls = 0
        self.rng = np.random.default_rng([self.seed, zlib.crc32(goal.encode())])

    def choose_subgoal(self, obs: np.ndarray, timer: Timer) -> tuple[str | None, dict]:
        """w for this observation, with the candidates and f_phi's scores when there are any."""
        if self.subgoals == "oracle":
            with timer("subgoal_classification"):
                return self.env.next_subgoal(), {}
        with timer("candidate_generation"):
            candidates = self.proposer.propose(self.goal, self.M, self.rng)
        with timer("subgoal_classification"):
            if self.subgoals == "random":
                return candidates[int(self.rng.integers(len(candidates)))], {"candidates": candidates}
            j, scores = subgoal_classifier.choose(self.classifier, self.text, obs, self.goal, candidates)
        return candidates[j], {"candidates": candidates, "scores": scores.tolist()}

    def plan(self, obs: np.ndarray, timer: Timer) -> SubgoalPlan | None:
        subgoal, info = self.choose_subgoal(obs, timer)
        if subgoal is None:
            return None
        with timer("visual_planning"):
            video = self.video.plan(obs[None], [subgoal], seed=self.seed * 1000 + self.calls)[0]
        with timer("action_planning"):
            actions = self.inverse_dynamics.predict_actions(video)
        self.calls += 1
        return SubgoalPlan(subgoal, actions, video=video, info=info)
