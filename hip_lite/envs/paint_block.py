"""paint-block (paper section 4.1): paint white blocks in colour bowls, then build in the brown box.

Goal: "in brown box, stack pink block on yellow block and place green block right of them". The parser
also takes the paper's own phrasing (section 3), without "in brown box,": every paint-block build goes in
the one brown box, so the prefix names nothing a goal could change and `goal_text` always writes it.
The first block (A) goes into the middle of the box, the second (B) on / left of / right of A,
the third (C) on B, or left / right of the pair. A block of a final colour may be missing: then a
white block must first be placed in that colour's bowl, which paints it. Tasks have 4-6 subgoals:
"place white block in <colour> bowl" (one per missing colour), then "place <A> block in brown
box", "place <B> block <rel> <A> block" and "place <C> block <rel> <X> block".

Left and right are as seen in the camera image (world -y is image-left; a test checks this).
Seen/unseen tasks use disjoint sets of final-colour combinations.
"""
from __future__ import annotations

import itertools
import re
from dataclasses import dataclass

import numpy as np
from hip_lite.envs.bullet import p

from hip_lite.envs.base import Domain, TabletopEnv, Waypoint, check_split, words
from hip_lite.core import scene

COLORS = {
    "red": (0.86, 0.12, 0.12), "orange": (0.98, 0.55, 0.05), "yellow": (0.98, 0.90, 0.10),
    "green": (0.15, 0.70, 0.20), "cyan": (0.10, 0.85, 0.90), "blue": (0.12, 0.25, 0.90),
    "purple": (0.55, 0.15, 0.75), "pink": (1.00, 0.45, 0.75), "gray": (0.50, 0.50, 0.50),
    "black": (0.05, 0.05, 0.05),
}
WHITE = (1.0, 1.0, 1.0)
BROWN = (0.45, 0.28, 0.12)
RELATIONS = ("on", "left of", "right of")
UNSEEN_FRACTION = 0.25

# Sizes (m). The calibrated scene (hip_lite.core.scene) scales every object, and the tolerances with them; the
# workspace and the camera stay.
SCALE = scene.object_scale("paint-block")
BLOCK = 0.04 * SCALE         # cube edge
BOWL_RADIUS, BOWL_HEIGHT = 0.04 * SCALE, 0.012
SLOT = 0.055 * SCALE         # spacing of block columns in the box
BOX_INNER = (0.075 * SCALE, 5 * SLOT + 0.02 * SCALE)   # (x depth, y length): five columns, A in the middle one
BOX_FLOOR, BOX_WALL_H, BOX_WALL_T = 0.006, 0.025 * SCALE, 0.008
HOVER_Z = 0.21 + (BLOCK - 0.04)   # carry height: clears a three-block stack with a block hanging below
WORKSPACE = ((0.25, 0.58), (-0.27, 0.27))
LEFT = np.array([0.0, -1.0])  # image-left in world xy
TOL_XY, TOL_Z = 0.022 * SCALE, 0.012 * SCALE


@dataclass(frozen=True)
class PaintBlockTask:
    colors: tuple[str, str, str]          # final colours of blocks A, B, C
    relations: tuple[str, str]            # B w.r.t. A, C w.r.t. the pair
    needs_paint: tuple[bool, bool, bool]  # which final colours start as a white block
    layout_seed: int


def _color_triples_by_split() -> dict[str, frozenset]:
    """Unordered colour triples, partitioned once and for all by a fixed permutation."""
    triples = [frozenset(t) for t in itertools.combinations(sorted(COLORS), 3)]
    order = np.random.default_rng(20230601).permutation(len(triples))
    n_unseen = int(round(UNSEEN_FRACTION * len(triples)))
    unseen = frozenset(triples[i] for i in order[:n_unseen])
    return {"unseen": unseen, "seen": frozenset(triples) - unseen}


COLOR_SPLITS = _color_triples_by_split()
_GOAL_WORDS = ("in", "brown", "box", "stack", "place", "block", "on", "left", "right", "of", "and", "them")
_GOAL_RE = re.compile(r"^(?:in brown box )?(stack|place) (\w+) block (on|left of|right of) (\w+) block "
                      r"and place (\w+) block (on|left of|right of) them$")
_SUBGOAL_RE = re.compile(r"^place (\w+) block (in|on|left of|right of) (\w+) (block|bowl|box)$")



class PaintBlock(Domain):
    name = "paint-block"
    num_candidates = 6
    subgoal_words = ("place", "white", "block", "in", "on", "left", "right", "of", "bowl", "brown", "box")
    max_subgoals = 9
    carry_z = HOVER_Z

    def sample_task(self, rng: np.random.Generator, split: str) -> PaintBlockTask:
        check_split(split)
        triples = sorted(sorted(t) for t in COLOR_SPLITS[split])
        colors = tuple(str(c) for c in rng.permutation(triples[rng.integers(len(triples))]))
        relations = (RELATIONS[rng.integers(3)], RELATIONS[rng.integers(3)])
        return PaintBlockTask(colors, relations, _sample_needs_paint(rng), int(rng.integers(2**31)))

    def plan_of(self, task: PaintBlockTask) -> list[str]:
        paint = [f"place white block in {c} bowl" for c, need in zip(task.colors, task.needs_paint) if need]
        return paint + placement_subgoals(task.colors, task.relations)

    def split_of(self, task: PaintBlockTask) -> str:
        return "unseen" if frozenset(task.colors) in COLOR_SPLITS["unseen"] else "seen"

    def goal_text(self, task: PaintBlockTask) -> str:
        a, b, c = task.colors
        r1, r2 = task.relations
        first = f"stack {b} block on {a} block" if r1 == "on" else f"place {b} block {r1} {a} block"
        return f"in brown box, {first} and place {c} block {r2} them"

    def parse_goal(self, text: str) -> tuple[tuple[str, str, str], tuple[str, str]]:
        """Goal text -> (colours A, B, C; relations). Raises ValueError naming the vocabulary. "in brown box," is
        optional (the paper's example goal leaves it out): the build goes in the brown box either way."""
        unknown = [w for w in words(text) if w not in _GOAL_WORDS and w not in COLORS]
        if unknown:
            raise ValueError(f"unknown word(s) {', '.join(map(repr, unknown))} in goal; valid colours: "
                             f"{', '.join(COLORS)}; valid relations: {', '.join(RELATIONS)}; other words: "
                             f"{', '.join(_GOAL_WORDS)}")
        match = _GOAL_RE.match(" ".join(words(text)))
        if not match or (match[1] == "stack") != (match[3] == "on"):
            raise ValueError("goal does not follow the paint-block grammar, e.g. '[in brown box,] stack pink "
                             "block on yellow block and place green block right of them' ('stack' goes "
                             "with 'on', 'place' with 'left of'/'right of'; the build goes in the brown box "
                             "with or without the prefix)")
        colors = (match[4], match[2], match[5])
        if len(set(colors)) < 3 or any(col not in COLORS for col in colors):
            raise ValueError(f"a goal names three different colours from: {', '.join(COLORS)}")
        return colors, (match[3], match[6])

    def task_from_goal(self, text: str, seed: int) -> PaintBlockTask:
        colors, relations = self.parse_goal(text)
        rng = np.random.default_rng(seed)
        return PaintBlockTask(colors, relations, _sample_needs_paint(rng), int(rng.integers(2**31)))

    def candidate_subgoals(self, goal_text: str) -> list[str]:
        colors, relations = self.parse_goal(goal_text)
        return [f"place white block in {c} bowl" for c in colors] + placement_subgoals(colors, relations)

    def parse_subgoal(self, text: str) -> tuple[str, str, str, str]:
        """Subgoal text -> (block colour, relation, reference, reference kind); ValueError if malformed."""
        match = _SUBGOAL_RE.match(" ".join(words(text)))
        if not match:
            raise ValueError(f"malformed paint-block subgoal {text!r}; expected 'place <colour> block "
                             f"in/on/left of/right of <colour> block|bowl' or '... in brown box'")
        color, rel, ref, kind = match.groups()
        valid = {"bowl": color == "white" and rel == "in" and ref in COLORS,
                 "box": color in COLORS and rel == "in" and ref == "brown",
                 "block": color in COLORS and rel != "in" and ref in COLORS and ref != color}[kind]
        if not valid:
            raise ValueError(f"malformed paint-block subgoal {text!r}: 'place white block in <colour> bowl', "
                             f"'place <colour> block in brown box' or 'place <colour> block on/left of/right of "
                             f"<other colour> block'; colours: {', '.join(COLORS)}")
        return color, rel, ref, kind

    def make_env(self, **kwargs) -> "PaintBlockEnv":
        return PaintBlockEnv(self, **kwargs)


def placement_subgoals(colors, relations) -> list[str]:
    """The three build subgoals: A in the box, B relative to A, C relative to the pair."""
    a, b, c = colors
    r1, r2 = relations
    if r2 == "on":
        c_ref = b
    elif r1 == "on":
        c_ref = a                      # beside a stack means beside its base column
    else:                              # beside a row: the end of the row on that side
        c_ref = b if r1 == r2 else a
    return [f"place {a} block in brown box", f"place {b} block {r1} {a} block", f"place {c} block {r2} {c_ref} block"]


class PaintBlockEnv(TabletopEnv):
    domain: PaintBlock
    suction_stroke = scene.suction_stroke("paint-block")

    # --- scene ---------------------------------------------------------------------------------
    def build_scene(self, task: PaintBlockTask) -> None:
        rng = np.random.default_rng(task.layout_seed)
        box_xy, bowl_xy, block_xy = _sample_layout(rng)
        self.box_xy = box_xy
        self._build_box(box_xy)
        missing = [c for c, need in zip(task.colors, task.needs_paint) if need]
        others = [c for c in COLORS if c not in task.colors]
        bowl_colors = missing + [str(c) for c in rng.choice(others, 3 - len(missing), replace=False)]
        self.bowls = {}
        for color, xy in zip(bowl_colors, bowl_xy):
            self.bowls[self._add_bowl(xy, color)] = color
        self.block_color = {}
        for color, need, xy in zip(task.colors, task.needs_paint, block_xy):
            shown = "white" if need else color
            body = self.add_box((BLOCK,) * 3, (*xy, BLOCK / 2), (*_rgb(shown), 1.0),
                                yaw=float(rng.uniform(-0.4, 0.4)))
            self.block_color[body] = shown

    def _add_bowl(self, xy, color: str) -> int:
        """A coloured ring around a pale centre: an empty bowl looks different from a painted block in it."""
        c = self.client
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=BOWL_RADIUS, height=BOWL_HEIGHT, physicsClientId=c)
        vis = p.createVisualShapeArray([p.GEOM_CYLINDER] * 2, radii=[BOWL_RADIUS, 0.6 * BOWL_RADIUS],
                                       lengths=[BOWL_HEIGHT, BOWL_HEIGHT + 0.001],
                                       visualFramePositions=[(0, 0, 0), (0, 0, 0.0005)],
                                       rgbaColors=[(*COLORS[color], 1.0), (0.88, 0.88, 0.85, 1.0)], physicsClientId=c)
        return p.createMultiBody(0, col, vis, (*xy, BOWL_HEIGHT / 2), physicsClientId=c)

    def _build_box(self, xy) -> None:
        (dx, dy), t, h = BOX_INNER, BOX_WALL_T, BOX_WALL_H
        parts = [((dx + 2 * t, dy + 2 * t, BOX_FLOOR), (0, 0, BOX_FLOOR / 2)),
                 ((t, dy + 2 * t, h), (-(dx + t) / 2, 0, h / 2)), ((t, dy + 2 * t, h), ((dx + t) / 2, 0, h / 2)),
                 ((dx, t, h), (0, -(dy + t) / 2, h / 2)), ((dx, t, h), (0, (dy + t) / 2, h / 2))]
        c = self.client
        cols = p.createCollisionShapeArray([p.GEOM_BOX] * 5, halfExtents=[[s / 2 for s in size] for size, _ in parts],
                                           collisionFramePositions=[pos for _, pos in parts], physicsClientId=c)
        vis = p.createVisualShapeArray([p.GEOM_BOX] * 5, halfExtents=[[s / 2 for s in size] for size, _ in parts],
                                       visualFramePositions=[pos for _, pos in parts],
                                       rgbaColors=[(*BROWN, 1.0)] * 5, physicsClientId=c)
        self.box = p.createMultiBody(0, cols, vis, (*xy, 0), physicsClientId=c)

    def domain_state(self) -> dict:
        return dict(self.block_color)

    def restore_domain_state(self, state: dict) -> None:
        self.block_color = dict(state)
        for body, color in state.items():
            self.set_color(body, (*_rgb(color), 1.0))

    def graspable_bodies(self) -> list[int]:
        return list(self.block_color)

    def after_step(self) -> None:
        """Painting: a white block resting in a bowl takes the bowl's colour."""
        held = self.robot.grasped()
        for body, color in self.block_color.items():
            if color != "white" or (held and held[0] == body):
                continue
            pos = self.pose(body)
            for bowl, bowl_color in self.bowls.items():
                if np.linalg.norm(pos[:2] - self.pose(bowl)[:2]) < BOWL_RADIUS and pos[2] < BOWL_HEIGHT + BLOCK:
                    self.block_color[body] = bowl_color
                    self.set_color(body, (*COLORS[bowl_color], 1.0))

    # --- geometry ------------------------------------------------------------------------------
    def blocks_of(self, color: str) -> list[int]:
        """Bodies of the blocks that currently have `color`."""
        return [b for b, c in self.block_color.items() if c == color]

    def resting_blocks(self, color: str) -> list[np.ndarray]:
        """Positions of the blocks of `color` that the cup is not holding."""
        held = self.robot.grasped()
        return [self.pose(b) for b in self.blocks_of(color) if not (held and held[0] == b)]

    def in_box(self, pos: np.ndarray) -> bool:
        """Whether a block centre lies inside the brown box."""
        half = np.array(BOX_INNER) / 2
        return bool(np.all(np.abs(pos[:2] - self.box_xy) < half) and pos[2] < BOX_WALL_H + 3 * BLOCK)

    def relation_holds(self, pos: np.ndarray, rel: str, ref: np.ndarray) -> bool:
        """Whether a block at `pos` is `rel` the block at `ref` (left/right: same level, next column)."""
        d = pos - ref
        if rel == "on":
            return bool(np.linalg.norm(d[:2]) < TOL_XY and abs(d[2] - BLOCK) < TOL_Z)
        side = LEFT if rel == "left of" else -LEFT
        along = float(d[:2] @ side)
        across = float(np.linalg.norm(d[:2] - along * side))
        return abs(along - SLOT) < TOL_XY and across < TOL_XY and abs(pos[2] - (BOX_FLOOR + BLOCK / 2)) < TOL_Z

    def _placement_target(self, rel: str, ref: str) -> np.ndarray | None:
        """Where the centre of the carried block must end up."""
        if ref == "brown":
            return np.array([*self.box_xy, BOX_FLOOR + BLOCK / 2])
        if rel == "in":
            bowls = [b for b, c in self.bowls.items() if c == ref]
            return np.array([*self.pose(bowls[0])[:2], BOWL_HEIGHT + BLOCK / 2]) if bowls else None
        refs = self.resting_blocks(ref)
        if not refs:
            return None
        ref_pos = refs[0]
        if rel == "on":
            return ref_pos + np.array([0, 0, BLOCK])
        side = LEFT if rel == "left of" else -LEFT
        return np.array([*(ref_pos[:2] + SLOT * side), BOX_FLOOR + BLOCK / 2])

    # --- task logic ----------------------------------------------------------------------------
    def subgoal_done(self, subgoal: str) -> bool:
        color, rel, ref, kind = self.domain.parse_subgoal(subgoal)
        if kind == "bowl":
            return bool(self.blocks_of(ref))
        blocks = self.resting_blocks(color)
        if kind == "box":
            return any(self.in_box(pos) and np.linalg.norm(pos[:2] - self.box_xy) < TOL_XY for pos in blocks)
        return any(self.in_box(pos) and self.relation_holds(pos, rel, ref_pos)
                   for pos in blocks for ref_pos in self.resting_blocks(ref))

    def success(self) -> float:
        t = self.task
        return float(all(self.subgoal_done(w) for w in placement_subgoals(t.colors, t.relations)))

    def subgoal_waypoints(self, subgoal: str) -> list[Waypoint]:
        color, rel, ref, kind = self.domain.parse_subgoal(subgoal)
        target = self._placement_target(rel, ref)
        candidates = self.blocks_of(color)
        if target is None or not candidates:
            raise ValueError(f"subgoal {subgoal!r} cannot be carried out in this scene")
        body = min(candidates, key=lambda b: np.linalg.norm(self.pose(b)[:2] - target[:2]))
        pick = self.pose(body)
        top = BLOCK / 2
        return [Waypoint((pick[0], pick[1], HOVER_Z), False),
                Waypoint((pick[0], pick[1], pick[2] + top + 0.002), True),
                Waypoint((pick[0], pick[1], HOVER_Z), True),
                Waypoint((target[0], target[1], HOVER_Z), True),
                Waypoint((target[0], target[1], target[2] + top + 0.004), False),
                Waypoint((target[0], target[1], HOVER_Z), False)]


def _sample_needs_paint(rng: np.random.Generator) -> tuple[bool, bool, bool]:
    """Each final colour is missing (a white block + bowl instead) with probability 1/2, at least one."""
    needs = (False,) * 3
    while not any(needs):
        needs = tuple(bool(b) for b in rng.random(3) < 0.5)
    return needs


def _rgb(color: str) -> tuple:
    return WHITE if color == "white" else COLORS[color]


def _sample_layout(rng: np.random.Generator):
    """Random non-overlapping positions: the box, three bowls and three blocks."""
    (x0, x1), (y0, y1) = WORKSPACE
    half_box = np.array(BOX_INNER) / 2 + BOX_WALL_T
    for _ in range(1000):
        box = np.array([rng.uniform(x0 + half_box[0], x1 - half_box[0]),
                        rng.uniform(y0 + half_box[1], y1 - half_box[1])])
        placed: list[tuple[np.ndarray, float]] = []
        ok = True
        for radius in [BOWL_RADIUS] * 3 + [BLOCK * 0.71] * 3:
            for _ in range(200):
                xy = np.array([rng.uniform(x0 + radius, x1 - radius), rng.uniform(y0 + radius, y1 - radius)])
                clear_box = np.any(np.abs(xy - box) > half_box + radius + 0.015)
                if clear_box and all(np.linalg.norm(xy - q) > r + radius + 0.02 for q, r in placed):
                    placed.append((xy, radius))
                    break
            else:
                ok = False
                break
        if ok:
            return box, [q for q, _ in placed[:3]], [q for q, _ in placed[3:]]
    raise RuntimeError("could not place the paint-block objects; the workspace is too small")
