"""Image encoders for 48x64 observations: a small ResNet and a small ViT behind one interface.

Both map uint8 (B, H, W, 3) images to (B, feature_dim) features. `load_init` is the hook for a
pretrained initialisation (the MAE-pretrained ViT of `action.pretraining`, our VC-1 stand-in).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class EncoderConfig:
    kind: str = "resnet"          # "resnet" | "vit"
    width: int = 32               # resnet: first stage channels; vit: token dim = 4 * width
    depth: int = 4                # resnet: stages (each halves the resolution); vit: transformer blocks
    feature_dim: int = 256
    image_hw: tuple[int, int] = (48, 64)
    patch: int = 8                # vit only


def to_float_images(images: torch.Tensor) -> torch.Tensor:
    """uint8 (B,H,W,3) -> float (B,3,H,W) in [-1, 1]."""
    return images.permute(0, 3, 1, 2).float().div(127.5).sub(1.0)


class _Block(nn.Module):
    """A ResNet basic block that halves the resolution."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.body = nn.Sequential(nn.Conv2d(cin, cout, 3, 2, 1, bias=False), nn.GroupNorm(8, cout), nn.SiLU(),
                                  nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.GroupNorm(8, cout))
        self.skip = nn.Sequential(nn.Conv2d(cin, cout, 1, 2, bias=False), nn.GroupNorm(8, cout))

    def forward(self, x):
        return torch.nn.functional.silu(self.body(x) + self.skip(x))


class SmallResNet(nn.Module):
    """Stem + `depth` downsampling blocks; the final map is flattened (not pooled), because where
    the arm is in the image is exactly what a state regressor needs."""

    def __init__(self, cfg: EncoderConfig):
        super().__init__()
        chans = [cfg.width * 2 ** min(i, 3) for i in range(cfg.depth)]
        layers = [nn.Conv2d(3, cfg.width, 3, 1, 1), nn.SiLU()]
        cin = cfg.width
        for cout in chans:
            layers.append(_Block(cin, cout))
            cin = cout
        self.trunk = nn.Sequential(*layers)
        h, w = (s // 2 ** cfg.depth for s in cfg.image_hw)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(cin * h * w, cfg.feature_dim), nn.SiLU())

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(to_float_images(images)))


class SmallViT(nn.Module):
    """Patchify (8x8) -> transformer encoder -> CLS token, as in ViT / VC-1, scaled down."""

    def __init__(self, cfg: EncoderConfig):
        super().__init__()
        dim = 4 * cfg.width
        self.patchify = nn.Conv2d(3, dim, cfg.patch, cfg.patch)
        n_tokens = (cfg.image_hw[0] // cfg.patch) * (cfg.image_hw[1] // cfg.patch)
        self.cls = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos = nn.Parameter(torch.randn(1, n_tokens + 1, dim) * 0.02)
        layer = nn.TransformerEncoderLayer(dim, nhead=4, dim_feedforward=2 * dim, dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, cfg.depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)
        self.head = nn.Sequential(nn.Linear(dim, cfg.feature_dim), nn.SiLU())

    def patch_tokens(self, images: torch.Tensor) -> torch.Tensor:
        """(B, patches, dim): each patch embedded, with its position (masked autoencoding keeps a subset)."""
        return self.patchify(to_float_images(images)).flatten(2).transpose(1, 2) + self.pos[:, 1:]

    def encode(self, patch_tokens: torch.Tensor) -> torch.Tensor:
        """(B, 1 + n, dim): the CLS token and any n patch tokens after the transformer."""
        cls = (self.cls + self.pos[:, :1]).expand(len(patch_tokens), -1, -1)
        return self.norm(self.blocks(torch.cat([cls, patch_tokens], dim=1)))

    def tokens(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 1 + patches, dim) after the transformer."""
        return self.encode(self.patch_tokens(images))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.tokens(images)[:, 0])


ENCODERS = {"resnet": SmallResNet, "vit": SmallViT}


def make_encoder(cfg: EncoderConfig) -> nn.Module:
    """The encoder named by cfg.kind; raises ValueError listing the valid kinds."""
    if cfg.kind not in ENCODERS:
        raise ValueError(f"unknown encoder {cfg.kind!r}; valid encoders: {', '.join(ENCODERS)}")
    return ENCODERS[cfg.kind](cfg)


def load_init(encoder: nn.Module, state_dict: dict) -> None:
    """Initialise an encoder from a pretrained checkpoint (e.g. an MAE-pretrained ViT); strict on names."""
    missing, unexpected = encoder.load_state_dict(state_dict, strict=False)
    if missing or unexpected:
        raise ValueError(f"init checkpoint does not fit the encoder: missing {missing[:3]}, unexpected {unexpected[:3]}")
