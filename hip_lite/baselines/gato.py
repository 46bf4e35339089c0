"""Gato with oracle subgoals (Table 1): a causal transformer over interleaved frame and action tokens.

In the manner of Gato (Reed et al. 2022), small: the subgoal w's word states come first, then for each of
the last `context` steps of the attempt the frame x_j as 3x4 patch tokens (`baselines.observation`'s conv
stem) followed by the action a_j as one token. Attention is causal, so a_j is read off the last patch token
of x_j, seeing w, the earlier frames and actions, and x_j, but not a_j itself. Unlike Transformer BC it
remembers what it saw and did within the attempt, which lets it tell a half-done subgoal from a fresh one.

It trains by behaviour cloning on windows of the oracle's demonstrations (`baselines.demonstrations`): every
step of a window is a target (MSE on the standardised joint deltas, cross-entropy on the suction), as Gato
trains on every action of a sequence. Its data budget is Transformer BC's: the same clips of the same 1,000
train tasks, 8,000 steps of 64 windows.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn

from hip_lite.action.encoders import to_float_images
from hip_lite.baselines import recipe
from hip_lite.baselines.observation import conv_stem
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.text import TEXT_TOKENS, SubgoalTokens, TextEncoder
from hip_lite.core.training import TrainResult, train_resumable
from hip_lite.envs.robot import N_JOINTS, STATE_DIM

CODE_VERSION = "gato-1"   # of what its training writes to the cache; bump when that changes


@dataclass(frozen=True)
class GatoConfig(recipe.BaselineConfig):
    context: int = 4            # steps of the attempt it sees: frames x_{t-3..t} and actions a_{t-3..t-1}


gato_config = recipe.scaled_config(GatoConfig)   # (env, scale) -> its config


class Gato(nn.Module):
    """[words of w; (patches of x_j, token of a_j) for each step j] -> causal transformer -> a_j at x_j's last patch."""

    def __init__(self, cfg: GatoConfig, text_dim: int):
        super().__init__()
        self.cfg = cfg
        self.stem = conv_stem(cfg.dim, cfg.halvings)
        self.patches = (48 >> cfg.halvings) * (64 >> cfg.halvings)
        self.words = nn.Linear(text_dim, cfg.dim)
        self.actions_in = nn.Linear(STATE_DIM, cfg.dim)
        self.word_pos = nn.Parameter(torch.randn(1, TEXT_TOKENS, cfg.dim) * 0.02)
        self.patch_pos = nn.Parameter(torch.randn(1, 1, self.patches, cfg.dim) * 0.02)
        self.step_pos = nn.Parameter(torch.randn(1, cfg.context, 1, cfg.dim) * 0.02)
        self.action_type = nn.Parameter(torch.zeros(1, 1, 1, cfg.dim))
        layer = nn.TransformerEncoderLayer(cfg.dim, cfg.heads, 4 * cfg.dim, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(cfg.dim)
        self.head = nn.Linear(cfg.dim, STATE_DIM)
        self.register_buffer("action_mean", torch.zeros(N_JOINTS))   # of the demonstrations' joint deltas
        self.register_buffer("action_std", torch.ones(N_JOINTS))

    def forward(self, frames: torch.Tensor, actions: torch.Tensor, valid: torch.Tensor, words: torch.Tensor,
                word_mask: torch.Tensor) -> torch.Tensor:
        """uint8 frames (B,K,H,W,3), robot actions (B,K,7) (the last one is never read), which steps are real
        (B,K) and w's word states (B,L,text_dim) with their mask -> (B,K,7): each step's standardised joint
        deltas and suction logit."""
        B, K = frames.shape[:2]
        n = int(word_mask.sum(1).max())
        patches = self.stem(to_float_images(frames.flatten(0, 1))).flatten(2).transpose(1, 2)
        patches = patches.reshape(B, K, self.patches, -1) + self.patch_pos + self.step_pos[:, :K]
        acts = self.actions_in(recipe.standardised(actions, self))[:, :, None] + self.action_type + self.step_pos[:, :K]
        steps = torch.cat([patches, acts], dim=2).flatten(1, 2)                  # (B, K * (patches + 1), dim)
        x = torch.cat([self.words(words[:, :n]) + self.word_pos[:, :n], steps], dim=1)
        per_step = valid[:, :, None].expand(-1, -1, self.patches + 1).flatten(1)
        ignored = ~torch.cat([word_mask[:, :n], per_step], dim=1)
        causal = torch.triu(torch.ones(x.shape[1], x.shape[1], dtype=torch.bool), 1)
        h = self.norm(self.blocks(x, mask=causal, src_key_padding_mask=ignored))
        last_patch = n + torch.arange(K) * (self.patches + 1) + self.patches - 1
        return self.head(h[:, last_patch])

    @torch.no_grad()
    def next_actions(self, frames: np.ndarray, actions: np.ndarray, words: torch.Tensor,
                     word_mask: torch.Tensor) -> np.ndarray:
        """a_t in robot units (B,7) from each attempt's last K frames (B,K,H,W,3) and the K-1 actions between
        them (B,K-1,7): the joint deltas, and the suction on where its logit is > 0."""
        self.eval()
        B, K = frames.shape[:2]
        acts = torch.cat([torch.from_numpy(actions).float(), torch.zeros(B, 1, STATE_DIM)], dim=1)
        out = self(torch.from_numpy(np.ascontiguousarray(frames)), acts, torch.ones(B, K, dtype=torch.bool),
                   words, word_mask)[:, -1]
        return recipe.robot_actions(out, self)


class GatoPolicy:
    """The trained network with its text encoder, as the closed loop runs it (`planners.policies.Policy`)."""

    def __init__(self, net: Gato, lm: TextEncoder):
        self.net, self.tokens = net.eval(), SubgoalTokens(lm)

    def predict(self, frames: np.ndarray, subgoals: list[str]) -> np.ndarray:
        """a_t for each (x_t, w) pair seen as an attempt's first step: (B,H,W,3), B subgoals -> (B,7)."""
        return self.net.next_actions(frames[:, None], np.zeros((len(frames), 0, STATE_DIM)), *self.tokens(subgoals))

    def start(self, subgoal: str) -> Callable[[np.ndarray], np.ndarray]:
        """One attempt at w: each frame -> its next action (1,7), from the attempt's last K frames and actions."""
        words, mask = self.tokens([subgoal])
        frames, actions = [], []
        K = self.net.cfg.context

        def act(frame: np.ndarray) -> np.ndarray:
            frames.append(frame)
            k = min(K, len(frames))                                   # the window: the last k frames
            between = np.array(actions[len(actions) - (k - 1):]).reshape(1, k - 1, STATE_DIM)
            action = self.net.next_actions(np.stack(frames[-k:])[None], between, words, mask)
            actions.append(action[0])
            return action
        return act


def windows(t: np.ndarray, context: int) -> tuple[np.ndarray, np.ndarray]:
    """The steps (B,K) of the windows that end at steps t (B,), and which are real (>= 0); the others are
    clamped to step 0 and masked."""
    steps = t[:, None] - np.arange(context)[::-1]
    return np.maximum(steps, 0), steps >= 0


def train_gato(cfg: GatoConfig, lm: TextEncoder, minutes: float | None = None, workers: int = 1,
               cache: ArtifactCache | None = None) -> TrainResult:
    """Train (or resume, or load from the cache) by behaviour cloning on windows of the train tasks'
    demonstrations: every real step of a window is a target."""
    torch.manual_seed(cfg.seed)
    model = Gato(cfg, lm.cfg.dim)

    def make_loss(net):
        demos, words, mask = recipe.demonstrations(cfg, lm, workers, cache)
        recipe.fit_joint_statistics(net, demos)
        actions = torch.from_numpy(demos.actions)

        def loss_fn(net, rng):
            clip, t = demos.draw(rng, cfg.batch_size)
            steps, real = windows(t, cfg.context)
            target = actions[clip[:, None], steps]
            real = torch.from_numpy(real)
            out = net(torch.from_numpy(demos.frames[clip[:, None], steps]), target, real, words[clip], mask[clip])
            return (recipe.cloning_errors(out, target, net) * real).sum() / real.sum()
        return loss_fn

    identity = recipe.identity(cfg, model, lm)
    return train_resumable("gato", identity, CODE_VERSION, model, make_loss, cfg.steps, cfg.lr, cfg.weight_decay,
                           cfg.seed, minutes, cache, warm_start=MODEL.warm_start(identity, cfg.env))


MODEL = TrainedModel("gato", "gato-{env}", config=gato_config, build=lambda cfg, lm: Gato(cfg, lm.cfg.dim),
                     identity=recipe.identity, train=train_gato, full_precision=("action_mean", "action_std"))


load_policy = recipe.policy_loader(MODEL, GatoPolicy)   # (env, scale) -> the policy a planner runs
