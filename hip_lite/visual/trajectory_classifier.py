"""g_psi: is a (latent) video plan one the inverse dynamics can follow? (paper section 2.2, appendix C.2)

A binary classifier on tri-plane latents. Positives: v_enc of real D_video trajectories. Negatives:
v_enc of the same trajectories with 5 randomly chosen frames each swapped with a random neighbour
(the paper's corruption). Architecture as in the paper, small: a conv encoder per plane, the three
vectors concatenated, an MLP 256-128-1.

Its gradient steers sampling (diffusion.guided_eps), which evaluates it on *noisy* latents z_k, so it
is trained on latents noised to a random diffusion step and told the step, as classifier guidance
needs (Dhariwal & Nichol 2021); the paper leaves this detail open.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.scales import get_scale
from hip_lite.core.training import TrainResult, train_resumable
from hip_lite.core.weights import fingerprint
from hip_lite.envs.datasets import load_dataset
from hip_lite.visual import diffusion
from hip_lite.visual.video_autoencoder import TriplaneAutoencoder, encode_video_dataset

CODE_VERSION = "trajectory-classifier-1"
SWAPS = 5


@dataclass(frozen=True)
class TrajectoryClassifierConfig:
    env: str = "paint-block"
    train_tasks: int = 1000
    width: int = 32
    steps: int = 3000
    batch_size: int = 128
    lr: float = 1e-3
    seed: int = 0


def trajectory_classifier_config(env: str, scale: str) -> TrajectoryClassifierConfig:
    full = TrajectoryClassifierConfig(env=env)
    if get_scale(scale).name == "full":
        return full
    return replace(full, train_tasks=get_scale(scale).train_tasks, steps=150, batch_size=64)


def swap_neighbours(video: np.ndarray, rng: np.random.Generator, swaps: int = SWAPS) -> np.ndarray:
    """The paper's negative: pick `swaps` frames, swap each with the frame before or after it."""
    out = video.copy()
    T = len(out)
    for t in rng.choice(T, size=swaps, replace=False):
        u = t + rng.choice([-1, 1]) if 0 < t < T - 1 else (1 if t == 0 else T - 2)
        out[[t, u]] = out[[u, t]]
    return out


def _plane_encoder(cin: int, w: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, w, 3, padding=1), nn.GroupNorm(8, w), nn.SiLU(),
                         nn.Conv2d(w, 2 * w, 3, stride=2, padding=1), nn.GroupNorm(8, 2 * w), nn.SiLU(),
                         nn.Conv2d(2 * w, 2 * w, 3, padding=1), nn.GroupNorm(8, 2 * w), nn.SiLU(),
                         nn.AdaptiveAvgPool2d(1), nn.Flatten())


class TrajectoryClassifier(nn.Module):
    """logit of g_psi(1 | z_k, k) for standardised packed latents (B, C, 40, 16)."""

    def __init__(self, cfg: TrajectoryClassifierConfig, latent_channels: int, plane_heights: tuple[int, int, int]):
        super().__init__()
        self.cfg, self.plane_heights = cfg, list(plane_heights)
        self.planes = nn.ModuleList([_plane_encoder(latent_channels, cfg.width) for _ in range(3)])
        self.mlp = nn.Sequential(nn.Linear(6 * cfg.width + 64, 256), nn.SiLU(), nn.Linear(256, 128), nn.SiLU(),
                                 nn.Linear(128, 1))

    def forward(self, z: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        planes = torch.split(z, self.plane_heights, dim=2)
        feats = [enc(p) for enc, p in zip(self.planes, planes)] + [diffusion.timestep_embedding(k, 64)]
        return self.mlp(torch.cat(feats, dim=1)).squeeze(1)

    def log_prob(self, z: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """log g_psi(1 | z_k): what the sampler differentiates with respect to z_k."""
        return F.logsigmoid(self(z, k))


def encode_negatives(autoencoder: TriplaneAutoencoder, env: str, train_tasks: int, seed: int = 0,
                     workers: int = 1, cache: ArtifactCache | None = None) -> torch.Tensor:
    """Latents of one corrupted copy of every D_video trajectory, cached per autoencoder weights."""
    cache = cache or ArtifactCache()
    config = {"env": env, "train_tasks": train_tasks, "seed": seed, "autoencoder": fingerprint(autoencoder),
              "swaps": SWAPS}
    hit = cache.load("video_latents_swapped", config, CODE_VERSION)
    if hit is not None:
        return hit
    videos = load_dataset(env, train_tasks, seed=seed, workers=workers, cache=cache).video()[0]
    rng = np.random.default_rng([seed, 7])
    latents = autoencoder.encode_numpy(np.stack([swap_neighbours(v, rng) for v in videos]))
    cache.save("video_latents_swapped", config, CODE_VERSION, latents)
    return latents


def _identity(cfg: TrajectoryClassifierConfig, model: nn.Module | None, autoencoder: TriplaneAutoencoder) -> dict:
    """The config and exactly which autoencoder's latents it classifies."""
    return {**asdict(cfg), "autoencoder": fingerprint(autoencoder)}


def _build(cfg: TrajectoryClassifierConfig, autoencoder: TriplaneAutoencoder) -> TrajectoryClassifier:
    heights = tuple(shape[0] for shape in autoencoder.plane_shapes())
    return TrajectoryClassifier(cfg, autoencoder.cfg.latent_channels, heights)


def train_trajectory_classifier(cfg: TrajectoryClassifierConfig, autoencoder: TriplaneAutoencoder,
                                minutes: float | None = None, workers: int = 1,
                                cache: ArtifactCache | None = None) -> TrainResult:
    """BCE on (real, swapped) latent pairs, standardised as the diffusion model sees them, noised to a random k."""
    torch.manual_seed(cfg.seed)
    model = _build(cfg, autoencoder)

    def make_loss(_):
        data = encode_video_dataset(autoencoder, cfg.env, cfg.train_tasks, cfg.seed, workers, cache)
        real = (data["z"] - data["mean"]) / data["std"]
        fake = (encode_negatives(autoencoder, cfg.env, cfg.train_tasks, cfg.seed, workers, cache) - data["mean"]) \
            / data["std"]

        def loss_fn(net, rng):
            half = cfg.batch_size // 2
            idx = torch.from_numpy(rng.integers(0, len(real), half))
            z0 = torch.cat([real[idx], fake[idx]])
            labels = torch.cat([torch.ones(half), torch.zeros(half)])
            k = torch.from_numpy(rng.integers(0, diffusion.K, 2 * half))
            noise = torch.from_numpy(rng.standard_normal(z0.shape).astype(np.float32))
            return F.binary_cross_entropy_with_logits(net(diffusion.q_sample(z0, k, noise), k), labels)
        return loss_fn

    identity = _identity(cfg, model, autoencoder)
    # without a training cache (a fresh machine), the released weights of this very model are the run
    return train_resumable("trajectory_classifier", identity, CODE_VERSION, model, make_loss, cfg.steps, cfg.lr,
                           0.01, cfg.seed, minutes, cache, warm_start=MODEL.warm_start(identity, cfg.env))


@torch.no_grad()
def accuracy(model: TrajectoryClassifier, real: torch.Tensor, fake: torch.Tensor, k: int = 0) -> float:
    """Balanced accuracy at diffusion step k (0: clean latents)."""
    model.eval()
    steps = torch.full((len(real),), k, dtype=torch.long)
    return 0.5 * (float((model(real, steps) > 0).float().mean()) + float((model(fake, steps) < 0).float().mean()))


MODEL = TrainedModel("trajectory-classifier", "trajectory_classifier-{env}", config=trajectory_classifier_config,
                     build=_build, identity=_identity, train=train_trajectory_classifier)


def load_released(env: str, autoencoder: TriplaneAutoencoder) -> TrajectoryClassifier:
    """The released full-scale g_psi of `env`, which reads `autoencoder`'s latents."""
    return MODEL.load_released(env, autoencoder)
