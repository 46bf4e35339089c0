"""The oracle's demonstrations as behaviour cloning reads them: rows (x_t, w, a_t).

They are cut from the same oracle clips of the same train tasks as HiP's D_video and D_inv
(`envs.datasets.load_dataset`): clip i of subgoal w_i has T frames and T-1 actions, so it gives T-1
rows, the frame x_t before each action a_t. The frames are not copied (at full scale they are most of
the memory): a row is a (clip, t) index.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from hip_lite.core.cache import ArtifactCache
from hip_lite.envs.datasets import load_dataset
from hip_lite.envs.robot import N_JOINTS, STATE_DIM, actions_from_states


@dataclass
class Demonstrations:
    frames: np.ndarray        # (N, T, H, W, 3) uint8, the oracle's subgoal clips
    actions: np.ndarray       # (N, T-1, 7) float32, a_t = (s_{t+1}[:6] - s_t[:6], s_{t+1}[6])
    subgoals: list[str]       # (N,) w of each clip

    @property
    def steps(self) -> int:
        """Actions per clip, T-1."""
        return self.actions.shape[1]

    def __len__(self) -> int:
        return len(self.subgoals) * self.steps

    def draw(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """n rows drawn uniformly, as (clip, t) indices."""
        rows = rng.integers(0, len(self), n)
        return rows // self.steps, rows % self.steps

    def summary(self) -> dict:
        """Its size beside HiP's: the clips D_video holds, and the (x_t, w, a_t) rows cloned from them."""
        return {"subgoal_clips": len(self.subgoals), "rows": len(self)}


def load_demonstrations(env: str, n_tasks: int, seed: int = 0, split: str = "seen", workers: int = 1,
                        cache: ArtifactCache | None = None) -> Demonstrations:
    """The demonstrations of `n_tasks` tasks of `split`: the cached oracle dataset HiP's levels train on."""
    data = load_dataset(env, n_tasks, seed, workers, split, cache)
    actions = np.stack([actions_from_states(s) for s in data.states]).astype(np.float32)
    return Demonstrations(data.frames, actions, list(data.subgoals))


def action_sequences(demos: Demonstrations, horizon: int) -> torch.Tensor:
    """Each clip's actions padded past its end with holding still: (N, T-1 + horizon - 1, 7), so that row t's
    target is [t : t + horizon]."""
    actions = torch.from_numpy(demos.actions)
    hold = torch.zeros(len(actions), horizon - 1, STATE_DIM)
    hold[..., N_JOINTS] = actions[:, -1:, N_JOINTS]
    return torch.cat([actions, hold], dim=1)


def action_errors(predict: Callable[[np.ndarray, list[str]], np.ndarray], demos: Demonstrations,
                  mean_action: np.ndarray, batch: int = 256) -> dict:
    """How well `predict(frames, subgoals) -> actions (B, 7)` clones held-out demonstrations: the joints'
    MSE (rad^2) and the suction's accuracy, beside the MSE of always predicting `mean_action`."""
    clip, t = np.divmod(np.arange(len(demos)), demos.steps)
    true = demos.actions[clip, t].astype(np.float64)
    pred = np.concatenate([predict(demos.frames[clip[i:i + batch], t[i:i + batch]],
                                   [demos.subgoals[c] for c in clip[i:i + batch]])
                           for i in range(0, len(clip), batch)])
    return {"joint_mse": float(((pred[:, :N_JOINTS] - true[:, :N_JOINTS]) ** 2).mean()),
            "mean_action_joint_mse": float(((mean_action[:N_JOINTS] - true[:, :N_JOINTS]) ** 2).mean()),
            "suction_accuracy": float(((pred[:, N_JOINTS] > 0.5) == (true[:, N_JOINTS] > 0.5)).mean()),
            "rows": len(true)}
