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

import copy
import time
from contextlib import contextmanager

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from hip_lite.core.cache import ArtifactCache, source_hash
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.envs import get_domain
from hip_lite.envs.datasets import load_dataset
from hip_lite.envs.robot import N_JOINTS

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


@contextmanager
def kinematics(env_name: str):
    """An environment for forward kinematics and the camera (`suction_tips`, `camera.project`): only the
    robot matters, so any task's scene will do."""
    domain = get_domain(env_name)
    with domain.make_env() as env:
        env.reset(domain.sample_tasks("seen", 1, 0)[0])
        yield env


def grasp_cells(env_name: str, states: np.ndarray) -> np.ndarray:
    """(N, 2) pick and place cells of N demonstrations' robot states (N, T, 7); -1 where no suction."""
    cells = np.full((len(states), len(TARGETS)), -1)
    with kinematics(env_name) as env:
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
    return torch.from_numpy(cache.get_or_build("grounding_cells", config, source_hash("visual/grounding.py"), build))


class GroundingHead(nn.Module):
    """(first-frame canvas, word states) -> per head a softmax over z^T's cells, and the maps as channels."""

    def __init__(self, latent_channels: int, text_dim: int, heads: int = 4, dim: int = 32, width: int = 64):
        super().__init__()
        self.heads, self.dim = heads, dim
        self.queries = nn.Parameter(torch.randn(heads, text_dim) * 0.02)      # which words each head reads
        self.to_query = nn.Parameter(torch.randn(heads, text_dim, dim) * text_dim ** -0.5)
        self.keys = self._keys(latent_channels + 2, width, heads * dim)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, ROWS), torch.linspace(-1, 1, COLS), indexing="ij")
        self.register_buffer("coords", torch.stack([ys, xs])[None])           # "left of" needs positions

    @staticmethod
    def _keys(inputs: int, width: int, out: int) -> nn.Module:
        return nn.Sequential(nn.Conv2d(inputs, width, 3, padding=1), nn.SiLU(),
                             nn.Conv2d(width, width, 3, padding=1), nn.SiLU(), nn.Conv2d(width, out, 1))

    def logits(self, first: torch.Tensor, text: torch.Tensor, text_mask: torch.Tensor) -> torch.Tensor:
        """(B, heads, 192) cell scores; `first` is the standardised first-frame canvas (B, C, 40, 16)."""
        scene = torch.cat([first[:, :, :ROWS], self.coords.expand(len(first), -1, -1, -1)], 1)
        return self._match(self.keys(scene), text, text_mask)

    def _match(self, keys: torch.Tensor, text: torch.Tensor, text_mask: torch.Tensor) -> torch.Tensor:
        """Each head's text query against the keys (B, heads * dim, 12, 16) of every cell."""
        B = len(keys)
        words = torch.einsum("hd,btd->bht", self.queries, text).masked_fill(~text_mask[:, None], -1e9).softmax(-1)
        query = torch.einsum("bht,btd,hde->bhe", words, text, self.to_query)
        keys = keys.view(B, self.heads, self.dim, ROWS * COLS)
        return torch.einsum("bhe,bhep->bhp", query, keys) / self.dim ** 0.5

    def channels(self, first: torch.Tensor, text: torch.Tensor, text_mask: torch.Tensor,
                 logits: torch.Tensor | None = None) -> torch.Tensor:
        """(B, heads, 40, 16): each map (peak 1) on z^T's rows, its x-marginal on z^H's (tiled over time),
        its y-marginal on z^W's columns (tiled over time). Zero for the null text (a single token; every
        subgoal has several), so the unconditional noise of classifier-free guidance sees no map. `logits`
        given (B, heads, 192): the maps of those scores instead of this head's (`PixelGroundingHead`)."""
        logits = self.logits(first, text, text_mask) if logits is None else logits
        a = logits.softmax(-1).view(len(first), self.heads, ROWS, COLS)
        T = FRAMES_PER_SUBGOAL
        along_x = _peak_one(a.sum(2, keepdim=True)).expand(-1, -1, T, -1)
        along_y = _peak_one(a.sum(3, keepdim=True)).expand(-1, -1, -1, T)
        has_text = (text_mask.sum(1) > 1).float()[:, None, None, None]
        return has_text * torch.cat([_peak_one(a), along_x, along_y], dim=2)


class PixelGroundingHead(GroundingHead):
    """The pick and place heads again, reading the first frame's pixels (48 x 64) instead of its z^T
    latent; two stride-2 convolutions bring the keys to z^T's 12 x 16 cells. Fitted alone after the video
    model (`grounding_refit`) on more demonstrations than the video model trained on, it finds more of
    other tasks' pick cells than the video model's own head, whose maps it replaces for the supervised
    heads (the free ones stay the video model's)."""

    def __init__(self, text_dim: int, dim: int = 32, width: int = 64):
        super().__init__(3, text_dim, len(TARGETS), dim, width)     # RGB in place of latent channels
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, 48), torch.linspace(-1, 1, 64), indexing="ij")
        self.register_buffer("pixel_coords", torch.stack([ys, xs])[None])

    @staticmethod
    def _keys(inputs: int, width: int, out: int) -> nn.Module:
        return nn.Sequential(nn.Conv2d(inputs, 32, 3, padding=1), nn.SiLU(),            # RGB + (y, x)
                             nn.Conv2d(32, width, 3, stride=2, padding=1), nn.SiLU(),       # 24 x 32
                             nn.Conv2d(width, width, 3, stride=2, padding=1), nn.SiLU(),    # 12 x 16
                             nn.Conv2d(width, width, 3, padding=1), nn.SiLU(), nn.Conv2d(width, out, 1))

    def logits(self, frames: torch.Tensor, text: torch.Tensor, text_mask: torch.Tensor) -> torch.Tensor:
        """(B, 2, 192) cell scores; `frames` are first frames as `frame_pixels` gives them (B, 3, 48, 64)."""
        scene = torch.cat([frames, self.pixel_coords.expand(len(frames), -1, -1, -1)], 1)
        return self._match(self.keys(scene), text, text_mask)


def frame_pixels(frames: np.ndarray) -> torch.Tensor:
    """uint8 frames (B, H, W, 3) -> (B, 3, H, W) floats in [-1, 1], as `PixelGroundingHead` reads them."""
    return torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float() / 127.5 - 1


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


def fit_early_stopped(head: GroundingHead, train: tuple, val: tuple, steps: int = 8000, lr: float = 1e-3,
                      batch: int = 64, check_every: int = 250, seed: int = 0, log=None) -> list[dict]:
    """Fit the head alone on `train` = (first, text, text_mask, cells) and keep the weights that find the
    most pick and place cells of `val` (exact, summed): trained jointly with the video model, the head
    memorises its 1,000 tasks' clips (1.00 of them exact) and finds 0.6-0.7 of other tasks' cells. Returns
    the validation curve [{step, pick_exact, place_exact, ...}]; each step's loss goes to `log` (a
    `training.TrainLog`) if given."""
    optimizer = torch.optim.Adam(head.requires_grad_(True).parameters(), lr)   # an EMA copy comes frozen
    rng = np.random.default_rng([seed, 11])
    first, text, mask, cells = train
    best, best_state, curve, began = -1.0, copy.deepcopy(head.state_dict()), [], time.time()
    for step in range(1, steps + 1):
        idx = torch.from_numpy(rng.integers(0, len(first), batch))
        loss = grounding_loss(head, first[idx], text[idx], mask[idx], cells[idx])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if log is not None:
            log.append(step - 1, loss.item(), time.time() - began)
        if step % check_every == 0 or step == steps:
            scores = {"step": step, **cell_accuracy(head, *val)}
            curve.append(scores)
            if scores["pick_exact"] + scores["place_exact"] > best:
                best, best_state = scores["pick_exact"] + scores["place_exact"], copy.deepcopy(head.state_dict())
    head.load_state_dict(best_state)
    head.requires_grad_(False)
    return curve


@torch.no_grad()
def cell_accuracy(head: GroundingHead, first, text, text_mask, cells: torch.Tensor) -> dict:
    """`cells_found` by `head` on clips (its input `first`: latent canvases or, for `PixelGroundingHead`,
    pixels)."""
    return cells_found(head.logits(first, text, text_mask), cells)


def cells_found(logits: torch.Tensor, cells: torch.Tensor) -> dict:
    """Per target: the fraction of clips whose most likely cell (of `logits`, B x heads x 192) is the
    labelled one (`exact`) or one of its 8 neighbours (`near`: the block spans ~1-2 cells). Chance is
    1/192 and ~9/192."""
    predicted = logits[:, :len(TARGETS)].argmax(-1)
    distance = torch.maximum((predicted // COLS - cells // COLS).abs(), (predicted % COLS - cells % COLS).abs())
    out = {}
    for j, target in enumerate(TARGETS):
        known = cells[:, j] >= 0
        out[f"{target}_exact"] = float((distance[known, j] == 0).float().mean())
        out[f"{target}_near"] = float((distance[known, j] <= 1).float().mean())
    return out
