"""What a D_classify row's first frame shows, read off the demonstration's own subgoals: f_phi's auxiliary targets.

f_phi's commonest mistake on paint-block is to paint a block the task does not need: "place white block in
red bowl" when a red block already stands on the table. Whether it does depends on one fact of the image,
which colours are there as blocks, and f_phi learns it only through the one bit a chosen subgoal carries.
These targets state such facts outright, so that f_phi's image features are trained on them beside its
choice (`ClassifierConfig.aux_weight`; the targets are used in training only, never at planning time).
Paint-block's are facts of the row's scene (`per="row"`, read from the pooled image features of the mlp
readout); object-arrange's are facts of each candidate's object (`per="candidate"`, read from the decoder's
query of that candidate): is it in the brown box already, and is it still dirty.

They need no simulator state: the rows of a task are its oracle's subgoals in order, and what a subgoal
changes has happened at every later row and not at its own or earlier ones.
"""
from __future__ import annotations

from collections import defaultdict
from typing import Callable, NamedTuple

import numpy as np
import torch

from hip_lite.envs import get_domain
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
    for rows in _rows_of_tasks(data):
        painted_at = {data.subgoals[i].split()[-2]: i for i in rows if data.subgoals[i].startswith(PAINT_PREFIX)}
        for i in rows:
            for color in (w for w in data.goals[i].replace(",", " ").split() if w in COLORS):
                k = names.index(color)
                targets[i, k] = color not in painted_at or painted_at[color] < i
                targets[i, n + k] = color in painted_at
                mask[i, n + k] = 1
    return torch.from_numpy(targets), torch.from_numpy(mask)


def object_arrange_targets(data: OracleDataset) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, M, 2) targets and their mask, per row and candidate "place X in <box>": is X resting in the brown box
    already (a target the task preplaced there, or one whose brown subgoal came earlier), and is X still dirty
    (its blue subgoal comes at or after this row). Known where X is one of the goal's objects."""
    domain = get_domain("object-arrange")
    M = max(len(c) for c in data.candidates)
    targets, mask = np.zeros((len(data), M, 2), np.float32), np.zeros((len(data), M, 2), np.float32)
    for rows in _rows_of_tasks(data):
        done = {"brown": {}, "blue": {}}   # box -> {object: the row of its subgoal}
        for i in rows:
            name, box = domain.parse_subgoal(data.subgoals[i])
            done[box][name] = i
        goal_objects = set(domain.parse_goal(data.goals[rows[0]]))
        for i in rows:
            for j, candidate in enumerate(data.candidates[i]):
                name = domain.parse_subgoal(candidate)[0]
                if name in goal_objects:
                    targets[i, j] = (done["brown"].get(name, -1) < i, done["blue"].get(name, -1) >= i)
                    mask[i, j] = 1
    return torch.from_numpy(targets), torch.from_numpy(mask)


def _rows_of_tasks(data: OracleDataset) -> list[list[int]]:
    """The row indices of each task, in order."""
    rows_of = defaultdict(list)
    for i, task in enumerate(data.task_index):
        rows_of[int(task)].append(i)
    return list(rows_of.values())


class Targets(NamedTuple):
    read: Callable[[OracleDataset], tuple[torch.Tensor, torch.Tensor]]
    names: tuple[str, ...]   # what each target says, per row (`per="row"`) or per candidate
    per: str                 # "row": facts of the scene; "candidate": facts of each candidate's object


TARGETS = {"paint-block": Targets(paint_block_targets, tuple(f"{c} block on the table" for c in COLORS)
                                  + tuple(f"{c} bowl" for c in COLORS), "row"),
           "object-arrange": Targets(object_arrange_targets, ("in the brown box", "still dirty"), "candidate")}


def targets_of(env: str) -> Targets:
    """The targets of `env`; raises ValueError naming the domains that have targets."""
    if env not in TARGETS:
        raise ValueError(f"no auxiliary scene targets for {env!r}; domains with targets: {', '.join(TARGETS)}")
    return TARGETS[env]


def count(env: str) -> int:
    """How many targets a row (or a candidate) of `env` has."""
    return len(targets_of(env).names)


def scene_targets(data: OracleDataset) -> tuple[torch.Tensor, torch.Tensor]:
    """The rows' targets and mask: (N, count(env)) each, or (N, M, count(env)) where they are per candidate."""
    return targets_of(data.config.env).read(data)
