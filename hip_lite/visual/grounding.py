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
only (or to the same points spread over the four cells around each: `bilinear_targets`, which say where
inside its cell a point is; the refit head's labels, `grounding_refit`). The others are free. The maps, and
their x and y marginals laid out where the tri-plane canvas holds x (z^H) and y (z^W), enter the noise model
as extra input channels. At planning time the head reads only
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
from hip_lite.visual.recovery_clips import load_clips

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
    return cell_of_pixel(*env.camera.project(point))


def cell_of_pixel(col: float, row: float) -> int:
    """The z^T cell (row * 16 + column) that a (column, row) pixel lies in."""
    row = min(max(int(row // PIXELS_PER_CELL), 0), ROWS - 1)
    return row * COLS + min(max(int(col // PIXELS_PER_CELL), 0), COLS - 1)


def bilinear_cells(col: float, row: float) -> list[tuple[int, float]]:
    """The (cell, weight) pairs that spread a (column, row) pixel over the four cell centres around it
    (centres at pixel 4 c + 2), weights summing to 1: a map that says where inside its cell a point is."""
    x = float(np.clip(col / PIXELS_PER_CELL - 0.5, 0, COLS - 1))      # cell coordinates, centres at integers
    y = float(np.clip(row / PIXELS_PER_CELL - 0.5, 0, ROWS - 1))
    x0, y0 = min(int(x), COLS - 2), min(int(y), ROWS - 2)
    fx, fy = x - x0, y - y0
    return [((y0 + dy) * COLS + x0 + dx, wy * wx) for dy, wy in ((0, 1 - fy), (1, fy))
            for dx, wx in ((0, 1 - fx), (1, fx))]


@contextmanager
def kinematics(env_name: str):
    """An environment for forward kinematics and the camera (`suction_tips`, `camera.project`): only the
    robot matters, so any task's scene will do."""
    domain = get_domain(env_name)
    with domain.make_env() as env:
        env.reset(domain.sample_tasks("seen", 1, 0)[0])
        yield env


def grasp_points(env_name: str, states: np.ndarray) -> np.ndarray:
    """(N, 2, 2) pixels (column, row) of the pick and place tips of N demonstrations' robot states
    (N, T, 7); NaN where the suction never switches on."""
    points = np.full((len(states), len(TARGETS), 2), np.nan)
    with kinematics(env_name) as env:
        for n, trajectory in enumerate(states):
            if (tips := suction_tips(env, trajectory)) is not None:
                points[n] = [env.camera.project(tip) for tip in tips]
    return points


def cells_of_points(points: np.ndarray) -> np.ndarray:
    """(N, 2) cells of `grasp_points`' pixels; -1 where there is none."""
    cells = [[-1 if np.isnan(p).any() else cell_of_pixel(*p) for p in row] for row in points]
    return np.array(cells, dtype=int).reshape(-1, len(TARGETS))


def bilinear_targets(points: torch.Tensor) -> torch.Tensor:
    """(N, 2, 192) soft labels of `grasp_points`' pixels (N, 2, 2): each spread over the four cell centres
    around it (`bilinear_cells`); all zero where there is none."""
    targets = torch.zeros(len(points), len(TARGETS), ROWS * COLS)
    for n, j in np.ndindex(*points.shape[:2]):
        if not torch.isnan(points[n, j]).any():
            for cell, weight in bilinear_cells(*points[n, j].tolist()):
                targets[n, j, cell] += weight
    return targets


def grasp_cells(env_name: str, states: np.ndarray) -> np.ndarray:
    """(N, 2) pick and place cells of N demonstrations' robot states (N, T, 7); -1 where no suction."""
    return cells_of_points(grasp_points(env_name, states))


def dataset_points(env: str, train_tasks: int, seed: int = 0, split: str = "seen",
                   cache: ArtifactCache | None = None, recovery: bool = False) -> torch.Tensor:
    """The pick and place pixels (`grasp_points`) of an oracle dataset's clips (forward kinematics), or with
    `recovery` of its recovery clips' (`recovery_clips`, seen tasks), cached."""
    cache = cache or ArtifactCache()
    config = {"env": env, "tasks": train_tasks, "seed": seed, "split": split, **({"recovery": True} if recovery else {})}
    if recovery:
        build = lambda: grasp_points(env, load_clips(env, train_tasks, seed, recovery=True, cache=cache).states)
    else:
        build = lambda: grasp_points(env, load_dataset(env, train_tasks, seed, split=split, cache=cache).states)
    return torch.from_numpy(cache.get_or_build("grounding_points", config, source_hash("visual/grounding.py"), build))


def dataset_cells(env: str, train_tasks: int, seed: int = 0, split: str = "seen",
                  cache: ArtifactCache | None = None, recovery: bool = False) -> torch.Tensor:
    """The grounding labels (cells) of an oracle dataset's clips (or of its recovery clips)."""
    return torch.from_numpy(cells_of_points(dataset_points(env, train_tasks, seed, split, cache, recovery).numpy()))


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


def pixel_keys(inputs: int, width: int, out: int, context: int = 0) -> nn.Module:
    """Convolutional keys from pixels (RGB + (y, x) at 48 x 64) to z^T's 12 x 16 cells, `out` channels each.

    `context` dilated convolutions (dilation 2, 4, ...) at 12 x 16 widen what each cell's key sees: the plain
    keys see 17 x 17 pixels, about half the calibrated brown box's length, and miss its middle by 2.4 px
    (median); with dilations 2 and 4 a key sees 65 pixels."""
    wide = [layer for d in (2 ** (i + 1) for i in range(context))
            for layer in (nn.Conv2d(width, width, 3, padding=d, dilation=d), nn.SiLU())]
    return nn.Sequential(nn.Conv2d(inputs, 32, 3, padding=1), nn.SiLU(),            # RGB + (y, x)
                         nn.Conv2d(32, width, 3, stride=2, padding=1), nn.SiLU(),       # 24 x 32
                         nn.Conv2d(width, width, 3, stride=2, padding=1), nn.SiLU(),    # 12 x 16
                         nn.Conv2d(width, width, 3, padding=1), nn.SiLU(), *wide, nn.Conv2d(width, out, 1))


def pixel_coords(batch: int = 1, size: tuple[int, int] = (48, 64)) -> torch.Tensor:
    """(batch, 2, H, W): each pixel's (y, x) in [-1, 1], the two channels `pixel_keys` reads beside RGB."""
    ys, xs = torch.meshgrid(torch.linspace(-1, 1, size[0]), torch.linspace(-1, 1, size[1]), indexing="ij")
    return torch.stack([ys, xs])[None].expand(batch, -1, -1, -1)


class PixelGroundingHead(GroundingHead):
    """The pick and place heads again, reading the first frame's pixels (48 x 64) instead of its z^T
    latent; two stride-2 convolutions bring the keys to z^T's 12 x 16 cells. Fitted alone after the video
    model (`grounding_refit`) on more demonstrations than the video model trained on, it finds more of
    other tasks' pick cells than the video model's own head, whose maps it replaces for the supervised
    heads (the free ones stay the video model's)."""

    def __init__(self, text_dim: int, dim: int = 32, width: int = 64, context: int = 0):
        super().__init__(3, text_dim, len(TARGETS), dim, width)     # RGB in place of latent channels
        if context:   # the same keys with dilated layers before their last projection
            self.keys = self._keys(self.keys[0].in_channels, width, len(TARGETS) * dim, context)
        self.register_buffer("pixel_coords", pixel_coords().clone())

    @staticmethod
    def _keys(inputs: int, width: int, out: int, context: int = 0) -> nn.Module:
        return pixel_keys(inputs, width, out, context)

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


def grounding_loss(head: GroundingHead, first, text, text_mask, labels: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the supervised heads to the demonstrations' pick / place: `labels` are cells
    (N, 2; -1: skipped) or soft labels over the cells (N, 2, 192; all zero: skipped, `bilinear_targets`)."""
    logits = head.logits(first, text, text_mask)[:, :len(TARGETS)]
    known = labels.sum(-1) > 0 if labels.is_floating_point() else labels >= 0
    if not known.any():
        return logits.sum() * 0.0
    if labels.is_floating_point():
        return -(labels[known] * logits[known].log_softmax(-1)).sum(-1).mean()
    return F.cross_entropy(logits[known], labels[known])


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
    """Fit the head alone on `train` = (first, text, text_mask, labels: cells or soft labels, as
    `grounding_loss` takes them) and keep the weights that do best on `val`: with cells as its labels, the
    most pick and place cells found (exact, summed); with pixels (N, 2, 2: `grasp_points`), the smallest
    distance (summed medians) from the maps' points (`map_points`) to them. Trained jointly with the video
    model, the head memorises its 1,000 tasks' clips (1.00 of them exact) and finds 0.6-0.7 of other tasks'
    cells. Returns the validation curve [{step, pick_exact, place_exact, ...}]; each step's loss goes to
    `log` (a `training.TrainLog`) if given."""
    optimizer = torch.optim.Adam(head.requires_grad_(True).parameters(), lr)   # an EMA copy comes frozen
    rng = np.random.default_rng([seed, 11])
    first, text, mask, labels = train
    best, best_state, curve, began = -np.inf, copy.deepcopy(head.state_dict()), [], time.time()
    for step in range(1, steps + 1):
        idx = torch.from_numpy(rng.integers(0, len(first), batch))
        loss = grounding_loss(head, first[idx], text[idx], mask[idx], labels[idx])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if log is not None:
            log.append(step - 1, loss.item(), time.time() - began)
        if step % check_every == 0 or step == steps:
            scores = {"step": step, **validation_scores(head, *val)}
            curve.append(scores)
            if (score := _kept_score(scores)) > best:
                best, best_state = score, copy.deepcopy(head.state_dict())
    head.load_state_dict(best_state)
    head.requires_grad_(False)
    return curve


def _kept_score(scores: dict) -> float:
    """What early stopping maximises: minus the pixel distances where there are any, else the cells found."""
    if "pick_px" in scores:
        return -(scores["pick_px"] + scores["place_px"])
    return scores["pick_exact"] + scores["place_exact"]


@torch.no_grad()
def validation_scores(head: GroundingHead, first, text, text_mask, labels: torch.Tensor) -> dict:
    """`cell_accuracy` for cells as `labels`; for pixels (N, 2, 2) `point_accuracy`."""
    if labels.is_floating_point():
        return point_accuracy(head, first, text, text_mask, labels)
    return cell_accuracy(head, first, text, text_mask, labels)


@torch.no_grad()
def point_accuracy(head: GroundingHead, first, text, text_mask, points: torch.Tensor) -> dict:
    """The cells found (`cells_found`) and, per target, the median distance in pixels from the point each
    map says (`map_points`) to the demonstration's (`{target}_px`)."""
    logits = head.logits(first, text, text_mask)[:, :len(TARGETS)]
    cells = torch.from_numpy(cells_of_points(points.numpy()))
    distance = (map_points(logits.softmax(-1)) - points).norm(dim=-1)
    out = cells_found(logits, cells)
    for j, target in enumerate(TARGETS):
        known = ~torch.isnan(distance[:, j])
        out[f"{target}_px"] = float(distance[known, j].median())
    return out


def point_logits(logits: torch.Tensor) -> torch.Tensor:
    """(B, heads, 192) scores whose maps are the bilinear maps (`bilinear_targets`) of the points that
    `logits`' maps name (`map_points`): one sharp spot each, the kind of map a video model trained on the
    demonstrations' own points (`map_labels` "bilinear") read in training. A soft map that hesitates
    between two white blocks, read as it is, gives a plan that goes to neither."""
    return (bilinear_targets(map_points(logits.softmax(-1))) + 1e-9).log()


def map_points(maps: torch.Tensor) -> torch.Tensor:
    """(B, heads, 2) the pixel (column, row) each map (B, heads, 192, summing to 1) points at: the mean of
    the cell centres around its most likely cell, weighted by the map (for a map of `bilinear_targets`,
    exactly the point it was made of)."""
    grid = maps.view(*maps.shape[:2], ROWS, COLS)
    peak = maps.argmax(-1)
    window = torch.zeros_like(grid)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            r, c = (peak // COLS + dy).clamp(0, ROWS - 1), (peak % COLS + dx).clamp(0, COLS - 1)
            window.view(-1, ROWS * COLS).scatter_(1, (r * COLS + c).view(-1, 1), 1.0)
    weights = grid * window
    centre = lambda n: (torch.arange(n, dtype=maps.dtype) + 0.5) * PIXELS_PER_CELL
    total = weights.sum((2, 3))
    col = (weights.sum(2) * centre(COLS)).sum(-1) / total
    row = (weights.sum(3) * centre(ROWS)).sum(-1) / total
    return torch.stack([col, row], -1)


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
