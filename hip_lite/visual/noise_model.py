"""The latent video diffusion model p_phi(tau_x | w, x_1) (paper section 2.2, appendix C.2).

eps_phi(z_k, l_enc(w), v_enc(x_1), k) is a small 2-D UNet over the packed tri-plane canvas
(C x 40 x 16, see video_autoencoder.py). Conditioning:
- the first frame: v_enc of the first frame tiled T times, concatenated to the noisy latent as
  extra input channels (PVDM's way of conditioning on frames);
- the subgoal text: cross-attention from the UNet's low-resolution feature maps to the frozen LM's
  per-word states (as LDM does), because pooled text features lose which colour is which;
- the noise level: a sinusoidal embedding added inside every residual block;
- grounding maps (grounding.py): where in the first frame the text's pick and place are, as extra
  input channels, from a head trained with its own cross-entropy beside the diffusion loss.
During training the text is replaced by a learned null token with probability `p_uncond`, so one
network gives both eps(z_k, w, k) and eps(z_k, k) for classifier-free guidance.

The network predicts v (diffusion.py); EMA weights are what sampling uses.
"""
from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hip_lite.core.scales import get_scale
from hip_lite.core.scene import calibrated
from hip_lite.core.text import TEXT_TOKENS, TextEncoder
from hip_lite.core.weights import fingerprint
from hip_lite.envs import domain_settings
from hip_lite.visual import diffusion
from hip_lite.visual.grounding import GroundingHead, grounding_loss
from hip_lite.visual.video_autoencoder import TriplaneAutoencoder

# A confident grounding head's softmax underflows to denormal floats, which x86 CPUs compute many times
# slower; in the convolutions that read its maps they made a training step ~1.5x slower (object-arrange:
# 1.19-1.31 s vs 0.83 s, `benchmarks.diffusion_step_seconds`). Flush them to zero; threads started later
# inherit the mode.
torch.set_flush_denormal(True)

CODE_VERSION = "video-diffusion-1"   # of what its training writes to the cache: runs, checkpoints, snapshots


@dataclass(frozen=True)
class DiffusionConfig:
    env: str = "paint-block"
    train_tasks: int = 1000
    width: int = 48            # UNet channels at full resolution (x2 at the two lower levels); 1.8M
                               # parameters, ~0.9 s per step of 32 on one core (64: 3.1M, 1.5 s)
    heads: int = 4
    p_uncond: float = 0.1      # probability of the null text token in training
    steps: int = 32000         # a budget, not the model's identity: raise it and rerun to train on
                               # (a fresh machine continues from the released weights); per domain at
                               # full scale: its domain settings (`envs.SETTINGS`)
    batch_size: int = 32
    lr: float = 3e-4
    ema: float = 0.999
    snapshot_every: int = 1000  # EMA snapshots kept for the plan-accuracy-vs-training-time curve
    seed: int = 0
    grounding_heads: int = 4   # grounding maps as input channels (0: none, as the first releases had)
    grounding_weight: float = 1.0  # of the grounding cross-entropy, beside the diffusion loss
    condition: str = "subgoal"     # the text it reads: the subgoal w (HiP) or the whole goal g (UniPi, baselines/unipi.py)
    map_labels: str = "own"        # the pick / place maps it reads in training: its own head's, or "bilinear": the
                                   # demonstration's own pick and place points spread over the cells around them
                                   # (`grounding.bilinear_targets`), as precise as a planning-time head can make them
    extra_tasks: int = 0           # more seen tasks (seed `envs.EXTRA_SEED`) beside `train_tasks`: D_video grown to the
                                   # paper's size, trained on from the model without them (`video_diffusion`)
    recovery_tasks: int = 0        # and the recovery clips of this many more (`recovery_clips`), trained on likewise
    start: str = "release"         # where a run with nothing of its own starts: "release" (the released or parent
                                   # models, `video_diffusion`), "scratch" (random weights) or "init" (given weights,
                                   # e.g. the corpus-pretrained model: `visual.pretraining`)


# fields added after the first releases: left out of the identity at these values, so that those
# releases and checkpoints keep their identity (and a grounded model can start from them)
_LATER_FIELDS = {"grounding_heads": 0, "grounding_weight": 1.0}
# left out of every identity at its default (the released models predate it)
_DEFAULT_OMITTED = {"condition": "subgoal", "map_labels": "own", "extra_tasks": 0, "recovery_tasks": 0,
                    "start": "release"}
STARTS = ("release", "scratch", "init")


# D_video grown towards the paper's 100,000 clips, per calibrated domain, in steps: this many more seen tasks
# (seed `envs.EXTRA_SEED`, whose first ones f_phi's grown cycle reads); the last is the domain's, and each model
# is trained on from the one of the step before (`fewer_tasks`), the first from the one without them
GROWN_TASKS = {"object-arrange": (6000, 12000), "paint-block": (6000, 10000)}


def diffusion_config(env: str, scale: str) -> DiffusionConfig:
    """`full` (the domain's step budget: `envs.SETTINGS`) or `ci` (a tiny net for 100 steps)."""
    full = DiffusionConfig(env=env, **domain_settings(env).diffusion)
    if calibrated(env):   # trained on from the release that read its own head's maps (`_from_own_maps`)
        full = replace(full, map_labels="bilinear", extra_tasks=GROWN_TASKS.get(env, (0,))[-1])
    if get_scale(scale).name == "full":
        return full
    # ci: a tiny net for 100 steps; lr 1e-3 so that its loss visibly falls in that time (at 3e-4 it
    # fell 3% in 80 steps, 33% in 200)
    return replace(full, train_tasks=get_scale(scale).train_tasks, steps=100, batch_size=16, width=16, ema=0.99,
                   snapshot_every=50, lr=1e-3, extra_tasks=0, recovery_tasks=0)


def fewer_tasks(cfg: DiffusionConfig) -> DiffusionConfig:
    """The config of the model a grown one is trained on from: the same without its recovery clips, else with
    D_video's step of growth before its own (`GROWN_TASKS`), else without extra tasks."""
    if cfg.recovery_tasks:
        return replace(cfg, recovery_tasks=0)
    return replace(cfg, extra_tasks=max(n for n in (0, *GROWN_TASKS.get(cfg.env, ())) if n < cfg.extra_tasks))


# --- the network ---------------------------------------------------------------------------------
def _norm(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, c), c)


class _ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, emb: int):
        super().__init__()
        self.in_layers = nn.Sequential(_norm(cin), nn.SiLU(), nn.Conv2d(cin, cout, 3, padding=1))
        self.emb = nn.Linear(emb, cout)
        self.out_layers = nn.Sequential(_norm(cout), nn.SiLU(), nn.Conv2d(cout, cout, 3, padding=1))
        nn.init.zeros_(self.out_layers[-1].weight)
        nn.init.zeros_(self.out_layers[-1].bias)
        self.skip = nn.Conv2d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x, emb):
        h = self.in_layers(x) + self.emb(emb)[:, :, None, None]
        return self.skip(x) + self.out_layers(h)


class _AttentionBlock(nn.Module):
    """Self-attention over the canvas (lets the three planes talk) + cross-attention to the text."""

    def __init__(self, c: int, text_dim: int, heads: int):
        super().__init__()
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(c), nn.LayerNorm(c), nn.LayerNorm(c)
        self.self_attn = nn.MultiheadAttention(c, heads, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(c, heads, kdim=text_dim, vdim=text_dim, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(c, 2 * c), nn.GELU(), nn.Linear(2 * c, c))

    def forward(self, x, text, text_mask):
        B, C, H, W = x.shape
        h = x.flatten(2).transpose(1, 2)                           # (B, HW, C)
        n = self.norm1(h)
        h = h + self.self_attn(n, n, n, need_weights=False)[0]
        h = h + self.cross_attn(self.norm2(h), text, text, key_padding_mask=~text_mask, need_weights=False)[0]
        h = h + self.mlp(self.norm3(h))
        return h.transpose(1, 2).reshape(B, C, H, W)


class NoiseModel(nn.Module):
    """UNet with three levels (40x16 -> 20x8 -> 10x4); attention at the two lower levels."""

    def __init__(self, cfg: DiffusionConfig, latent_channels: int, text_dim: int):
        super().__init__()
        c, e = cfg.width, 4 * cfg.width
        c2 = 2 * c
        self.time = nn.Sequential(nn.Linear(c, e), nn.SiLU(), nn.Linear(e, e))
        self.null_text = nn.Parameter(torch.randn(1, 1, text_dim) * 0.02)
        self.grounding = GroundingHead(latent_channels, text_dim, cfg.grounding_heads) if cfg.grounding_heads else None
        self.inp = nn.Conv2d(2 * latent_channels + cfg.grounding_heads, c, 3, padding=1)
        self.down1 = _ResBlock(c, c, e)
        self.down2 = _ResBlock(c, c2, e)
        self.attn2 = _AttentionBlock(c2, text_dim, cfg.heads)
        self.down3 = _ResBlock(c2, c2, e)
        self.attn3 = _AttentionBlock(c2, text_dim, cfg.heads)
        self.mid = _ResBlock(c2, c2, e)
        self.up3 = _ResBlock(2 * c2, c2, e)
        self.uattn3 = _AttentionBlock(c2, text_dim, cfg.heads)
        self.up2 = _ResBlock(2 * c2, c2, e)
        self.uattn2 = _AttentionBlock(c2, text_dim, cfg.heads)
        self.up1 = _ResBlock(c2 + c, c, e)
        self.out = nn.Sequential(_norm(c), nn.SiLU(), nn.Conv2d(c, latent_channels, 3, padding=1))
        nn.init.zeros_(self.out[-1].weight)
        nn.init.zeros_(self.out[-1].bias)
        self.width = c

    def null_tokens(self, batch: int, length: int = TEXT_TOKENS) -> tuple[torch.Tensor, torch.Tensor]:
        """The null text: one learned token, everything else masked (`length` tokens, as the texts it stands in for)."""
        tokens = torch.zeros(batch, length, self.null_text.shape[-1])
        tokens[:, :1] = self.null_text
        mask = torch.zeros(batch, length, dtype=torch.bool)
        mask[:, 0] = True
        return tokens, mask

    def forward(self, z_k, k, first, text, text_mask, grounding_logits=None):
        """v-prediction for noisy latents z_k (B,C,40,16) at steps k given the first-frame latent and text;
        `grounding_logits` (B, heads, 192): the maps to read instead of this network's head's."""
        emb = self.time(diffusion.timestep_embedding(k, self.width))
        inputs = [z_k, first]
        if self.grounding is not None:
            inputs.append(self.grounding.channels(first, text, text_mask, grounding_logits))
        h1 = self.down1(self.inp(torch.cat(inputs, dim=1)), emb)                 # 40 x 16
        h2 = self.attn2(self.down2(F.avg_pool2d(h1, 2), emb), text, text_mask)      # 20 x 8
        h3 = self.attn3(self.down3(F.avg_pool2d(h2, 2), emb), text, text_mask)      # 10 x 4
        h = self.mid(h3, emb)
        h = self.uattn3(self.up3(torch.cat([h, h3], 1), emb), text, text_mask)
        h = F.interpolate(h, scale_factor=2, mode="nearest")
        h = self.uattn2(self.up2(torch.cat([h, h2], 1), emb), text, text_mask)
        h = F.interpolate(h, scale_factor=2, mode="nearest")
        return self.out(self.up1(torch.cat([h, h1], 1), emb))


def _weighted_errors(net: "NoiseModel", z0, first, text, text_mask, k, noise, grounding_logits=None) -> torch.Tensor:
    """Per-sample min-SNR-weighted v-prediction error: the training loss before the batch mean."""
    v = net(diffusion.q_sample(z0, k, noise), k, first, text, text_mask, grounding_logits)
    return diffusion.min_snr_weight(k) * ((v - diffusion.v_target(z0, k, noise)) ** 2).mean(dim=(1, 2, 3))


class VideoDiffusion(nn.Module):
    """The trained network, its EMA copy (used for sampling) and the latent standardisation."""

    def __init__(self, cfg: DiffusionConfig, latent_channels: int, text_dim: int):
        super().__init__()
        self.cfg = cfg
        self.net = NoiseModel(cfg, latent_channels, text_dim)
        self.ema = copy.deepcopy(self.net).requires_grad_(False)
        self.register_buffer("latent_mean", torch.zeros(1, latent_channels, 1, 1))
        self.register_buffer("latent_std", torch.ones(1, latent_channels, 1, 1))
        self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        # channels-last: oneDNN's convolutions on a CPU ~10-15 % faster, in training and sampling alike
        self.to(memory_format=torch.channels_last)

    @torch.no_grad()
    def update_ema(self) -> None:
        """EMA with a warm-up (decay (1+n)/(10+n) early on), so short runs are not dominated by the init."""
        n = int(self.ema_updates)
        decay = min(self.cfg.ema, (1 + n) / (10 + n))
        for e, p in zip(self.ema.parameters(), self.net.parameters()):
            e.lerp_(p, 1 - decay)
        self.ema_updates += 1

    def standardise(self, z: torch.Tensor) -> torch.Tensor:
        return (z - self.latent_mean) / self.latent_std

    def unstandardise(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.latent_std + self.latent_mean

    def loss(self, z0, first, text, text_mask, rng: np.random.Generator, cells=None,
             pick_place_logits=None) -> torch.Tensor:
        """min-SNR-weighted v-prediction loss on standardised latents, text dropped with p_uncond; plus
        the weighted grounding cross-entropy when the demonstrations' pick / place `cells` are given.
        `pick_place_logits` (B, 2, 192): the pick and place maps the network reads (`map_labels`), its own
        head giving the free ones."""
        grounding = 0.0
        if cells is not None and self.net.grounding is not None:
            grounding = self.cfg.grounding_weight * grounding_loss(self.net.grounding, first, text, text_mask, cells)
        return self.diffusion_loss(z0, first, text, text_mask, rng, pick_place_logits) + grounding

    def diffusion_loss(self, z0, first, text, text_mask, rng: np.random.Generator,
                       pick_place_logits=None) -> torch.Tensor:
        """The denoising part alone: what `denoising_loss` reports."""
        B = len(z0)
        k = torch.from_numpy(rng.integers(0, diffusion.K, B))
        noise = torch.from_numpy(rng.standard_normal(z0.shape).astype(np.float32))
        drop = torch.from_numpy(rng.random(B) < self.cfg.p_uncond)
        null, null_mask = self.net.null_tokens(B, text.shape[1])
        logits = None
        if pick_place_logits is not None:     # the maps read from the text it keeps (null text: no maps at all)
            own = self.net.grounding.logits(first, text, text_mask)
            logits = torch.cat([pick_place_logits, own[:, pick_place_logits.shape[1]:]], 1)
        text = torch.where(drop[:, None, None], null, text)
        text_mask = torch.where(drop[:, None], null_mask, text_mask)
        return _weighted_errors(self.net, z0, first, text, text_mask, k, noise, logits).mean()

    @torch.no_grad()
    def denoising_errors(self, z0, first, text, text_mask, k, noise, grounding_logits=None) -> torch.Tensor:
        """Per-sample weighted v-prediction error of the EMA network at the given (k, noise), text kept:
        a Monte-Carlo estimate of the negative ELBO up to weights and constants, for comparing how
        well different texts explain the same video (appendix E.1's likelihood comparator)."""
        return _weighted_errors(self.ema, z0, first, text, text_mask, k, noise, grounding_logits)

    def denoiser(self, first, text, text_mask, grounding_logits=None) -> diffusion.Denoiser:
        """(eps_uncond, eps_cond) from the EMA network, both in one batched call (the unconditional half
        sees no maps, whatever `grounding_logits` says: `GroundingHead.channels`)."""
        B = len(first)
        null, null_mask = self.ema.null_tokens(B, text.shape[1])
        logits = None if grounding_logits is None else torch.cat([grounding_logits, grounding_logits])

        def denoise(z_k, k):
            v = self.ema(torch.cat([z_k, z_k]), torch.cat([k, k]), torch.cat([first, first]),
                         torch.cat([null, text]), torch.cat([null_mask, text_mask]), logits)
            eps = diffusion.eps_from_v(torch.cat([z_k, z_k]), torch.cat([k, k]), v)
            return eps[:B], eps[B:]
        return denoise


def identity(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: TextEncoder) -> dict:
    """The config (less the step budget) plus exactly which autoencoder and text encoder it trains on:
    what its runs, checkpoints, snapshots and releases are keyed by."""
    later = cfg.grounding_heads == _LATER_FIELDS["grounding_heads"]      # ungrounded: as first released
    config = {k: v for k, v in asdict(cfg).items() if k != "steps" and not (later and k in _LATER_FIELDS)
              and not (k in _DEFAULT_OMITTED and v == _DEFAULT_OMITTED[k])}
    return {**config, "autoencoder": fingerprint(autoencoder), "text_encoder": fingerprint(lm)}


def net_from_ema(state: dict) -> dict:
    """The raw network's weights from the EMA copy's (only the EMA ships: it is what samples)."""
    return {"net." + k[4:]: v for k, v in state.items() if k.startswith("ema.")}
