"""Transformer BC with oracle subgoals (Table 1's first row): a_t ~ p(a_t | x_t, w), cloned from the oracle.

A goal-conditioned transformer in the manner of RT-1, small (`baselines.observation`: patch tokens of the
48x64 frame x_t and the frozen LM's per-word states of w, read by one query token). Its output is the
paper's action: six joint deltas (regressed, standardised by the demonstrations' statistics) and the
suction's next state (a logit). It trains by behaviour cloning on the rows (x_t, w, a_t) of the oracle's
demonstrations of the train tasks (`baselines.demonstrations`): the clips HiP's video model and inverse
dynamics learn from. No video plan, no task planning: in closed loop it is asked for one action per frame.

Its data budget beside HiP's, at full scale: the oracle's clips of the same 1,000 train tasks (paint-block
4,709 clips, object-arrange 3,987, kitchen-tasks 3,520), which HiP's video model learns from as videos and its
inverse dynamics as frames (T = 16 each); cloned here as their T-1 = 15 (x_t, w, a_t) rows each (paint-block
70,635), 8,000 steps of 64 (p_psi: 6,000 steps of 128 frames; eps_phi: 32,000-48,000 steps of 32 clips).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn

from hip_lite.baselines import recipe
from hip_lite.baselines.observation import ObservationEncoder
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.text import SubgoalTokens, TextEncoder
from hip_lite.core.training import TrainResult, train_resumable
from hip_lite.envs.robot import N_JOINTS, STATE_DIM

# of what its training writes to the cache; bump when that changes (2: the encoder became a submodule)
CODE_VERSION = "transformer-bc-2"


@dataclass(frozen=True)
class TransformerBCConfig(recipe.BaselineConfig):
    """Transformer BC has no fields of its own: `BaselineConfig` as it is."""


transformer_bc_config = recipe.scaled_config(TransformerBCConfig)   # (env, scale) -> its config


class TransformerBC(nn.Module):
    """`ObservationEncoder` (x_t, w) -> the query's state -> (6 joint deltas, suction logit)."""

    def __init__(self, cfg: TransformerBCConfig, text_dim: int):
        super().__init__()
        self.cfg = cfg
        self.encoder = ObservationEncoder(text_dim, cfg.dim, cfg.layers, cfg.heads, cfg.halvings)
        self.head = nn.Linear(cfg.dim, STATE_DIM)
        self.register_buffer("action_mean", torch.zeros(N_JOINTS))   # of the demonstrations' joint deltas
        self.register_buffer("action_std", torch.ones(N_JOINTS))

    def forward(self, images: torch.Tensor, words: torch.Tensor, word_mask: torch.Tensor) -> torch.Tensor:
        """uint8 (B,H,W,3), word states (B,L,text_dim) with their valid mask (B,L) -> (B,7): standardised
        joint deltas and the suction logit."""
        return self.head(self.encoder(images, words, word_mask))

    @torch.no_grad()
    def predict_actions(self, images: np.ndarray, words: torch.Tensor, word_mask: torch.Tensor) -> np.ndarray:
        """The paper's actions (B,7) in robot units: joint deltas, and the suction on where its logit is > 0."""
        self.eval()
        return recipe.robot_actions(self(torch.from_numpy(np.ascontiguousarray(images)), words, word_mask), self)


class TransformerBCPolicy:
    """The trained network with its text encoder, as the closed loop runs it (`planners.policies.Policy`)."""

    def __init__(self, net: TransformerBC, lm: TextEncoder):
        self.net, self.tokens = net.eval(), SubgoalTokens(lm)

    def predict(self, frames: np.ndarray, subgoals: list[str]) -> np.ndarray:
        """a_t for each (x_t, w) pair: (B,H,W,3), B subgoals -> (B,7)."""
        return self.net.predict_actions(frames, *self.tokens(subgoals))

    def start(self, subgoal: str) -> Callable[[np.ndarray], np.ndarray]:
        """One attempt at w: each frame -> its next action (1,7). It keeps no history: a_t depends on x_t, w."""
        words, mask = self.tokens([subgoal])
        return lambda frame: self.net.predict_actions(frame[None], words, mask)


def train_transformer_bc(cfg: TransformerBCConfig, lm: TextEncoder, minutes: float | None = None, workers: int = 1,
                         cache: ArtifactCache | None = None) -> TrainResult:
    """Train (or resume, or load from the cache) the policy by behaviour cloning on the train tasks' demonstrations:
    MSE on the standardised joint deltas plus cross-entropy on the suction."""
    torch.manual_seed(cfg.seed)
    model = TransformerBC(cfg, lm.cfg.dim)

    def make_loss(net):
        demos, words, mask = recipe.demonstrations(cfg, lm, workers, cache)
        recipe.fit_joint_statistics(net, demos)
        actions = torch.from_numpy(demos.actions)

        def loss_fn(net, rng):
            clip, t = demos.draw(rng, cfg.batch_size)
            target = actions[clip, t]
            out = net(torch.from_numpy(demos.frames[clip, t]), words[clip], mask[clip])
            return recipe.cloning_errors(out, target, net).mean()
        return loss_fn

    identity = recipe.identity(cfg, model, lm)
    return train_resumable("transformer_bc", identity, CODE_VERSION, model, make_loss, cfg.steps, cfg.lr,
                           cfg.weight_decay, cfg.seed, minutes, cache,
                           warm_start=MODEL.warm_start(identity, cfg.env))


MODEL = TrainedModel("transformer-bc", "transformer_bc-{env}", config=transformer_bc_config,
                     build=lambda cfg, lm: TransformerBC(cfg, lm.cfg.dim), identity=recipe.identity,
                     train=train_transformer_bc, full_precision=("action_mean", "action_std"))


load_policy = recipe.policy_loader(MODEL, TransformerBCPolicy)   # (env, scale) -> the policy a planner runs
