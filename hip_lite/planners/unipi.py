"""UniPi in closed loop (Table 1): a video plan for the goal itself, T frames at a time, actions from p_psi.

No task level: each call imagines the next 16 frames from the current observation and the goal
(`baselines.unipi`), p_psi turns them into actions, the episode loop executes them and calls again, until the
goal holds or the domain's subgoal budget is spent, so UniPi gets as many T-frame attempts as HiP gets subgoals.
The plan is labelled with the simulator's next subgoal for the episode's bookkeeping only (which subgoals
held after which attempt); UniPi never reads it.
"""
from __future__ import annotations

import zlib

import numpy as np

from hip_lite.action.inverse_dynamics import load_released as load_inverse_dynamics
from hip_lite.baselines import unipi
from hip_lite.core.text import GOAL_TOKENS, SubgoalTokens
from hip_lite.core.timing import Timer
from hip_lite.planners.base import Planner, SubgoalPlan
from hip_lite.task import language
from hip_lite.visual import video_autoencoder
from hip_lite.visual.video_planner import VideoPlanner


class UniPiPlanner(Planner):
    name = "unipi"

    def __init__(self, env: str, scale: str = "full", seed: int = 0, encoder: str = "resnet"):
        lm, autoencoder = language.load_released(), video_autoencoder.load_released(env)
        model = unipi.MODEL.load_for(scale, env, autoencoder, lm)
        self.video = VideoPlanner(autoencoder, model, SubgoalTokens(lm, GOAL_TOKENS), omega_prime=0.0)
        self.inverse_dynamics = load_inverse_dynamics(env, encoder)
        self.seed = seed

    def reset(self, env, task, goal: str) -> None:
        super().reset(env, task, goal)
        self.calls, self.episode_seed = 0, self.seed * 1_000_003 + zlib.crc32(goal.encode())

    def plan(self, obs: np.ndarray, timer: Timer) -> SubgoalPlan | None:
        label = self.env.next_subgoal()   # bookkeeping only (see the module docstring)
        if label is None:
            return None
        with timer("visual_planning"):
            video = self.video.plan(obs[None], [self.goal], seed=(self.episode_seed + self.calls) % 2 ** 31)[0]
        with timer("action_planning"):
            actions = self.inverse_dynamics.predict_actions(video)
        self.calls += 1
        return SubgoalPlan(label, actions, video=video)
