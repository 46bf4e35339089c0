"""What a D_classify row's first frame shows, read off the demonstration's own subgoals: f_phi's auxiliary targets.

f_phi's commonest mistake on paint-block is to paint a block the task does not need: "place white block in
red bowl" when a red block already stands on the table. Whether it does depends on one fact of the image,
which colours are there as blocks, and f_phi learns it only through the one bit a chosen subgoal carries.
These targets state such facts outright, per row, so that f_phi's image encoder is trained on them beside its
choice (`ClassifierConfig.aux_weight`; the targets are used in training only, never at planning time).

They need no simulator state: the rows of a task are its oracle's subgoals in order, and which colours are
still to be painted at a row is which paint subgoals come at or after it.
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np
import torch

from hip_lite.envs.datasets import OracleDataset
from hip_lite.envs.paint_block import COLORS

PAINT_PREFIX = "place white block in "


def paint_block_targets(data: OracleDataset) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, 2 x colours) targets and a mask of which are known, per row: is a block of each colour on the table
    (known for every colour: the task's blocks are its goal's colours, white until painted), and is there a bowl
    of each colour (known for the goal's colours only: a bowl of a goal colour stands exactly where that
    colour starts as a white block; the other bowls are drawn at random from the colours not in the goal)."""
    names = list(COLORS)
    n = len(names)
    targets, mask = np.zeros((len(data), 2 * n), np.float32), np.zeros((len(data), 2 * n), np.float32)
    mask[:, :n] = 1
    rows_of = defaultdict(list)
    for i, task in enumerate(data.task_index):
        rows_of[int(task)].append(i)
    for rows in rows_of.values():
        painted_at = {data.subgoals[i].split()[-2]: i for i in rows if data.subgoals[i].startswith(PAINT_PREFIX)}
        for i in rows:
            for color in (w for w in data.goals[i].replace(",", " ").split() if w in COLORS):
                k = names.index(color)
                targets[i, k] = color not in painted_at or painted_at[color] < i
                targets[i, n + k] = color in painted_at
                mask[i, n + k] = 1
    return torch.from_numpy(targets), torch.from_numpy(mask)


TARGETS = {"paint-block": (paint_block_targets, 2 * len(COLORS))}


def count(env: str) -> int:
    """How many targets a row of `env` has; raises ValueError naming the domains that have targets."""
    if env not in TARGETS:
        raise ValueError(f"no auxiliary scene targets for {env!r}; domains with targets: {', '.join(TARGETS)}")
    return TARGETS[env][1]


def scene_targets(data: OracleDataset) -> tuple[torch.Tensor, torch.Tensor]:
    """The rows' targets and mask, (N, count(env)) each."""
    count(data.config.env)
    return TARGETS[data.config.env][0](data)
