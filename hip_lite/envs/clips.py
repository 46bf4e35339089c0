"""What executing one subgoal's actions records: a Clip of T observations and T robot states."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hip_lite.envs.base import TabletopEnv


@dataclass
class Clip:
    """What happened while one subgoal was executed: T observations and T robot states."""
    subgoal: str
    frames: np.ndarray          # (T, H, W, 3) uint8, frames[0] = x_{i,1}
    states: np.ndarray          # (T, 7)
    video_plan: np.ndarray | None = None


def execute_recorded(env: TabletopEnv, obs: np.ndarray, actions: np.ndarray,
                     render_all: bool = True) -> tuple[list, list]:
    """Execute `actions` from observation `obs`: the observations and states from `obs` on (T each). Only
    the last observation is rendered unless `render_all` (a closed loop that keeps no clip needs no more)."""
    frames, states = [obs], [env.state()]
    for t, action in enumerate(actions):
        frames.append(env.step(action, render=render_all or t == len(actions) - 1))
        states.append(env.state())
    return frames, states
