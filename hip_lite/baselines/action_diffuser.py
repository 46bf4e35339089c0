"""Action Diffuser with oracle subgoals (Table 1): {a_t, ..., a_{t+H-1}} ~ p(. | x_t, w), a diffusion model
over action sequences.

An action planner in the manner of Diffuser (Janner et al. 2022) and the Decision Diffuser (Ajay et al. 2022):
it plans the subgoal's actions directly, with no video in between. The same observation encoder as
Transformer BC (`baselines.observation`) turns (x_t, w) into one vector; a small transformer over the H noisy
action tokens, with that vector and the diffusion step as two more tokens, predicts the denoising target.
The recipe is the video model's (`visual.diffusion`): cosine schedule, v-prediction, min-SNR weights, DDIM.

Its target from row (x_t, w) of an oracle clip is the H = T-1 actions from t on, padded past the clip's
end with holding still (no joint motion, the suction as it was): the subgoal's remaining actions, as the
paper writes it. In closed loop it samples a sequence from the latest frame, executes its first
`replan_every` actions and samples again from the frame they reach (receding horizon), so one attempt at
w is T-1 actions like every planner's.

Its data budget is Transformer BC's: the same (x_t, w) rows of the oracle's clips of the same 1,000 train
tasks (`baselines.demonstrations`), each with its action sequence, for the same 8,000 steps of 64.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from torch import nn

from hip_lite.baselines import recipe
from hip_lite.baselines.demonstrations import action_sequences
from hip_lite.baselines.observation import ObservationEncoder
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.core.text import SubgoalTokens, TextEncoder
from hip_lite.core.training import TrainResult, train_resumable
from hip_lite.envs.robot import N_JOINTS, STATE_DIM
from hip_lite.visual import diffusion

CODE_VERSION = "action-diffuser-1"   # of what its training writes to the cache; bump when that changes


@dataclass(frozen=True)
class ActionDiffuserConfig(recipe.BaselineConfig):
    denoiser_layers: int = 2
    horizon: int = FRAMES_PER_SUBGOAL - 1   # H: actions per sampled sequence, one subgoal's
    replan_every: int = 5       # actions executed before sampling again from the new frame
    sample_steps: int = 10      # DDIM steps per sampled sequence


action_diffuser_config = recipe.scaled_config(ActionDiffuserConfig)   # (env, scale) -> its config


class ActionDiffuser(nn.Module):
    """v(z_k, k | x_t, w): the denoising target of a noisy standardised action sequence z_k (B, H, 7)."""

    def __init__(self, cfg: ActionDiffuserConfig, text_dim: int):
        super().__init__()
        self.cfg = cfg
        self.encoder = ObservationEncoder(text_dim, cfg.dim, cfg.layers, cfg.heads, cfg.halvings)
        self.actions_in = nn.Linear(STATE_DIM, cfg.dim)
        self.step = nn.Sequential(nn.Linear(cfg.dim, cfg.dim), nn.SiLU(), nn.Linear(cfg.dim, cfg.dim))
        self.pos = nn.Parameter(torch.randn(1, cfg.horizon, cfg.dim) * 0.02)
        layer = nn.TransformerEncoderLayer(cfg.dim, cfg.heads, 4 * cfg.dim, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.denoiser = nn.TransformerEncoder(layer, cfg.denoiser_layers, enable_nested_tensor=False)
        self.out = nn.Sequential(nn.LayerNorm(cfg.dim), nn.Linear(cfg.dim, STATE_DIM))
        self.register_buffer("action_mean", torch.zeros(N_JOINTS))   # of the demonstrations' joint deltas
        self.register_buffer("action_std", torch.ones(N_JOINTS))

    def forward(self, z_k: torch.Tensor, k: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """z_k (B,H,7), steps k (B,), the encoder's (x_t, w) vector (B,dim) -> v (B,H,7)."""
        step = self.step(diffusion.timestep_embedding(k, self.cfg.dim))
        x = torch.cat([context[:, None], step[:, None], self.actions_in(z_k) + self.pos], dim=1)
        return self.out(self.denoiser(x)[:, 2:])

    def to_actions(self, z: torch.Tensor) -> torch.Tensor:
        """The inverse of `recipe.standardised`, the suction on where it is > 0."""
        return torch.cat([z[..., :N_JOINTS] * self.action_std + self.action_mean,
                          (z[..., N_JOINTS:] > 0).float()], dim=-1)

    @torch.no_grad()
    def sample(self, images: np.ndarray, words: torch.Tensor, word_mask: torch.Tensor,
               generator: torch.Generator | None = None) -> np.ndarray:
        """Action sequences (B,H,7) in robot units for B (x_t, w) pairs, by DDIM from pure noise."""
        self.eval()
        context = self.encoder(torch.from_numpy(np.ascontiguousarray(images)), words, word_mask)

        def denoise(z, k):
            eps = diffusion.eps_from_v(z, k, self(z, k, context))
            return eps, eps          # no unconditional branch: omega = 1 is the plain conditional model

        z0 = diffusion.ddim_sample(denoise, (len(images), self.cfg.horizon, STATE_DIM), self.cfg.sample_steps,
                                   omega=1.0, generator=generator)
        return self.to_actions(z0).numpy().astype(np.float64)


class ActionDiffuserPolicy:
    """The trained network with its text encoder, as the closed loop runs it (`planners.policies.Policy`)."""

    def __init__(self, net: ActionDiffuser, lm: TextEncoder, seed: int = 0):
        self.net, self.tokens = net.eval(), SubgoalTokens(lm)
        self.generator = torch.Generator().manual_seed(seed)

    def predict(self, frames: np.ndarray, subgoals: list[str]) -> np.ndarray:
        """a_t for each (x_t, w) pair, the first action of a sampled sequence: (B,H,W,3), B subgoals -> (B,7)."""
        return self.net.sample(frames, *self.tokens(subgoals), generator=self.generator)[:, 0]

    def start(self, subgoal: str) -> Callable[[np.ndarray], np.ndarray]:
        """One attempt at w: each frame -> a sampled sequence's first `replan_every` actions."""
        words, mask = self.tokens([subgoal])
        every = self.net.cfg.replan_every
        return lambda frame: self.net.sample(frame[None], words, mask, generator=self.generator)[0, :every]


def train_action_diffuser(cfg: ActionDiffuserConfig, lm: TextEncoder, minutes: float | None = None,
                          workers: int = 1, cache: ArtifactCache | None = None) -> TrainResult:
    """Train (or resume, or load from the cache) the denoiser on the train tasks' demonstrations: the
    min-SNR weighted v-prediction loss of their action sequences, given (x_t, w)."""
    torch.manual_seed(cfg.seed)
    model = ActionDiffuser(cfg, lm.cfg.dim)

    def make_loss(net):
        demos, words, mask = recipe.demonstrations(cfg, lm, workers, cache)
        recipe.fit_joint_statistics(net, demos)
        sequences = recipe.standardised(action_sequences(demos, cfg.horizon), net)
        ahead = torch.arange(cfg.horizon)

        def loss_fn(net, rng):
            clip, t = demos.draw(rng, cfg.batch_size)
            z0 = sequences[torch.from_numpy(clip)[:, None], torch.from_numpy(t)[:, None] + ahead]
            k = torch.from_numpy(rng.integers(0, diffusion.K, cfg.batch_size))
            noise = torch.from_numpy(rng.standard_normal(z0.shape).astype(np.float32))
            context = net.encoder(torch.from_numpy(demos.frames[clip, t]), words[clip], mask[clip])
            v = net(diffusion.q_sample(z0, k, noise), k, context)
            errors = ((v - diffusion.v_target(z0, k, noise)) ** 2).mean(dim=(1, 2))
            return (diffusion.min_snr_weight(k) * errors).mean()
        return loss_fn

    identity = recipe.identity(cfg, model, lm)
    return train_resumable("action_diffuser", identity, CODE_VERSION, model, make_loss, cfg.steps, cfg.lr,
                           cfg.weight_decay, cfg.seed, minutes, cache,
                           warm_start=MODEL.warm_start(identity, cfg.env))


MODEL = TrainedModel("action-diffuser", "action_diffuser-{env}", config=action_diffuser_config,
                     build=lambda cfg, lm: ActionDiffuser(cfg, lm.cfg.dim), identity=recipe.identity,
                     train=train_action_diffuser, full_precision=("action_mean", "action_std"))


load_policy = recipe.policy_loader(MODEL, ActionDiffuserPolicy)   # (env, scale) -> the policy a planner runs
