"""The video autoencoder v_enc (paper appendix C.2, after PVDM): a T-frame video <-> a tri-plane latent.

A video (T, 48, 64, 3) is encoded frame by frame to a feature volume (F, T, H', W') with H' x W' = 12 x 16,
mixed over time by a 3-D convolution, then collapsed along each axis by learned attention pooling
into three planes:

    z^T: C x H' x W'   (pooled over time: the static scene)
    z^H: C x T  x W'   (pooled over height: how each column changes in time)
    z^W: C x H' x T    (pooled over width: how each row changes in time)

The decoder broadcasts the three planes back over the missing axis, sums them into a volume and
decodes each frame. With T = W' = 16 the three planes share a width, so they pack into one
C x (H' + T + H') x 16 image: the 2-D canvas the diffusion UNet works on. The latent is 2,560
numbers per video against 12,288 for per-frame latents of the same resolution.

Loss: L1 on pixels plus L1 on image gradients and on frame differences, a perceptual-style term
that needs no downloaded network and weights edges and motion (the moving arm is what a plan is about).
Pixels that differ from the table's colour weigh 5x: the arm, blocks and bowls cover a few percent of
the image, and with a plain L1 the autoencoder first learns an empty table and only slowly the rest
(measured: after 1,000 steps it drew no arm and no blocks at all). In kitchen-tasks the tiled floor
differs from any one colour (90% of pixels counted as foreground, measured), so there pixels weigh 5x
where they differ from their own median over the clip instead: what moves, the arm first.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from tqdm.auto import tqdm

from hip_lite.core.cache import ArtifactCache
from hip_lite.core.parallel import progress_enabled
from hip_lite.core.release import TrainedModel
from hip_lite.core.scales import FRAMES_PER_SUBGOAL, get_scale
from hip_lite.core.scene import calibrated
from hip_lite.core.training import TrainResult, train_resumable
from hip_lite.core.weights import fingerprint
from hip_lite.envs import domain_settings
from hip_lite.envs.datasets import SHARD_TASKS, load_dataset
from hip_lite.visual.recovery_clips import load_clips

CODE_VERSION = "video-autoencoder-2"  # 2: foreground-weighted loss


@dataclass(frozen=True)
class AutoencoderConfig:
    env: str = "paint-block"
    train_tasks: int = 1000
    T: int = FRAMES_PER_SUBGOAL
    width: int = 24            # channels of the first conv stage; the volume has 2 * width (0.7 s/step at 24, 1.2 at 32)
    latent_channels: int = 8   # C (paper: 4, for a 4,384-number latent at T = 50; ours holds 5,120 at T = 16)
    steps: int = 5000          # a budget (raise it and rerun to train on); at 1,800 the arm was a faint ghost
    batch_size: int = 4        # videos per step (x T frames)
    lr: float = 5e-4
    seed: int = 0
    foreground: str = "table-colour"   # which pixels weigh 5x (`foreground_weights`): "table-colour" or "motion"


def autoencoder_config(env: str, scale: str) -> AutoencoderConfig:
    """`full` (with the domain's foreground: `envs.SETTINGS`) or `ci` (a narrow net for 60 steps)."""
    full = AutoencoderConfig(env=env, **domain_settings(env).autoencoder)
    if calibrated(env):   # starts from the legacy scene's release (training.legacy_start): half the budget
        full = replace(full, steps=2500)
    if get_scale(scale).name == "full":
        return full
    return replace(full, train_tasks=get_scale(scale).train_tasks, steps=60, width=16)


def to_unit(video: torch.Tensor) -> torch.Tensor:
    """uint8 (B,T,H,W,3) -> float (B,T,3,H,W) in [-1, 1]."""
    return video.permute(0, 1, 4, 2, 3).float() / 127.5 - 1.0


def to_uint8(video: torch.Tensor) -> np.ndarray:
    """float (B,T,3,H,W) in [-1, 1] -> uint8 (B,T,H,W,3)."""
    return ((video.clamp(-1, 1) + 1) * 127.5).round().byte().permute(0, 1, 3, 4, 2).numpy()


def _norm(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(8, c), c)


class _Res2d(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        self.body = nn.Sequential(_norm(c), nn.SiLU(), nn.Conv2d(c, c, 3, padding=1),
                                  _norm(c), nn.SiLU(), nn.Conv2d(c, c, 3, padding=1))

    def forward(self, x):
        return x + self.body(x)


class _TemporalMix(nn.Module):
    """Mixes neighbouring frames (a residual (3,1,1) convolution over time): without it the planes
    would pool per-frame features that know nothing of motion. Spatial mixing is the 2-D blocks' job."""

    def __init__(self, c: int):
        super().__init__()
        self.body = nn.Sequential(_norm(c), nn.SiLU(), nn.Conv3d(c, c, (3, 1, 1), padding=(1, 0, 0)),
                                  _norm(c), nn.SiLU(), nn.Conv3d(c, c, (3, 1, 1), padding=(1, 0, 0)))

    def forward(self, x):
        return x + self.body(x)


class _AxisPool(nn.Module):
    """Attention pooling of a (B, F, T, H, W) volume along one axis, then 1x1 conv to C channels."""

    def __init__(self, features: int, out: int, axis: int):
        super().__init__()
        self.axis = axis
        self.score = nn.Conv3d(features, 1, 1)
        self.proj = nn.Conv2d(features, out, 1)

    def forward(self, volume):
        weights = self.score(volume).softmax(dim=self.axis)
        return self.proj((weights * volume).sum(dim=self.axis))


class TriplaneAutoencoder(nn.Module):
    def __init__(self, cfg: AutoencoderConfig):
        super().__init__()
        self.cfg = cfg
        w, f, c = cfg.width, 2 * cfg.width, cfg.latent_channels
        self.frame_encoder = nn.Sequential(
            nn.Conv2d(3, w, 3, padding=1), nn.SiLU(),
            nn.Conv2d(w, f, 4, stride=2, padding=1), _Res2d(f),      # 24 x 32
            nn.Conv2d(f, f, 4, stride=2, padding=1), _Res2d(f))      # 12 x 16
        self.mix_in = _TemporalMix(f)
        self.pool = nn.ModuleList([_AxisPool(f, c, axis) for axis in (2, 3, 4)])  # over T, H, W
        self.lift = nn.ModuleList([nn.Conv2d(c, f, 1) for _ in range(3)])
        self.mix_out = _TemporalMix(f)
        self.frame_decoder = nn.Sequential(
            _Res2d(f), nn.ConvTranspose2d(f, f, 4, stride=2, padding=1),     # 24 x 32
            _Res2d(f), nn.ConvTranspose2d(f, w, 4, stride=2, padding=1),     # 48 x 64
            _norm(w), nn.SiLU(), nn.Conv2d(w, 3, 3, padding=1))

    # --- shapes ---------------------------------------------------------------------------
    def plane_shapes(self, H: int = 48, W: int = 64) -> tuple[tuple[int, int], ...]:
        h, w, T = H // 4, W // 4, self.cfg.T
        return (h, w), (T, w), (h, T)

    def pack(self, planes: list[torch.Tensor]) -> torch.Tensor:
        """[z^T, z^H, z^W] -> one (B, C, H' + T + H', W') canvas (needs T == W')."""
        widths = {p.shape[-1] for p in planes}
        if len(widths) != 1:
            raise ValueError(f"packing the tri-plane needs T == W' (plane widths {sorted(widths)})")
        return torch.cat(planes, dim=2)

    def unpack(self, z: torch.Tensor) -> list[torch.Tensor]:
        h, T = self.plane_shapes()[0][0], self.cfg.T
        return list(torch.split(z, [h, T, h], dim=2))

    # --- encode / decode -----------------------------------------------------------------------
    def encode(self, video: torch.Tensor) -> torch.Tensor:
        """uint8 (B,T,H,W,3) -> packed tri-plane latent (B, C, H'+T+H', W')."""
        x = to_unit(video)
        B, T = x.shape[:2]
        feats = self.frame_encoder(x.flatten(0, 1))
        volume = feats.unflatten(0, (B, T)).transpose(1, 2)          # (B, F, T, h, w)
        volume = self.mix_in(volume)
        z_t, z_h, z_w = (pool(volume) for pool in self.pool)          # (C,h,w), (C,T,w), (C,T,h)
        return self.pack([z_t, z_h, z_w.transpose(2, 3)])             # z^W as C x H' x T

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Packed latent -> float video (B,T,3,H,W) in about [-1, 1]."""
        z_t, z_h, z_w = (lift(p) for lift, p in zip(self.lift, self.unpack(z)))
        volume = z_t[:, :, None] + z_h[:, :, :, None] + z_w.transpose(2, 3)[:, :, :, :, None]
        volume = self.mix_out(volume)                                 # (B, F, T, h, w)
        B, _, T = volume.shape[:3]
        frames = self.frame_decoder(volume.transpose(1, 2).flatten(0, 1))
        return frames.unflatten(0, (B, T))

    def forward(self, video: torch.Tensor) -> torch.Tensor:
        return self.decode(self.encode(video))

    @torch.no_grad()
    def encode_numpy(self, videos: np.ndarray, batch: int = 32) -> torch.Tensor:
        """uint8 (N,T,H,W,3) -> latents (N, C, H'+T+H', W'), in batches."""
        self.eval()
        return torch.cat([self.encode(torch.from_numpy(np.ascontiguousarray(videos[i:i + batch])))
                          for i in range(0, len(videos), batch)])

    @torch.no_grad()
    def decode_numpy(self, z: torch.Tensor, batch: int = 32) -> np.ndarray:
        self.eval()
        return np.concatenate([to_uint8(self.decode(z[i:i + batch])) for i in range(0, len(z), batch)])


FOREGROUND_WEIGHT = 5.0


def foreground_weights(target: torch.Tensor, foreground: str = "table-colour") -> torch.Tensor:
    """(B,T,1,H,W): 1 on the background, up to FOREGROUND_WEIGHT where a pixel differs from it.
    "table-colour": the background is each video's median colour (a plain table fills most of the image);
    "motion": each pixel's median over the video (a textured scene), so what moves weighs most."""
    if foreground == "motion":
        background = target.median(dim=1, keepdim=True).values                       # (B, 1, 3, H, W)
    elif foreground == "table-colour":
        background = target.flatten(3).median(dim=3).values.median(dim=1).values[:, None, :, None, None]
    else:
        raise ValueError(f"unknown foreground {foreground!r}: 'table-colour' or 'motion'")
    distance = (target - background).abs().mean(dim=2, keepdim=True)
    return 1 + (FOREGROUND_WEIGHT - 1) * (distance / 0.15).clamp(max=1.0)


def reconstruction_loss(recon: torch.Tensor, target: torch.Tensor, foreground: str = "table-colour") -> torch.Tensor:
    """Foreground-weighted L1 on pixels + L1 on x/y image gradients + L1 on frame differences ((B,T,3,H,W))."""
    def grads(v):
        return (v[..., 1:, :] - v[..., :-1, :], v[..., :, 1:] - v[..., :, :-1], v[:, 1:] - v[:, :-1])
    structure = sum(F.l1_loss(a, b) for a, b in zip(grads(recon), grads(target)))
    w = foreground_weights(target, foreground)
    return (w * (recon - target).abs()).mean() / w.mean() + structure


def train_autoencoder(cfg: AutoencoderConfig, minutes: float | None = None, workers: int = 1,
                      cache: ArtifactCache | None = None) -> TrainResult:
    """Train (or resume / load) v_enc on D_video of `cfg.train_tasks` seen tasks."""
    torch.manual_seed(cfg.seed)
    model = TriplaneAutoencoder(cfg)

    def make_loss(_):
        videos = torch.from_numpy(load_dataset(cfg.env, cfg.train_tasks, seed=cfg.seed, workers=workers,
                                               cache=cache).video()[0])

        def loss_fn(net, rng):
            batch = videos[torch.from_numpy(rng.integers(0, len(videos), cfg.batch_size))]
            return reconstruction_loss(net(batch), to_unit(batch), cfg.foreground)
        return loss_fn

    # without a training cache (a fresh machine), the released weights of this very model are the run
    return train_resumable("video_autoencoder", _identity(cfg), CODE_VERSION, model, make_loss, cfg.steps,
                           cfg.lr, 0.0, cfg.seed, minutes, cache, extendable=True,
                           warm_start=MODEL.warm_start(_identity(cfg), cfg.env))


def _identity(cfg: AutoencoderConfig, model: nn.Module | None = None) -> dict:
    """The config less the step budget (a longer run continues a finished one), and less `foreground`
    at its default (the models released before that field existed keep their identity)."""
    return {k: v for k, v in asdict(cfg).items()
            if k != "steps" and not (k == "foreground" and v == "table-colour")}


# --- D_video in latent space (what the diffusion model and g_psi train on) ------------------------
ENCODE_CHUNK = 2048   # clips read from D_video at a time: a large dataset's frames stay on disk
def tiled_first_frames(videos: np.ndarray, T: int = FRAMES_PER_SUBGOAL) -> np.ndarray:
    """(N,T',H,W,3) -> each video's first frame repeated T times (the conditioning video)."""
    return np.repeat(videos[:, :1], T, axis=1)


def encode_video_dataset(autoencoder: TriplaneAutoencoder, env: str, train_tasks: int, seed: int = 0,
                         workers: int = 1, cache: ArtifactCache | None = None, recovery: bool = False) -> dict:
    """Latents of D_video (with `recovery`, of its recovery clips: `recovery_clips`) and of its tiled first frames,
    cached per autoencoder weights, with the per-channel mean and std that standardise them (diffusion assumes
    unit-scale data)."""
    cache = cache or ArtifactCache()
    config = lambda n: {"env": env, "train_tasks": n, "seed": seed, "autoencoder": fingerprint(autoencoder),
                        **({"recovery": True} if recovery else {})}
    hit = cache.load("video_latents", config(train_tasks), CODE_VERSION)
    if hit is not None:
        return hit
    videos, subgoals = load_clips(env, train_tasks, seed, recovery, workers, cache).video()
    prefix = None if recovery else _cached_prefix(cache, config, train_tasks)
    done = 0 if prefix is None else len(prefix["z"])
    new = encode_clips(autoencoder, videos[done:], f"clips of {env}")
    if prefix is not None:
        z = torch.cat([prefix["z"], new["z"]])
        new = {"z": z, "first": torch.cat([prefix["first"], new["first"]]), **latent_stats(z)}
    latents = {**new, "subgoals": list(subgoals)}
    cache.save("video_latents", config(train_tasks), CODE_VERSION, latents)
    return latents


def _cached_prefix(cache: ArtifactCache, config, train_tasks: int) -> dict | None:
    """The cached latents of the largest smaller dataset of the same seed built in whole shards: its clips are
    the first ones of this dataset (`datasets._large_dataset`), so only the rest need encoding (D_video grown
    from 6,000 to 12,000 tasks: half the ~40 min)."""
    for n in range((train_tasks - 1) // SHARD_TASKS * SHARD_TASKS, 0, -SHARD_TASKS):   # shard 0 is the 1,000-task set
        if (hit := cache.load("video_latents", config(n), CODE_VERSION)) is not None:
            return hit
    return None


def encode_clips(autoencoder: TriplaneAutoencoder, videos: np.ndarray, what: str = "clips") -> dict:
    """Latents `z` of (N,T,H,W,3) clips (a memory map stays on disk: read a chunk at a time) and `first` of their
    tiled first frames, with the per-channel `mean` and `std` of `z`."""
    # 24,000 clips took ~30 min on 2 cores shared with other work (object-arrange's grown D_video)
    starts = tqdm(range(0, len(videos), ENCODE_CHUNK), desc=f"encoding {len(videos)} {what}", leave=False,
                  disable=not progress_enabled() or len(videos) <= ENCODE_CHUNK)
    parts = [(autoencoder.encode_numpy(chunk), autoencoder.encode_numpy(tiled_first_frames(chunk)))
             for chunk in (np.asarray(videos[i:i + ENCODE_CHUNK]) for i in starts)]
    z = torch.cat([zc for zc, _ in parts])
    return {"z": z, "first": torch.cat([fc for _, fc in parts]), **latent_stats(z)}


def latent_stats(z: torch.Tensor) -> dict:
    """The per-channel `mean` and `std` of latents `z` (N, C, H, W) that standardise them."""
    return {"mean": z.mean(dim=(0, 2, 3), keepdim=True), "std": z.std(dim=(0, 2, 3), keepdim=True)}


MODEL = TrainedModel("video-autoencoder", "video_autoencoder-{env}", config=autoencoder_config,
                     build=TriplaneAutoencoder, identity=_identity, train=train_autoencoder)


def load_released(env: str) -> TriplaneAutoencoder:
    """The released full-scale v_enc of `env`."""
    return MODEL.load_released(env)
