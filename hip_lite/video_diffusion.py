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
import math
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hip_lite import diffusion
from hip_lite.cache import ArtifactCache
from hip_lite.grounding import GroundingHead, dataset_cells, grounding_loss, pretrain
from hip_lite.language import LanguageModel
from hip_lite.scales import get_scale
from hip_lite.scene import legacy_scene, scene_tag
from hip_lite.training import TrainLog, TrainResult, train_resumable
from hip_lite.video_autoencoder import TriplaneAutoencoder, encode_video_dataset
from hip_lite.weights import WeightsError, fingerprint, load_if_released, load_weights, save_weights, weights_info

# A confident grounding head's softmax underflows to denormal floats, which x86 CPUs compute many times
# slower; in the convolutions that read its maps they made a training step ~1.5x slower (object-arrange:
# 1.19-1.31 s vs 0.83 s, `benchmarks.diffusion_step_seconds`). Flush them to zero; threads started later
# inherit the mode.
torch.set_flush_denormal(True)

CODE_VERSION = "video-diffusion-1"
TEXT_TOKENS = 12
HEAD_PRETRAIN_STEPS = 800      # the grounding head fitted alone before a grown model's joint training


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
                               # full scale: `FULL_STEPS`
    batch_size: int = 32
    lr: float = 3e-4
    ema: float = 0.999
    snapshot_every: int = 1000  # EMA snapshots kept for the plan-accuracy-vs-training-time curve
    seed: int = 0
    grounding_heads: int = 4   # grounding maps as input channels (0: none, as the first releases had)
    grounding_weight: float = 1.0  # of the grounding cross-entropy, beside the diffusion loss


# fields added after the first releases: left out of the identity at these values, so that those
# releases and checkpoints keep their identity (and a grounded model can start from them)
_LATER_FIELDS = {"grounding_heads": 0, "grounding_weight": 1.0}

RELEASED_SNAPSHOT_EVERY = 4000  # steps between the snapshots that ship: 8 points for a 32,000-step curve


# Step budgets at full scale where they differ from the default. Paint-block's plan success was still
# climbing at 32,000 steps (0.30, 0.39, 0.43 at 28k, 30k, 32k: notebook 03's curve), so it trains on. Its
# first 12,000 steps were without grounding, the rest grounded (`grow`).
FULL_STEPS = {"paint-block": 48000}


def diffusion_config(env: str, scale: str) -> DiffusionConfig:
    full = DiffusionConfig(env=env, steps=FULL_STEPS.get(env, DiffusionConfig.steps))
    if get_scale(scale).name == "full":
        return full
    # ci: a tiny net for 100 steps; lr 1e-3 so that its loss visibly falls in that time (at 3e-4 it
    # fell 3% in 80 steps, 33% in 200)
    return replace(full, train_tasks=get_scale(scale).train_tasks, steps=100, batch_size=16, width=16, ema=0.99,
                   snapshot_every=50, lr=1e-3)


# --- the network ---------------------------------------------------------------------------------
def timestep_embedding(k: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half) / half)
    angles = k.float()[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=1)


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

    def null_tokens(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The null text: one learned token, everything else masked."""
        tokens = torch.zeros(batch, TEXT_TOKENS, self.null_text.shape[-1])
        tokens[:, :1] = self.null_text
        mask = torch.zeros(batch, TEXT_TOKENS, dtype=torch.bool)
        mask[:, 0] = True
        return tokens, mask

    def forward(self, z_k, k, first, text, text_mask, grounding_logits=None):
        """v-prediction for noisy latents z_k (B,C,40,16) at steps k given the first-frame latent and text;
        `grounding_logits` (B, heads, 192): the maps to read instead of this network's head's."""
        emb = self.time(timestep_embedding(k, self.width))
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

    def loss(self, z0, first, text, text_mask, rng: np.random.Generator, cells=None) -> torch.Tensor:
        """min-SNR-weighted v-prediction loss on standardised latents, text dropped with p_uncond; plus
        the weighted grounding cross-entropy when the demonstrations' pick / place `cells` are given."""
        grounding = 0.0
        if cells is not None and self.net.grounding is not None:
            grounding = self.cfg.grounding_weight * grounding_loss(self.net.grounding, first, text, text_mask, cells)
        return self.diffusion_loss(z0, first, text, text_mask, rng) + grounding

    def diffusion_loss(self, z0, first, text, text_mask, rng: np.random.Generator) -> torch.Tensor:
        """The denoising part alone: what `denoising_loss` reports."""
        B = len(z0)
        k = torch.from_numpy(rng.integers(0, diffusion.K, B))
        noise = torch.from_numpy(rng.standard_normal(z0.shape).astype(np.float32))
        drop = torch.from_numpy(rng.random(B) < self.cfg.p_uncond)
        null, null_mask = self.net.null_tokens(B)
        text = torch.where(drop[:, None, None], null, text)
        text_mask = torch.where(drop[:, None], null_mask, text_mask)
        return _weighted_errors(self.net, z0, first, text, text_mask, k, noise).mean()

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
        null, null_mask = self.ema.null_tokens(B)
        logits = None if grounding_logits is None else torch.cat([grounding_logits, grounding_logits])

        def denoise(z_k, k):
            v = self.ema(torch.cat([z_k, z_k]), torch.cat([k, k]), torch.cat([first, first]),
                         torch.cat([null, text]), torch.cat([null_mask, text_mask]), logits)
            eps = diffusion.eps_from_v(torch.cat([z_k, z_k]), torch.cat([k, k]), v)
            return eps[:B], eps[B:]
        return denoise


# --- text ------------------------------------------------------------------------------------------
class SubgoalTokens:
    """Frozen per-word LM states of each distinct subgoal, computed once and looked up by string."""

    def __init__(self, lm: LanguageModel):
        self.lm, self.table = lm, {}

    def __call__(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        missing = [t for t in dict.fromkeys(texts) if t not in self.table]
        if missing:
            states, mask = self.lm.encode_tokens(missing, TEXT_TOKENS)
            self.table.update({t: (s, m) for t, s, m in zip(missing, states, mask)})
        pairs = [self.table[t] for t in texts]
        return torch.stack([s for s, _ in pairs]), torch.stack([m for _, m in pairs])


def _identity(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: LanguageModel) -> dict:
    """The config (less the step budget) plus exactly which autoencoder and text encoder it trains on."""
    later = cfg.grounding_heads == _LATER_FIELDS["grounding_heads"]      # ungrounded: as first released
    config = {k: v for k, v in asdict(cfg).items() if k != "steps" and not (later and k in _LATER_FIELDS)}
    return {**config, "autoencoder": fingerprint(autoencoder), "text_encoder": fingerprint(lm)}


def training_tensors(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: LanguageModel, workers: int = 1,
                     cache: ArtifactCache | None = None) -> dict:
    """D_video as the noise model trains on it: standardised latents `z` and first frames `first`, the
    subgoals' word states `tokens` and `mask`, the grounding labels `cells` (None without a grounding
    head), and the standardisation `mean` and `std`."""
    data = encode_video_dataset(autoencoder, cfg.env, cfg.train_tasks, cfg.seed, workers, cache)
    standardise = lambda z: (z - data["mean"]) / data["std"]
    tokens, mask = SubgoalTokens(lm)(data["subgoals"])
    cells = dataset_cells(cfg.env, cfg.train_tasks, cfg.seed, cache=cache) if cfg.grounding_heads else None
    return dict(mean=data["mean"], std=data["std"], z=standardise(data["z"]), first=standardise(data["first"]),
                tokens=tokens, mask=mask, cells=cells)


def train_diffusion(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: LanguageModel,
                    minutes: float | None = None, workers: int = 1, cache: ArtifactCache | None = None) -> TrainResult:
    """Train (or resume / load) eps_phi on the latents of D_video."""
    model = untrained(cfg, autoencoder, lm)
    cache = cache or ArtifactCache()
    loaded = {}

    def training_data() -> dict:
        if not loaded:        # loaded once, and only if there is training left to do
            loaded.update(training_tensors(cfg, autoencoder, lm, workers, cache))
        return loaded

    def make_loss(net):
        d = training_data()
        net.latent_mean.copy_(d["mean"])
        net.latent_std.copy_(d["std"])
        z, first, tokens, mask, cells = d["z"], d["first"], d["tokens"], d["mask"], d["cells"]

        def loss_fn(net, rng):
            idx = torch.from_numpy(rng.integers(0, len(z), cfg.batch_size))
            return net.loss(z[idx], first[idx], tokens[idx], mask[idx], rng, None if cells is None else cells[idx])
        return loss_fn

    identity = _identity(cfg, autoencoder, lm)

    def after_step(net: VideoDiffusion) -> None:
        net.update_ema()
        if int(net.ema_updates) % cfg.snapshot_every == 0:
            cache.save("video_diffusion.snapshot", {**identity, "step": int(net.ema_updates)}, CODE_VERSION,
                       {k: v for k, v in net.state_dict().items() if not k.startswith("net.")})

    def from_release() -> tuple[dict, TrainLog] | None:
        """Continue from the released weights when they are this very model (same identity); else a
        grounded model grows out of the same model without grounding (`_grown_from_ungrounded`)."""
        state = load_if_released(weights_name(cfg.env), identity)   # corrupt ones raise
        if state is None:
            return _grown_from_ungrounded(cfg, autoencoder, lm, model, cache, training_data) or \
                _from_legacy_scene(cfg)
        # only the EMA ships: the raw network restarts from it, which costs little this late in training
        cache.save("video_diffusion.snapshot", {**identity, "step": int(state["ema_updates"])}, CODE_VERSION, state)
        return {**state, **_net_from_ema(state)}, TrainLog.from_curve(weights_info(weights_name(cfg.env))["training_curve"])

    return train_resumable("video_diffusion", identity, CODE_VERSION, model, make_loss, cfg.steps, cfg.lr, 0.0,
                           cfg.seed, minutes, cache, after_step=after_step, extendable=True, warm_start=from_release)


def _from_legacy_scene(cfg: DiffusionConfig) -> tuple[dict, TrainLog] | None:
    """A calibrated-scene model's first start (hip_lite.scene): the legacy scene's released model of the
    same config, with an empty log. Its latents came from another autoencoder, but arm, objects and text
    look alike in both scenes; the data's standardisation is reset from the new latents (`make_loss`)."""
    if scene_tag({"env": cfg.env}) is None:
        return None
    with legacy_scene():
        state = load_if_released(weights_name(cfg.env), None)   # corrupt ones raise
    if state is None:
        return None
    state["ema_updates"] = torch.zeros((), dtype=torch.long)   # steps count from this start
    return {**state, **_net_from_ema(state)}, TrainLog()


def _ungrounded_state(cfg: DiffusionConfig, autoencoder, lm, cache: ArtifactCache) -> tuple[dict, TrainLog] | None:
    """The EMA state and log of this model without grounding: a run in the cache, else released weights."""
    parent = _identity(replace(cfg, grounding_heads=0), autoencoder, lm)
    for name in ("video_diffusion", "video_diffusion.checkpoint"):    # a finished run, or one in progress
        if (run := cache.load(name, parent, CODE_VERSION)) is not None:
            return {k: v for k, v in run["model"].items() if not k.startswith("net.")}, run["log"]
    if (state := load_if_released(weights_name(cfg.env), parent)) is None:
        return None
    return state, TrainLog.from_curve(weights_info(weights_name(cfg.env))["training_curve"])


def _grown_from_ungrounded(cfg, autoencoder, lm, model: VideoDiffusion, cache, training_data) -> tuple[dict, TrainLog] | None:
    """A grounded model's start from a trained ungrounded one (`grow`), its grounding head first fitted
    alone to the labels (`grounding.pretrain`, ~1 min: after 1,000 joint steps from an unfitted head it
    found the pick cell, or a neighbour, in 0.66 of unseen paint-block clips, from a fitted one in 0.89),
    with the ungrounded run's log. This is how the released grounded models were made: an ungrounded
    run, then grounded steps. Only where that run has used less than the step budget."""
    found = _ungrounded_state(cfg, autoencoder, lm, cache) if cfg.grounding_heads else None
    if found is None or found[1].steps_done >= cfg.steps:   # no budget left for grounded steps: start afresh
        return None
    model.load_state_dict(grow(found[0], model))
    d = training_data()
    pretrain(model.net.grounding, d["first"], d["tokens"], d["mask"], d["cells"], HEAD_PRETRAIN_STEPS, seed=cfg.seed)
    model.ema.grounding.load_state_dict(model.net.grounding.state_dict())
    return model.state_dict(), found[1]


def grow(ungrounded_ema: dict, model: VideoDiffusion) -> dict:
    """A state for the grounded `model` from an ungrounded model's EMA state: every shared weight copied,
    the grounding head as `model` initialised it, the input convolution's new channels at zero. The grown
    model so predicts exactly what the ungrounded one did and learns to use the maps from there."""
    state = dict(model.state_dict())
    for key, value in ungrounded_ema.items():
        if key == "ema.inp.weight":
            extra = state[key].shape[1] - value.shape[1]
            value = torch.cat([value, torch.zeros(value.shape[0], extra, *value.shape[2:])], 1)
        state[key] = value
    return {**state, **_net_from_ema(state)}


def untrained(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: LanguageModel) -> VideoDiffusion:
    """The network exactly as `train_diffusion` initialises it (for before/after comparisons)."""
    torch.manual_seed(cfg.seed)
    return VideoDiffusion(cfg, autoencoder.cfg.latent_channels, lm.cfg.dim)


@torch.no_grad()
def denoising_loss(model: VideoDiffusion, autoencoder: TriplaneAutoencoder, lm: LanguageModel, env: str,
                   train_tasks: int, seed: int = 0, draws: int = 4, limit: int = 256) -> float:
    """The training loss over D_video's first `limit` latents (all of a ci dataset) with fixed noise
    (`draws` noise draws each): a low-variance number to compare a model before and after training
    (minibatch losses are noisy); the limit keeps it to seconds on a full-scale dataset."""
    data = encode_video_dataset(autoencoder, env, train_tasks, seed)
    z, first = [((data[key] - data["mean"]) / data["std"])[:limit] for key in ("z", "first")]
    tokens, mask = SubgoalTokens(lm)(data["subgoals"][:limit])
    rng = np.random.default_rng([seed, 99])
    return float(np.mean([model.diffusion_loss(z, first, tokens, mask, rng).item() for _ in range(draws)]))


def snapshots(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: LanguageModel,
              cache: ArtifactCache | None = None) -> dict[int, VideoDiffusion]:
    """The EMA snapshots saved so far during training, by step (for the accuracy-vs-time curve): from
    the training cache, else the released ones (`release_snapshots`); for a grounded model, those of the
    ungrounded run it grew from come first (`grow`)."""
    found = {}
    for config, step, state in _snapshot_states(cfg, autoencoder, lm, cache or ArtifactCache(), released=True):
        model = VideoDiffusion(config, autoencoder.cfg.latent_channels, lm.cfg.dim)
        model.load_state_dict({**state, **_net_from_ema(state)})
        found[step] = model.eval()
    return found


def _snapshot_states(cfg: DiffusionConfig, autoencoder, lm, cache: ArtifactCache, released: bool):
    """(config, step, EMA state) of every snapshot found, in training order."""
    history = [replace(cfg, grounding_heads=0), cfg] if cfg.grounding_heads else [cfg]
    for config in history:
        identity = _identity(config, autoencoder, lm)
        for step in range(config.snapshot_every, config.steps + 1, config.snapshot_every):
            # a run warm-started from released weights has no cached snapshots before its starting step
            state = cache.load("video_diffusion.snapshot", {**identity, "step": step}, CODE_VERSION)
            if state is None and released:
                try:
                    state = load_weights(snapshot_weights_name(cfg.env, step), {**identity, "step": step})
                except WeightsError:
                    pass
            if state is not None:
                yield config, step, state


def release_snapshots(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: LanguageModel,
                      cache: ArtifactCache | None = None, every: int = RELEASED_SNAPSHOT_EVERY) -> list[int]:
    """Release the cached snapshots at every `every` steps (fp16, ~3.7 MB each at full scale), so that
    the accuracy-vs-time curve survives a machine without the training cache (a run spread over
    several machines keeps only the last one's cache). Returns the steps released."""
    done = []
    for config, step, state in _snapshot_states(cfg, autoencoder, lm, cache or ArtifactCache(), released=False):
        name, identity = snapshot_weights_name(cfg.env, step), {**_identity(config, autoencoder, lm), "step": step}
        if step % every or _is_released(name, identity):
            continue
        save_weights(name, state, identity, retrain_command=retrain_command(cfg.env),
                     full_precision=("latent_mean", "latent_std"))
        done.append(step)
    return done


def _is_released(name: str, identity: dict) -> bool:
    try:
        load_weights(name, identity)
    except WeightsError:
        return False
    return True


def _net_from_ema(state: dict) -> dict:
    return {"net." + k[4:]: v for k, v in state.items() if k.startswith("ema.")}


# --- release ------------------------------------------------------------------------------------------
def weights_name(env: str) -> str:
    return f"video_diffusion-{env}"


def snapshot_weights_name(env: str, step: int) -> str:
    return f"snapshots/{weights_name(env)}-{step:05d}"


def retrain_command(env: str) -> str:
    return f"python -m hip_lite train video-diffusion --env {env} --scale full --release"


def release(result: TrainResult, autoencoder: TriplaneAutoencoder, lm: LanguageModel) -> None:
    """Only the EMA network ships (it is what samples); the raw one stays in the training cache. Its
    snapshots so far ship beside it (`release_snapshots`)."""
    model = result.model
    state = {k: v for k, v in model.state_dict().items() if not k.startswith("net.")}
    save_weights(weights_name(model.cfg.env), state, _identity(model.cfg, autoencoder, lm),
                 retrain_command=retrain_command(model.cfg.env), training_curve=result.log.curve(),
                 full_precision=("latent_mean", "latent_std"), training_seconds=round(result.log.seconds[-1], 1))
    release_snapshots(model.cfg, autoencoder, lm)


def released_steps(env: str) -> int:
    """How many steps the released model of `env` has trained (its budget may be larger: `FULL_STEPS`)."""
    return TrainLog.from_curve(weights_info(weights_name(env), retrain_command(env))["training_curve"]).steps_done


def require_released(env: str) -> None:
    """Raise unless the released model of `env` has trained its full step budget: a full-scale notebook
    evaluates finished models and must not start hours of training (or report a part-trained one)."""
    done, budget = released_steps(env), diffusion_config(env, "full").steps
    if done < budget:
        raise WeightsError(f"the released video model of {env} has trained {done:,} of its {budget:,} steps; "
                           f"train it on first: {retrain_command(env)}")


def load_released(env: str, autoencoder: TriplaneAutoencoder, lm: LanguageModel) -> VideoDiffusion:
    cfg = diffusion_config(env, "full")
    model = VideoDiffusion(cfg, autoencoder.cfg.latent_channels, lm.cfg.dim)
    state = load_weights(weights_name(env), _identity(cfg, autoencoder, lm), retrain_command(env))
    model.load_state_dict({**state, **_net_from_ema(state)})
    return model.eval()
