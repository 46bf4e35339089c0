"""What every baseline of Table 1 shares beyond its network: its scales, its identity, its action units and
how a planner loads it.

Each baseline's config extends `BaselineConfig`, whose `full` values are the same for all (the demonstrations
of HiP's 1,000 train tasks, 8,000 steps of 64), so they have the same data budget; `ci` is a quick run on 3 tasks.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Callable

import numpy as np
import torch
from torch.nn import functional as F

from hip_lite.baselines.demonstrations import Demonstrations, load_demonstrations
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.scales import get_scale
from hip_lite.core.text import SubgoalTokens, TextEncoder
from hip_lite.core.weights import fingerprint
from hip_lite.envs.robot import N_JOINTS
from hip_lite.task import language

@dataclass(frozen=True)
class BaselineConfig:
    env: str = "paint-block"
    train_tasks: int = 1000     # seen tasks whose oracle clips it learns from: those of HiP's D_video and D_inv
    dim: int = 64               # of every token
    layers: int = 4             # of the (x_t, w) encoder and of a sequence model
    heads: int = 4
    halvings: int = 4           # of the frame by the conv stem: 48x64 -> 3x4 patch tokens
    steps: int = 8000           # x 64: ~7 epochs of paint-block's ~70,600 rows (4,709 clips x 15)
    batch_size: int = 64
    lr: float = 3e-4
    weight_decay: float = 0.01
    seed: int = 0


# ci: the tests train one ci run per baseline; a larger peak rate, as the warm-up alone is 100 steps
CI_PRESET = {"train_tasks": 3, "steps": 100, "batch_size": 16, "lr": 3e-3}


def scaled_config(config_class: type, **ci_overrides) -> Callable[[str, str], Any]:
    """(env, scale) -> the baseline's config: its defaults at `full`, `CI_PRESET` (and `ci_overrides`) at `ci`."""
    def config(env: str, scale: str):
        full = config_class(env=env)
        return full if get_scale(scale).name == "full" else replace(full, **CI_PRESET, **ci_overrides)
    return config


def identity(cfg: Any, model: torch.nn.Module | None, lm: TextEncoder) -> dict:
    """The config and exactly which text encoder it reads: what a baseline's runs and release are keyed by."""
    return {**asdict(cfg), "text_encoder": fingerprint(lm)}


def fit_joint_statistics(net: torch.nn.Module, demos: Demonstrations) -> None:
    """Set the net's `action_mean` / `action_std` buffers to the demonstrations' joint deltas: the units it
    regresses or denoises them in."""
    joints = torch.from_numpy(demos.actions[..., :N_JOINTS].reshape(-1, N_JOINTS))
    net.action_mean.copy_(joints.mean(0))
    net.action_std.copy_(joints.std(0) + 1e-4)   # + : a joint the oracle never turns has no spread


def demonstrations(cfg: Any, lm: TextEncoder, workers: int = 1, cache: ArtifactCache | None = None
                   ) -> tuple[Demonstrations, torch.Tensor, torch.Tensor]:
    """The demonstrations a baseline of `cfg` learns from, with the frozen word states (and mask) of each clip's w."""
    demos = load_demonstrations(cfg.env, cfg.train_tasks, cfg.seed, workers=workers, cache=cache)
    return demos, *SubgoalTokens(lm)(demos.subgoals)


def standardised(actions: torch.Tensor, net: torch.nn.Module) -> torch.Tensor:
    """Robot actions (..., 7) in the units a network reads or models them: joints in units of their spread
    (`fit_joint_statistics`), suction +-1."""
    return torch.cat([(actions[..., :N_JOINTS] - net.action_mean) / net.action_std,
                      2 * actions[..., N_JOINTS:] - 1], dim=-1)


def cloning_errors(out: torch.Tensor, target: torch.Tensor, net: torch.nn.Module) -> torch.Tensor:
    """Behaviour cloning's error per action (...): squared error of the standardised joint deltas (mean over
    joints) plus the suction logit's cross-entropy, for a regressing head's output `out` (..., 7)."""
    joints = (target[..., :N_JOINTS] - net.action_mean) / net.action_std
    return (((out[..., :N_JOINTS] - joints) ** 2).mean(-1)
            + F.binary_cross_entropy_with_logits(out[..., N_JOINTS], target[..., N_JOINTS], reduction="none"))


def robot_actions(out: torch.Tensor, net: torch.nn.Module) -> np.ndarray:
    """A regressing policy's output (B,7), standardised joint deltas and a suction logit, as the paper's
    actions in robot units (float64): the joint deltas, and the suction on where its logit is > 0."""
    joints = out[:, :N_JOINTS] * net.action_std + net.action_mean
    return torch.cat([joints, (out[:, N_JOINTS:] > 0).float()], dim=1).numpy().astype(np.float64)


def policy_loader(model: TrainedModel, policy: Callable) -> Callable[[str, str], Any]:
    """(env, scale) -> `policy(net, lm)`: the network a planner evaluated at `scale` runs
    (`TrainedModel.load_for`), with the released LM it reads w through."""
    def load(env: str, scale: str = "full"):
        lm = language.load_released()
        return policy(model.load_for(scale, env, lm), lm)
    return load
