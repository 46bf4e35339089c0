"""Masked-autoencoder pretraining of the inverse dynamics' ViT on the pretraining corpus: our VC-1 stand-in.

The paper initialises p_psi with VC-1, a ViT-B trained by masked autoencoding (MAE, He et al. 2022) on
egocentric video frames and ImageNet. We cannot download it, so we train the same objective, scaled down,
on the frames of our pretraining corpus (`envs.corpus`: varied scenes and arm motions, none of the
domains'): cut each 48x64 frame into 8x8 patches, hide 75 % of them, let the ViT see only the rest, and
let a small decoder paint the hidden ones back. Only the ViT (`SmallViT`, the inverse dynamics' encoder)
is kept for finetuning (`InverseDynamicsConfig.init_from = WEIGHTS`); the decoder is thrown away, as in
MAE. The robot states in the corpus are never read: this is self-supervised, like VC-1.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch
from torch import nn

from hip_lite.action.encoders import EncoderConfig, SmallViT, to_float_images
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.scales import get_scale
from hip_lite.core.training import TrainResult, train_resumable
from hip_lite.envs.corpus import CORPUS_CLIPS, load_corpus

CODE_VERSION = "mae-1"
WEIGHTS = "mae_vit"     # one pretrained encoder for every domain, as VC-1 is one


@dataclass(frozen=True)
class MAEConfig:
    encoder: EncoderConfig = field(default_factory=lambda: EncoderConfig(kind="vit"))   # p_psi's ViT, exactly
    corpus_clips: int = CORPUS_CLIPS["full"]
    mask_ratio: float = 0.75        # MAE's: a hidden patch is rarely guessable from its neighbours alone
    decoder_dim: int = 64
    decoder_depth: int = 2
    steps: int = 10_000
    batch_size: int = 128
    lr: float = 5e-4
    weight_decay: float = 0.05
    seed: int = 0


def mae_config(scale: str) -> MAEConfig:
    """`full` (the released encoder) or `ci` (the ci corpus, a minute of training)."""
    full = MAEConfig()
    if get_scale(scale).name == "full":
        return full
    return replace(full, corpus_clips=CORPUS_CLIPS["ci"], steps=150, batch_size=64, lr=1e-3)


def patch_pixels(images: torch.Tensor, patch: int) -> torch.Tensor:
    """uint8 (B,H,W,3) -> (B, patches, patch*patch*3) in [-1, 1], patches in the ViT's token order."""
    x = to_float_images(images)                                    # (B,3,H,W)
    x = x.unfold(2, patch, patch).unfold(3, patch, patch)          # (B,3,h,w,p,p)
    return x.permute(0, 2, 3, 4, 5, 1).flatten(3).flatten(1, 2)    # (B, h*w, p*p*3)


def normalised(pixels: torch.Tensor, eps: float = 1e-2) -> torch.Tensor:
    """Each patch standardised by its own mean and variance (MAE's target: it stresses edges over flat colour)."""
    mean, var = pixels.mean(-1, keepdim=True), pixels.var(-1, keepdim=True)
    return (pixels - mean) / (var + eps).sqrt()


class MaskedAutoencoder(nn.Module):
    """The ViT encoder on the visible patches, then a light decoder that predicts every hidden patch."""

    def __init__(self, cfg: MAEConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = SmallViT(cfg.encoder)
        h, w = (s // cfg.encoder.patch for s in cfg.encoder.image_hw)
        self.n_patches, dim, ddim = h * w, 4 * cfg.encoder.width, cfg.decoder_dim
        self.to_decoder = nn.Linear(dim, ddim)
        self.mask_token = nn.Parameter(torch.zeros(1, 1, ddim))
        self.decoder_pos = nn.Parameter(torch.randn(1, self.n_patches, ddim) * 0.02)
        layer = nn.TransformerEncoderLayer(ddim, nhead=4, dim_feedforward=2 * ddim, dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.decoder = nn.TransformerEncoder(layer, cfg.decoder_depth, enable_nested_tensor=False)
        self.to_pixels = nn.Sequential(nn.LayerNorm(ddim), nn.Linear(ddim, cfg.encoder.patch ** 2 * 3))

    def random_masks(self, batch: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Per image, the indices of its visible and of its hidden patches (a random `mask_ratio` hidden)."""
        keep = max(1, round(self.n_patches * (1 - self.cfg.mask_ratio)))
        order = torch.rand(batch, self.n_patches, generator=generator).argsort(dim=1)
        return order[:, :keep], order[:, keep:]

    def predict(self, images: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
        """(B, patches, patch*patch*3): every patch as the decoder paints it from the `visible` ones alone."""
        tokens = self.encoder.patch_tokens(images)
        seen = torch.gather(tokens, 1, visible[..., None].expand(-1, -1, tokens.shape[-1]))
        latent = self.to_decoder(self.encoder.encode(seen)[:, 1:])
        grid = self.mask_token.expand(len(images), self.n_patches, -1)
        grid = grid.scatter(1, visible[..., None].expand(-1, -1, latent.shape[-1]), latent)
        return self.to_pixels(self.decoder(grid + self.decoder_pos))

    def loss(self, images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """MSE on the hidden patches' standardised pixels (the visible ones are not scored, as in MAE)."""
        visible, hidden = self.random_masks(len(images), generator)
        err = ((self.predict(images, visible) - normalised(patch_pixels(images, self.cfg.encoder.patch))) ** 2).mean(-1)
        return torch.gather(err, 1, hidden).mean()

    @torch.no_grad()
    def reconstruct(self, images: torch.Tensor, generator: torch.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(masked input, reconstruction) as uint8 images for a figure. The prediction is of standardised
        patches, so each hidden patch is shown with its true mean and spread put back (as MAE's figures do)."""
        patch = self.cfg.encoder.patch
        visible, _ = self.random_masks(len(images), generator)
        truth = patch_pixels(images, patch)
        mean, std = truth.mean(-1, keepdim=True), (truth.var(-1, keepdim=True) + 1e-2).sqrt()
        painted = (self.predict(images, visible) * std + mean).clamp(-1, 1)
        shown = torch.full_like(truth, -0.2)   # hidden patches grey in the input
        rows = torch.arange(len(images))[:, None]
        shown[rows, visible] = truth[rows, visible]
        painted[rows, visible] = truth[rows, visible]
        return tuple(_unpatch(x, images.shape[1:3], patch) for x in (shown, painted))


def _unpatch(pixels: torch.Tensor, hw: tuple[int, int], patch: int) -> np.ndarray:
    """`patch_pixels`' inverse: (B, patches, p*p*3) in [-1, 1] -> uint8 (B,H,W,3)."""
    h, w = hw[0] // patch, hw[1] // patch
    x = pixels.reshape(len(pixels), h, w, patch, patch, 3).permute(0, 1, 3, 2, 4, 5).reshape(len(pixels), *hw, 3)
    return ((x + 1) * 127.5).round().clamp(0, 255).to(torch.uint8).numpy()


class PatchFeatures(nn.Module):
    """A frozen ViT as a frame encoder: uint8 (B,H,W,3) -> the mean of its patch tokens (MAE trains the patches,
    not the CLS token). With the released MAE's ViT: frame features learnt from the corpus alone, no domain's
    labels (the video distance's frame encoder: `visual.video_metrics.frame_encoder`)."""

    def __init__(self, vit: SmallViT):
        super().__init__()
        self.vit = vit

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.vit.tokens(images)[:, 1:].mean(1)


@torch.no_grad()
def features(encoder: SmallViT, frames: np.ndarray, batch: int = 256) -> np.ndarray:
    """(N, dim): `PatchFeatures` of each frame."""
    net = PatchFeatures(encoder).eval()
    return torch.cat([net(torch.from_numpy(np.ascontiguousarray(frames[i:i + batch])))
                      for i in range(0, len(frames), batch)]).numpy()


def linear_probe(encoder: SmallViT, train: tuple[np.ndarray, np.ndarray], test: tuple[np.ndarray, np.ndarray],
                 ridge: float = 1.0) -> float:
    """How much of the robot state a frozen encoder's features hold: a ridge regression from `features` to the
    standardised state, fitted on `train` (frames, states) and scored on `test` as MSE (1: no better than the
    mean state). No encoder weight moves, so it compares what pretraining put in the features."""
    (x_train, y_train), (x_test, y_test) = train, test
    f_train, f_test = features(encoder, x_train), features(encoder, x_test)
    mu, sd = f_train.mean(0), f_train.std(0) + 1e-6
    a, b = (np.c_[(f - mu) / sd, np.ones(len(f))] for f in (f_train, f_test))
    y_mean, y_std = y_train.mean(0), y_train.std(0) + 1e-3
    w = np.linalg.solve(a.T @ a + ridge * np.eye(a.shape[1]), a.T @ ((y_train - y_mean) / y_std))
    return float(((b @ w - (y_test - y_mean) / y_std) ** 2).mean())


def corpus_frames(frames: np.ndarray, idx: np.ndarray) -> torch.Tensor:
    """Frames `idx` of the corpus's (N, T, H, W, 3) clips, counted as one flat list of N*T frames."""
    t = frames.shape[1]
    order = np.argsort(idx)   # sorted reads from the memory map, then back to the drawn order
    rows = frames[idx[order] // t, idx[order] % t]
    return torch.from_numpy(np.ascontiguousarray(rows[np.argsort(order)]))


def train_mae(cfg: MAEConfig, minutes: float | None = None, workers: int = 1,
              cache: ArtifactCache | None = None) -> TrainResult:
    """Pretrain (or resume, or load) the MAE on the corpus's frames; the corpus is generated on first use."""
    torch.manual_seed(cfg.seed)
    model = MaskedAutoencoder(cfg)

    def make_loss(net):
        frames = load_corpus(cfg.corpus_clips, seed=cfg.seed, workers=workers, cache=cache).frames
        n_frames = frames.shape[0] * frames.shape[1]

        def loss_fn(net, rng):
            generator = torch.Generator().manual_seed(int(rng.integers(2 ** 31)))
            return net.loss(corpus_frames(frames, rng.integers(0, n_frames, cfg.batch_size)), generator)
        return loss_fn

    return train_resumable("mae_vit", asdict(cfg), CODE_VERSION, model, make_loss, cfg.steps, cfg.lr,
                           cfg.weight_decay, cfg.seed, minutes, cache, warm_start=MODEL.warm_start(asdict(cfg)))


MODEL = TrainedModel("mae-vit", WEIGHTS, config=lambda env, scale: mae_config(scale), build=MaskedAutoencoder,
                     identity=lambda cfg, model: asdict(cfg), train=train_mae)


def load_released() -> MaskedAutoencoder:
    """The released corpus-pretrained MAE (verified against the full preset)."""
    return MODEL.load_released()
