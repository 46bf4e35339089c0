"""f_phi's decoder readout: one query per candidate subgoal reads the image's tokens and its rival candidates.

`subgoal_classifier` builds it (`make_classifier`, readout "decoder") and trains it; this module holds the network.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn

from hip_lite.action.encoders import to_float_images
from hip_lite.task import scene_targets
from hip_lite.visual import grounding

if TYPE_CHECKING:
    from hip_lite.task.subgoal_classifier import ClassifierConfig


class CandidateDecoder(nn.Module):
    """f_phi as a small transformer decoder: one query per candidate (its words and the goal) reads
    the image's spatial tokens (cross-attention) and its rival candidates (self-attention).

    Made for object-arrange, where the right candidate depends on where *its* object is (in a box or
    not) and on whether the goal's earlier objects are done: a per-candidate spatial look at the
    image and a view of the other candidates, which pooled image features and an independent MLP
    score per candidate do not give. Without positional encodings between candidates it stays
    indifferent to their order.

    The image tokens come from a pretrained, frozen frame encoder (the paper's f_phi starts from an
    ImageNet ResNet-18; ours from the frame encoder of this domain's video autoencoder, trained on
    the train tasks' videos). Trained from scratch, the same decoder had not left the image-blind
    rule's loss after 1,900 steps; on the pretrained tokens its loss fell from the first few hundred.

    With `pixel_tokens`, each token also gets the output of convolutions over the pixels that train with the
    decoder (the refit pick / place head's keys, which see 65 pixels: `grounding.pixel_keys`). The frozen
    tokens were trained to redraw frames, not to tell which of a few-pixel objects is which: the calibrated
    object-arrange f_phi on them reads "in the brown box" right for 76 % of the candidates of 50 unseen tasks
    (46 % hold) and finds 7 % of the still-dirty ones (`scene_readings`).
    """

    def __init__(self, cfg: ClassifierConfig, goal_dim: int, candidate_dim: int, frame_encoder: nn.Module,
                 channels: int, dim: int = 128, layers: int = 2, heads: int = 4):
        super().__init__()
        self.cfg = cfg
        self.frames = frame_encoder.requires_grad_(False)       # (3, 48, 64) -> (channels, 12, 16)
        self.tokens = nn.Conv2d(channels + 2, dim, 1)            # + 2 coordinate channels: where each token is
        self.pixels = grounding.pixel_keys(5, 64, dim, context=2) if cfg.pixel_tokens else None   # RGB + (y, x)
        if self.pixels is not None:      # a branch that starts at zero leaves the tokens, and a warm start, as they were
            nn.init.zeros_(self.pixels[-1].weight)
            nn.init.zeros_(self.pixels[-1].bias)
        self.query = nn.Linear(goal_dim + candidate_dim, dim)
        self.layers = nn.ModuleList(nn.TransformerDecoderLayer(dim, heads, 2 * dim, dropout=0.0, batch_first=True,
                                                               norm_first=True) for _ in range(layers))
        self.score = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, 1))
        # what the scene shows of each candidate's object, from its query (training only: `scene_targets`)
        self.scene = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, scene_targets.count(cfg.env))) \
            if cfg.aux_weight else None

    def image_tokens(self, images: torch.Tensor) -> torch.Tensor:
        x = to_float_images(images)
        with torch.no_grad():
            h = self.frames(x)
        B, _, H, W = h.shape
        tokens = self.tokens(torch.cat([h, grounding.pixel_coords(B, (H, W))], 1))
        if self.pixels is not None:      # (B, dim, 12, 16) as well
            tokens = tokens + self.pixels(torch.cat([x, grounding.pixel_coords(B, x.shape[-2:])], 1))
        return tokens.flatten(2).transpose(1, 2)        # (B, H*W, dim)

    def forward(self, images: torch.Tensor, goal: torch.Tensor, candidates: torch.Tensor,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        """Same interface as `SubgoalClassifier.forward`."""
        logits = self.score(self.queries(images, goal, candidates, mask)).squeeze(-1)
        return logits if mask is None else logits.masked_fill(~mask, float("-inf"))

    def queries(self, images, goal, candidates, mask=None) -> torch.Tensor:
        """(B, M, dim): each candidate's query after reading the image and its rivals."""
        memory = self.image_tokens(images)
        q = self.query(torch.cat([goal[:, None].expand(-1, candidates.shape[1], -1), candidates], dim=-1))
        for layer in self.layers:
            q = layer(q, memory, tgt_key_padding_mask=None if mask is None else ~mask)
        return q

    def with_scene(self, images, goal, candidates) -> tuple[torch.Tensor, torch.Tensor]:
        """(the logits, the scene targets' logits (B, M, count)): both from one pass."""
        q = self.queries(images, goal, candidates)
        return self.score(q).squeeze(-1), self.scene(q)
