"""Grounding: where in the first frame the subgoal's pick and place are, as maps the video model reads.

Why it exists. Trained on the diffusion loss alone, our video model learned where things go but not
which object to pick: its pick error stayed at the level of a trajectory from another scene through
12,000 steps and two architecture variants (notebook 03, issue 7's notes). The text and the first frame
do hold the answer: this head, trained on its own, finds the pick cell in seconds. HiP's video model
starts from internet-scale pretraining, which already knows what "the red block" looks like; ours starts
from nothing, and this head is our substitute for that knowledge.

What it is. From the subgoal's word states and the first frame's z^T (C x 12 x 16), one softmax over the
12 x 16 latent cells per head (a text query against convolutional keys). Heads 0 and 1 are trained by
cross-entropy to the cell where the demonstration's suction switched on (pick) and where it was last on
(place): labels from the oracle's robot states (forward kinematics, then the camera), used in training
only. The others are free. The maps, and their x and y marginals laid out where the tri-plane canvas holds
x (z^H) and y (z^W), enter the noise model as extra input channels. At planning time the head reads only
the text and the first frame.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hip_lite.cache import ArtifactCache, source_hash
from hip_lite.datasets import load_dataset
from hip_lite.envs import get_domain
from hip_lite.robot import N_JOINTS
from hip_lite.scales import FRAMES_PER_SUBGOAL

ROWS, COLS = 12, 16          # z^T's cells (4 x 4 pixels each); the canvas is z^T over z^H over z^W
PIXELS_PER_CELL = 4
TARGETS = ("pick", "place")  # the supervised heads, in order


def suction_tips(env, states: np.ndarray) -> np.ndarray | None:
    """(2, 3) tip positions (m) where the suction first switches on (pick) and where it is last on
    (place), for a trajectory of robot states (T, 7); None if the suction never switches on."""
    on = np.flatnonzero(states[:, N_JOINTS] > 0.5)
    if len(on) == 0:
        return None
    return np.stack([env.robot.fk_tip(states[i, :N_JOINTS]) for i in (on[0], on[-1])])


def cell_of(env, point) -> int:
    """The z^T cell (row * 16 + column) that a world point appears in."""
    col, row = env.camera.project(point)
    row = min(max(int(row // PIXELS_PER_CELL), 0), ROWS - 1)
    return row * COLS + min(max(int(col // PIXELS_PER_CELL), 0), COLS - 1)


def grasp_cells(env_name: str, states: np.ndarray) -> np.ndarray:
    """(N, 2) pick and place cells of N demonstrations' robot states (N, T, 7); -1 where no suction."""
    domain = get_domain(env_name)
    cells = np.full((len(states), len(TARGETS)), -1)
    with domain.make_env() as env:
        env.reset(domain.sample_tasks("seen", 1, 0)[0])      # forward kinematics only needs the robot
        for n, trajectory in enumerate(states):
            if (tips := suction_tips(env, trajectory)) is not None:
                cells[n] = [cell_of(env, tip) for tip in tips]
    return cells


def dataset_cells(env: str, train_tasks: int, seed: int = 0, split: str = "seen",
                  cache: ArtifactCache | None = None) -> torch.Tensor:
    """The grounding labels of an oracle dataset (forward kinematics of every clip), cached."""
    cache = cache or ArtifactCache()
    config = {"env": env, "tasks": train_tasks, "seed": seed, "split": split}
    build = lambda: grasp_cells(env, load_dataset(env, train_tasks, seed, split=split, cache=cache).states)
    return torch.from_numpy(cache.get_or_build("grounding_cells", config, source_hash("grounding.py"), build))


class GroundingHead(nn.Module):
    """(first-frame canvas, word states) -> per head a softmax over z^T's cells, and the maps as channels."""

    def __init__(self, latent_channels: int, text_dim: int, heads: int = 4, dim: int = 32, width: int = 64):
        super().__init__()
        self.heads, self.dim = heads, dim
        self.queries = nn.Parameter(torch.randn(heads, text_dim) * 0.02)      # which words each head reads
        self.to_query = nn.Parameter(torch.randn(heads, text_dim, dim) * text_dim ** -0.5)
        self.keys = nn.Sequential(nn.Conv2d(latent_channels + 2, width, 3, padding=1), nn.SiLU(),
                                  nn.Conv2d(width, width, 3, padding=1), nn.SiLU(), nn.Conv2d(width, heads * dim, 1))
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, ROWS), torch.linspace(-1, 1, COLS), indexing="ij")
        self.register_buffer("coords", torch.stack([ys, xs])[None])           # "left of" needs positions

    def logits(self, first: torch.Tensor, text: torch.Tensor, text_mask: torch.Tensor) -> torch.Tensor:
        """(B, heads, 192) cell scores; `first` is the standardised first-frame canvas (B, C, 40, 16)."""
        B = len(first)
        scene = torch.cat([first[:, :, :ROWS], self.coords.expand(B, -1, -1, -1)], 1)
        words = torch.einsum("hd,btd->bht", self.queries, text).masked_fill(~text_mask[:, None], -1e9).softmax(-1)
        query = torch.einsum("bht,btd,hde->bhe", words, text, self.to_query)
        keys = self.keys(scene).view(B, self.heads, self.dim, ROWS * COLS)
        return torch.einsum("bhe,bhep->bhp", query, keys) / self.dim ** 0.5

    def channels(self, first: torch.Tensor, text: torch.Tensor, text_mask: torch.Tensor) -> torch.Tensor:
        """(B, heads, 40, 16): each map (peak 1) on z^T's rows, its x-marginal on z^H's (tiled over time),
        its y-marginal on z^W's columns (tiled over time). Zero for the null text (a single token; every
        subgoal has several), so the unconditional noise of classifier-free guidance sees no map."""
        a = self.logits(first, text, text_mask).softmax(-1).view(len(first), self.heads, ROWS, COLS)
        T = FRAMES_PER_SUBGOAL
        along_x = _peak_one(a.sum(2, keepdim=True)).expand(-1, -1, T, -1)
        along_y = _peak_one(a.sum(3, keepdim=True)).expand(-1, -1, -1, T)
        has_text = (text_mask.sum(1) > 1).float()[:, None, None, None]
        return has_text * torch.cat([_peak_one(a), along_x, along_y], dim=2)


def _peak_one(maps: torch.Tensor) -> torch.Tensor:
    """Scale each (B, heads, ...) map so that its largest value is 1: a sharp map gives a clear spot."""
    return maps / maps.flatten(2).amax(-1)[..., None, None].clamp_min(1e-6)


def grounding_loss(head: GroundingHead, first, text, text_mask, cells: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the supervised heads to the demonstration's pick / place cells (-1: skipped)."""
    logits = head.logits(first, text, text_mask)[:, :len(TARGETS)]
    known = cells >= 0
    if not known.any():
        return logits.sum() * 0.0
    return F.cross_entropy(logits[known], cells[known])


def pretrain(head: GroundingHead, first, text, text_mask, cells: torch.Tensor, steps: int = 800, lr: float = 1e-3,
             batch: int = 64, seed: int = 0) -> None:
    """Fit the head alone to the labels (Adam; on paint-block 800 steps take ~40 s on one core and find
    the pick cell or a neighbour in ~0.9 of unseen clips; longer over-fits)."""
    optimizer = torch.optim.Adam(head.parameters(), lr)
    rng = np.random.default_rng([seed, 7])
    for _ in range(steps):
        idx = torch.from_numpy(rng.integers(0, len(first), batch))
        loss = grounding_loss(head, first[idx], text[idx], text_mask[idx], cells[idx])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()


@torch.no_grad()
def cell_accuracy(head: GroundingHead, first, text, text_mask, cells: torch.Tensor) -> dict:
    """Per target: the fraction of clips whose most likely cell is the labelled one (`exact`) or one of
    its 8 neighbours (`near`: the block spans ~1-2 cells). Chance is 1/192 and ~9/192."""
    predicted = head.logits(first, text, text_mask)[:, :len(TARGETS)].argmax(-1)
    distance = torch.maximum((predicted // COLS - cells // COLS).abs(), (predicted % COLS - cells % COLS).abs())
    out = {}
    for j, target in enumerate(TARGETS):
        known = cells[:, j] >= 0
        out[f"{target}_exact"] = float((distance[known, j] == 0).float().mean())
        out[f"{target}_near"] = float((distance[known, j] <= 1).float().mean())
    return out
