"""What Table 1's goal-conditioned baselines see: the frame x_t and the subgoal w, as one vector.

A small transformer in the manner of RT-1: the 48x64 frame becomes 3x4 patch tokens (four strided
convolutions), w becomes the frozen LM's per-word states (the paper's Flan-T5-Base; `core.text`), and one
learned query token reads both through self-attention. Each baseline puts its own head on the query's
state: Transformer BC regresses the next action from it, the Action Diffuser denoises an action sequence
conditioned on it.
"""
from __future__ import annotations

import torch
from torch import nn

from hip_lite.action.encoders import to_float_images
from hip_lite.core.text import TEXT_TOKENS


def conv_stem(dim: int, halvings: int) -> nn.Sequential:
    """48x64 RGB -> (dim, 48 / 2^halvings, 64 / 2^halvings): strided convolutions, each halving the resolution."""
    widths = [3] + [16 << i for i in range(halvings - 1)]
    layers = []
    for cin, cout in zip(widths, widths[1:]):
        layers += [nn.Conv2d(cin, cout, 3, 2, 1), nn.SiLU()]   # no norm layer: a third of a step's time on CPU
    return nn.Sequential(*layers, nn.Conv2d(widths[-1], dim, 3, 2, 1))


class ObservationEncoder(nn.Module):
    """[query; words of w; patches of x_t] -> transformer -> the query's state (B, dim)."""

    def __init__(self, text_dim: int, dim: int, layers: int, heads: int, halvings: int):
        super().__init__()
        self.stem = conv_stem(dim, halvings)
        patches = (48 >> halvings) * (64 >> halvings)
        self.words = nn.Linear(text_dim, dim)
        self.query = nn.Parameter(torch.zeros(1, 1, dim))
        self.word_pos = nn.Parameter(torch.randn(1, TEXT_TOKENS, dim) * 0.02)
        self.patch_pos = nn.Parameter(torch.randn(1, patches, dim) * 0.02)
        layer = nn.TransformerEncoderLayer(dim, heads, 4 * dim, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)

    def forward(self, images: torch.Tensor, words: torch.Tensor, word_mask: torch.Tensor) -> torch.Tensor:
        """uint8 (B,H,W,3), word states (B,L,text_dim) with their valid mask (B,L) -> (B, dim)."""
        n = int(word_mask.sum(1).max())    # the longest w here: the padding after it is masked anyway, so cut it
        words = self.words(words[:, :n]) + self.word_pos[:, :n]
        patches = self.stem(to_float_images(images)).flatten(2).transpose(1, 2) + self.patch_pos
        x = torch.cat([self.query.expand(len(images), -1, -1), words, patches], dim=1)
        keep = torch.ones(len(images), 1 + patches.shape[1], dtype=torch.bool)
        ignored = ~torch.cat([keep[:, :1], word_mask[:, :n], keep[:, 1:]], dim=1)
        return self.norm(self.blocks(x, src_key_padding_mask=ignored))[:, 0]
