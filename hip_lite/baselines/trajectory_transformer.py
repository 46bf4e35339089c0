"""Trajectory Transformer with oracle subgoals (Table 1): an autoregressive transformer over discretised actions.

In the manner of the Trajectory Transformer (Janner et al. 2021), small: every dimension of every action is
one token (each joint delta in one of `bins` bins spanning the demonstrations' range, the suction off or on),
and a causal transformer models the H = T-1 actions from x_t on, dimension by dimension, after one token that
holds (x_t, w) (`baselines.observation`'s encoder). It plans like the Action Diffuser (the subgoal's remaining
actions, padded past the clip's end with holding still, `demonstrations.action_sequences`), and like it
executes a sequence's first `replan_every` actions before decoding again from the frame they reach. Decoding
is greedy (the original searches with a beam; greedy is its beam of one).

Its data budget is Transformer BC's: the same (x_t, w) rows of the oracle's clips of the same 1,000 train
tasks, each with its action sequence, for the same 8,000 steps of 64.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hip_lite.baselines import recipe
from hip_lite.baselines.demonstrations import action_sequences
from hip_lite.baselines.observation import ObservationEncoder
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.core.text import SubgoalTokens, TextEncoder
from hip_lite.core.training import TrainResult, train_resumable
from hip_lite.envs.robot import N_JOINTS, STATE_DIM

CODE_VERSION = "trajectory-transformer-1"   # of what its training writes to the cache; bump when that changes


@dataclass(frozen=True)
class TrajectoryTransformerConfig(recipe.BaselineConfig):
    bins: int = 64              # per joint delta, uniform between the demonstrations' 0.5 and 99.5 percentiles
    horizon: int = FRAMES_PER_SUBGOAL - 1   # H: actions per decoded sequence, one subgoal's
    replan_every: int = 5       # actions executed before decoding again from the new frame


# (env, scale) -> its config; at ci 5 actions per sequence, so that decoding is quick
trajectory_transformer_config = recipe.scaled_config(TrajectoryTransformerConfig, horizon=5)


class TrajectoryTransformer(nn.Module):
    """p(token_i | (x_t, w), tokens < i) over the H x 7 tokens of an action sequence."""

    def __init__(self, cfg: TrajectoryTransformerConfig, text_dim: int):
        super().__init__()
        self.cfg = cfg
        self.encoder = ObservationEncoder(text_dim, cfg.dim, cfg.layers, cfg.heads, cfg.halvings)
        self.tokens = nn.Embedding(STATE_DIM * cfg.bins, cfg.dim)   # dimension d's bin b is token d * bins + b
        self.pos = nn.Parameter(torch.randn(1, cfg.horizon * STATE_DIM, cfg.dim) * 0.02)
        layer = nn.TransformerEncoderLayer(cfg.dim, cfg.heads, 4 * cfg.dim, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.dim)
        self.head = nn.Linear(cfg.dim, cfg.bins)
        self.register_buffer("low", torch.zeros(N_JOINTS))    # the bins' range per joint delta
        self.register_buffer("high", torch.ones(N_JOINTS))

    def logits(self, context: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
        """The next token's bin logits (B, n+1, bins) after the (x_t, w) token (B, dim) and the first n bins (B, n)."""
        n = bins.shape[1]
        dims = torch.arange(n) % STATE_DIM
        x = torch.cat([context[:, None], self.tokens(dims * self.cfg.bins + bins) + self.pos[:, :n]], dim=1)
        causal = torch.triu(torch.ones(n + 1, n + 1, dtype=torch.bool), 1)
        return self.head(self.norm(self.blocks(x, mask=causal)))

    def to_bins(self, actions: torch.Tensor) -> torch.Tensor:
        """Robot actions (..., 7) -> bins (..., 7): joints uniform in [low, high] (clamped), suction 0 or 1."""
        unit = (actions[..., :N_JOINTS] - self.low) / (self.high - self.low)
        joints = (unit * self.cfg.bins).long().clamp(0, self.cfg.bins - 1)
        return torch.cat([joints, (actions[..., N_JOINTS:] > 0.5).long()], dim=-1)

    def to_actions(self, bins: torch.Tensor) -> torch.Tensor:
        """Bins (..., 7) -> robot actions: each joint bin's centre, the suction as it is."""
        joints = self.low + (bins[..., :N_JOINTS].float() + 0.5) / self.cfg.bins * (self.high - self.low)
        return torch.cat([joints, bins[..., N_JOINTS:].float()], dim=-1)

    @torch.no_grad()
    def decode(self, images: np.ndarray, words: torch.Tensor, word_mask: torch.Tensor) -> np.ndarray:
        """Greedy decoding of action sequences (B,H,7) in robot units for B (x_t, w) pairs."""
        self.eval()
        context = self.encoder(torch.from_numpy(np.ascontiguousarray(images)), words, word_mask)
        bins = torch.zeros(len(images), 0, dtype=torch.long)
        for i in range(self.cfg.horizon * STATE_DIM):
            logits = self.logits(context, bins)[:, -1]
            if i % STATE_DIM == N_JOINTS:
                logits = logits[:, :2]                        # the suction has two values
            bins = torch.cat([bins, logits.argmax(-1, keepdim=True)], dim=1)
        return self.to_actions(bins.reshape(len(images), self.cfg.horizon, STATE_DIM)).numpy().astype(np.float64)


class TrajectoryTransformerPolicy:
    """The trained network with its text encoder, as the closed loop runs it (`planners.policies.Policy`)."""

    def __init__(self, net: TrajectoryTransformer, lm: TextEncoder):
        self.net, self.tokens = net.eval(), SubgoalTokens(lm)

    def predict(self, frames: np.ndarray, subgoals: list[str]) -> np.ndarray:
        """a_t for each (x_t, w) pair, the first action of a decoded sequence: (B,H,W,3), B subgoals -> (B,7)."""
        return self.net.decode(frames, *self.tokens(subgoals))[:, 0]

    def start(self, subgoal: str) -> Callable[[np.ndarray], np.ndarray]:
        """One attempt at w: each frame -> a decoded sequence's first `replan_every` actions."""
        words, mask = self.tokens([subgoal])
        every = self.net.cfg.replan_every
        return lambda frame: self.net.decode(frame[None], words, mask)[0, :every]


def train_trajectory_transformer(cfg: TrajectoryTransformerConfig, lm: TextEncoder, minutes: float | None = None,
                                 workers: int = 1, cache: ArtifactCache | None = None) -> TrainResult:
    """Train (or resume, or load from the cache) by next-token cross-entropy on the discretised action
    sequences of the train tasks' demonstrations, given (x_t, w)."""
    torch.manual_seed(cfg.seed)
    model = TrajectoryTransformer(cfg, lm.cfg.dim)

    def make_loss(net):
        demos, words, mask = recipe.demonstrations(cfg, lm, workers, cache)
        joints = torch.from_numpy(demos.actions[..., :N_JOINTS].reshape(-1, N_JOINTS))
        net.low.copy_(torch.quantile(joints, 0.005, dim=0))
        net.high.copy_(torch.quantile(joints, 0.995, dim=0) + 1e-4)   # + : a joint the oracle never turns
        bins = net.to_bins(action_sequences(demos, cfg.horizon)).flatten(1)   # (N, (T-1 + H-1) * 7)
        ahead = torch.arange(cfg.horizon * STATE_DIM)

        def loss_fn(net, rng):
            clip, t = demos.draw(rng, cfg.batch_size)
            target = bins[torch.from_numpy(clip)[:, None], torch.from_numpy(t)[:, None] * STATE_DIM + ahead]
            context = net.encoder(torch.from_numpy(demos.frames[clip, t]), words[clip], mask[clip])
            logits = net.logits(context, target[:, :-1])
            return F.cross_entropy(logits.flatten(0, 1), target.flatten())
        return loss_fn

    identity = recipe.identity(cfg, model, lm)
    return train_resumable("trajectory_transformer", identity, CODE_VERSION, model, make_loss, cfg.steps, cfg.lr,
                           cfg.weight_decay, cfg.seed, minutes, cache, warm_start=MODEL.warm_start(identity, cfg.env))


MODEL = TrainedModel("trajectory-transformer", "trajectory_transformer-{env}", config=trajectory_transformer_config,
                     build=lambda cfg, lm: TrajectoryTransformer(cfg, lm.cfg.dim), identity=recipe.identity,
                     train=train_trajectory_transformer, full_precision=("low", "high"))


load_policy = recipe.policy_loader(MODEL, TrajectoryTransformerPolicy)   # (env, scale) -> the policy a planner runs
