"""object-arrange (paper section 4.1): put the goal's objects in the brown box, dirty ones cleaned first.

Goal: "place red mug, toy car, green cylinder, and teddy bear in brown box". A task draws 7 of the
55 catalogue objects (`object_catalogue.py`): 4 targets named in the goal and 3 distractors the
robot must leave alone. One target is dirty, drawn yellow without texture; it must first be
placed in the blue cleaning box (which cleans it) and only then in the brown box. The goal text
does not say which object is dirty: only the image does.

The paper says tasks "usually have 3~5 subgoals" without saying how the count varies. We let 0-2
of the three clean targets start already in the brown box, so a plan is "place <object> in blue
box" for the dirty target plus "place <object> in brown box" for every target not yet there:
3, 4 or 5 subgoals.

Seen/unseen tasks use disjoint sets of target combinations (the unordered set of the 4 goal
objects): a combination is unseen iff a fixed hash of its sorted names is 0 mod 4, so about a
quarter of all combinations are unseen, while every single category occurs in both splits.
"""
from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass

import numpy as np
from hip_lite.core import scene
from hip_lite.envs.bullet import p

from hip_lite.envs import object_catalogue as cat
from hip_lite.envs.base import Domain, TabletopEnv, Waypoint, check_split, words
from hip_lite.envs.camera import Camera

N_TARGETS, N_DISTRACTORS = 4, 3
MAX_PREPLACED = 2            # clean targets that may start in the brown box
UNSEEN_MODULUS = 4           # a combination is unseen iff its hash is 0 mod this

BROWN = (0.45, 0.28, 0.12, 1.0)
BLUE = (0.15, 0.35, 0.90, 1.0)
DIRTY = (0.98, 0.90, 0.10, 1.0)
# Sizes (m): the calibrated scene (hip_lite.core.scene) makes the objects and boxes 1.25 times larger
# (cat.SCALE); the workspace and the camera stay, but for a little more room for the larger objects.
BROWN_INNER, BLUE_INNER = 0.16 * cat.SCALE, 0.08 * cat.SCALE   # inner side of the square boxes
BOX_FLOOR, BOX_WALL_H, BOX_WALL_T = 0.006, 0.03 * cat.SCALE, 0.008
SLOT = 0.04 * cat.SCALE      # the brown box's four slots sit at (+-SLOT, +-SLOT) from its centre
HOVER_Z = 0.16 + 2 * (cat.MAX_EXTENT - 0.05)   # carry height: an object under the cup clears walls and boxed objects
WORKSPACE = ((0.23, 0.60), (-0.28, 0.28)) if cat.SCALE != 1.0 else ((0.25, 0.58), (-0.27, 0.27))  # larger objects need room
CLEARANCE = 0.015            # free space between any two things on the table at the start
REST_Z, REST_SPEED = 0.008, 0.05   # "resting in a box": bottom this near its floor, slower than this (m/s)

_GOAL_WORDS = ("place", "in", "brown", "box", "and")
_GOAL_RE = re.compile(r"^place (.+) in brown box$")
_SUBGOAL_RE = re.compile(r"^place (.+) in (brown|blue) box$")
_VOCABULARY = sorted({w for name in cat.NAMES for w in name.split()} | set(_GOAL_WORDS))


@dataclass(frozen=True)
class ObjectArrangeTask:
    targets: tuple[str, ...]        # the goal's objects, in goal-text order
    distractors: tuple[str, ...]
    dirty: str                      # the target that starts dirty
    preplaced: tuple[str, ...]      # clean targets that start in the brown box
    layout_seed: int


def split_of_targets(targets) -> str:
    """The split of a target combination (order does not matter)."""
    digest = hashlib.sha256("|".join(sorted(targets)).encode()).digest()
    return "unseen" if int.from_bytes(digest[:8], "big") % UNSEEN_MODULUS == 0 else "seen"



def _unknown_object_error(what: str) -> ValueError:
    return ValueError(f"{what}; valid objects: {', '.join(cat.NAMES)}")


class ObjectArrange(Domain):
    name = "object-arrange"
    num_candidates = 8   # every subgoal a text-only planner can name: 4 targets x {blue, brown} box
    subgoal_words = ("place", "in", "blue", "brown", "box")
    max_subgoals = 8
    carry_z = HOVER_Z

    def sample_task(self, rng: np.random.Generator, split: str) -> ObjectArrangeTask:
        check_split(split)
        while True:  # rejection: about 1 in 4 draws is unseen
            targets = tuple(str(n) for n in rng.choice(cat.NAMES, N_TARGETS, replace=False))
            if split_of_targets(targets) == split:
                break
        return self._complete_task(targets, rng)

    def _complete_task(self, targets: tuple[str, ...], rng: np.random.Generator) -> ObjectArrangeTask:
        """Distractors, the dirty target, the preplaced targets and a layout seed for `targets`."""
        others = [n for n in cat.NAMES if n not in targets]
        distractors = tuple(str(n) for n in rng.choice(others, N_DISTRACTORS, replace=False))
        dirty = str(targets[rng.integers(N_TARGETS)])
        clean = [t for t in targets if t != dirty]
        preplaced = tuple(str(t) for t in rng.choice(clean, rng.integers(MAX_PREPLACED + 1), replace=False))
        return ObjectArrangeTask(targets, distractors, dirty, tuple(t for t in targets if t in preplaced),
                                 int(rng.integers(2**31)))

    def plan_of(self, task: ObjectArrangeTask) -> list[str]:
        plan = []
        for target in task.targets:
            if target == task.dirty:
                plan.append(f"place {target} in blue box")
            if target not in task.preplaced:
                plan.append(f"place {target} in brown box")
        return plan

    def split_of(self, task: ObjectArrangeTask) -> str:
        return split_of_targets(task.targets)

    def goal_text(self, task: ObjectArrangeTask) -> str:
        *first, last = task.targets
        return f"place {', '.join(first)}, and {last} in brown box"

    def parse_goal(self, text: str) -> tuple[str, ...]:
        """Goal text -> the target objects in order. Raises ValueError naming the vocabulary."""
        unknown = [w for w in words(text) if w not in _VOCABULARY]
        if unknown:
            raise _unknown_object_error(f"unknown word(s) {', '.join(map(repr, unknown))} in goal "
                                        f"(other words: {', '.join(_GOAL_WORDS)})")
        match = _GOAL_RE.match(" ".join(text.lower().split()))
        if not match:
            raise ValueError("goal does not follow the object-arrange grammar, e.g. 'place red mug, toy car, "
                             "green cylinder, and teddy bear in brown box'")
        items = [s.strip() for s in re.split(r",\s*and\s+|,|\s+and\s+", match[1])]
        bad = [s for s in items if s not in cat.KINDS]
        if bad:
            raise _unknown_object_error(f"unknown object(s) {', '.join(map(repr, bad))} in goal")
        if len(items) != N_TARGETS or len(set(items)) != N_TARGETS:
            raise ValueError(f"a goal names {N_TARGETS} different objects, got {items}")
        return tuple(items)

    def task_from_goal(self, text: str, seed: int) -> ObjectArrangeTask:
        return self._complete_task(self.parse_goal(text), np.random.default_rng(seed))

    def candidate_subgoals(self, goal_text: str) -> list[str]:
        return [f"place {t} in {box} box" for t in self.parse_goal(goal_text) for box in ("blue", "brown")]

    def parse_subgoal(self, text: str) -> tuple[str, str]:
        """Subgoal text -> (object, "brown" or "blue"); ValueError naming the vocabulary if malformed."""
        match = _SUBGOAL_RE.match(" ".join(text.lower().split()))
        if not match or match[1] not in cat.KINDS:
            raise _unknown_object_error(f"malformed object-arrange subgoal {text!r}; expected "
                                        f"'place <object> in brown box' or 'place <object> in blue box'")
        return match[1], match[2]

    def make_env(self, **kwargs) -> "ObjectArrangeEnv":
        return ObjectArrangeEnv(self, **kwargs)


class ObjectArrangeEnv(TabletopEnv):
    domain: ObjectArrange
    suction_stroke = scene.suction_stroke("object-arrange")

    # --- scene ---------------------------------------------------------------------------------
    def build_scene(self, task: ObjectArrangeTask) -> None:
        rng = np.random.default_rng(task.layout_seed)
        loose = [n for n in (*task.targets, *task.distractors) if n not in task.preplaced]
        brown_xy, blue_xy, object_xy = _sample_layout(rng, [cat.half_extents(n)[:2] for n in loose])
        self.box_xy = {"brown": brown_xy, "blue": blue_xy}
        self.boxes = {color: self._build_box(xy, inner, rgba) for color, xy, inner, rgba in
                      (("brown", brown_xy, BROWN_INNER, BROWN), ("blue", blue_xy, BLUE_INNER, BLUE))}
        slots = rng.permutation(len(self.slots()))[:len(task.preplaced)]
        starts = [(n, (*xy, 0.0)) for n, xy in zip(loose, object_xy)]
        starts += [(n, (*self.slots()[s], BOX_FLOOR)) for n, s in zip(task.preplaced, slots)]
        self.body_of, self.name_of = {}, {}
        self.textures: dict[str, int] = {}
        for name, (x, y, z) in starts:
            body = cat.create_object(self.client, name, (x, y, z + cat.half_extents(name)[2]), float(rng.uniform(-0.5, 0.5)))
            self.body_of[name], self.name_of[body] = body, name
        self.dirty = {task.dirty}
        self.restore_domain_state(frozenset(self.dirty))

    def _build_box(self, xy, inner: float, rgba) -> int:
        t, h = BOX_WALL_T, BOX_WALL_H
        parts = [((inner + 2 * t, inner + 2 * t, BOX_FLOOR), (0, 0, BOX_FLOOR / 2)),
                 ((t, inner + 2 * t, h), (-(inner + t) / 2, 0, h / 2)), ((t, inner + 2 * t, h), ((inner + t) / 2, 0, h / 2)),
                 ((inner, t, h), (0, -(inner + t) / 2, h / 2)), ((inner, t, h), (0, (inner + t) / 2, h / 2))]
        c = self.client
        half = [[s / 2 for s in size] for size, _ in parts]
        cols = p.createCollisionShapeArray([p.GEOM_BOX] * 5, halfExtents=half,
                                           collisionFramePositions=[pos for _, pos in parts], physicsClientId=c)
        vis = p.createVisualShapeArray([p.GEOM_BOX] * 5, halfExtents=half, visualFramePositions=[pos for _, pos in parts],
                                       rgbaColors=[rgba] * 5, physicsClientId=c)
        return p.createMultiBody(0, cols, vis, (*xy, 0), physicsClientId=c)

    def slots(self) -> list[np.ndarray]:
        """The four places for objects in the brown box (the box fits 4 objects of up to 5 x 5 cm)."""
        return [self.box_xy["brown"] + SLOT * np.array([sx, sy]) for sx in (-1, 1) for sy in (-1, 1)]

    def domain_state(self) -> frozenset:
        return frozenset(self.dirty)

    def restore_domain_state(self, state: frozenset) -> None:
        """Which objects are dirty (PyBullet's saveState does not save visual shapes)."""
        self.dirty = set(state)
        for name, body in self.body_of.items():
            if name in self.dirty:
                cat.draw_dirty(self.client, body, DIRTY)
            else:
                cat.draw_clean(self.client, body, name, self.textures)

    def graspable_bodies(self) -> list[int]:
        return list(self.name_of)

    def after_step(self) -> None:
        """Cleaning: a dirty object resting in the blue box becomes clean (its own colours and texture)."""
        for name in [n for n in self.dirty if self.resting_in(n, "blue")]:
            self.dirty.discard(name)
            cat.draw_clean(self.client, self.body_of[name], name, self.textures)

    # --- geometry ------------------------------------------------------------------------------
    def resting_in(self, name: str, box: str) -> bool:
        """Whether object `name` rests in the box: centre inside its inner footprint, bottom on its floor, still, not held."""
        body = self.body_of[name]
        held = self.robot.grasped()
        if held and held[0] == body:
            return False
        inner = BROWN_INNER if box == "brown" else BLUE_INNER
        pos = self.pose(body)
        bottom = pos[2] - cat.half_extents(name)[2]
        speed = np.linalg.norm(p.getBaseVelocity(body, physicsClientId=self.client)[0])
        return bool(np.all(np.abs(pos[:2] - self.box_xy[box]) < inner / 2) and abs(bottom - BOX_FLOOR) < REST_Z
                    and speed < REST_SPEED)

    def _free_slot(self, name: str) -> np.ndarray | None:
        """A brown-box slot no other object's centre is near."""
        others = [self.pose(b)[:2] for n, b in self.body_of.items() if n != name]
        free = [s for s in self.slots() if all(np.linalg.norm(s - q) > SLOT for q in others)]
        return free[0] if free else None

    # --- task logic ----------------------------------------------------------------------------
    def subgoal_done(self, subgoal: str) -> bool:
        """Brown box: the object rests there, clean. Blue box: the object is clean (the box's effect)."""
        name, box = self.domain.parse_subgoal(subgoal)
        if name not in self.body_of:
            return False
        return name not in self.dirty and (box == "blue" or self.resting_in(name, "brown"))

    def success(self) -> float:
        """1.0 iff every target rests clean in the brown box and no distractor is in it."""
        t = self.task
        return float(all(self.subgoal_done(f"place {n} in brown box") for n in t.targets)
                     and not any(self.resting_in(n, "brown") for n in t.distractors))

    def subgoal_waypoints(self, subgoal: str) -> list[Waypoint]:
        name, box = self.domain.parse_subgoal(subgoal)
        target = self._free_slot(name) if box == "brown" else self.box_xy["blue"]
        if name not in self.body_of or target is None:
            raise ValueError(f"subgoal {subgoal!r} cannot be carried out in this scene")
        pick = self.pose(self.body_of[name])
        half_h = cat.half_extents(name)[2]
        place_z = BOX_FLOOR + 2 * half_h   # the object's top when it rests on the box floor
        return [Waypoint((pick[0], pick[1], HOVER_Z), False),
                Waypoint((pick[0], pick[1], pick[2] + half_h + 0.002), True),
                Waypoint((pick[0], pick[1], HOVER_Z), True),
                Waypoint((target[0], target[1], HOVER_Z), True),
                Waypoint((target[0], target[1], place_z + 0.004), False),
                Waypoint((target[0], target[1], HOVER_Z), False)]


def _sample_layout(rng: np.random.Generator, object_halves: list[np.ndarray]):
    """Random non-overlapping positions: the brown box, the blue box, then the loose objects.

    Everything is kept apart as an axis-aligned square: a box by its outer walls, an object by the
    circle its footprint sweeps under any yaw.
    """
    (x0, x1), (y0, y1) = WORKSPACE
    halves = [BROWN_INNER / 2 + BOX_WALL_T, BLUE_INNER / 2 + BOX_WALL_T] + [float(np.linalg.norm(h)) for h in object_halves]
    for _ in range(1000):
        placed: list[tuple[np.ndarray, float]] = []
        for half in halves:
            for _ in range(200):
                xy = np.array([rng.uniform(x0 + half, x1 - half), rng.uniform(y0 + half, y1 - half)])
                if all(np.max(np.abs(xy - q)) > h + half + CLEARANCE for q, h in placed):
                    placed.append((xy, half))
                    break
            else:
                break
        if len(placed) == len(halves):
            return placed[0][0], placed[1][0], [q for q, _ in placed[2:]]
    raise RuntimeError("could not place the object-arrange objects; the workspace is too small")


def catalogue_images(size: tuple[int, int] = (48, 64), dirty: bool = False) -> tuple[np.ndarray, list[str]]:
    """A close-up (H, W, 3) of every catalogue category and its name, e.g. for a figure of the catalogue."""
    camera = Camera(height=size[0], width=size[1], eye=(0.16, 0.0, 0.13), target=(0.0, 0.0, 0.02), fov_deg=30.0)
    client = p.connect(p.DIRECT)
    images, textures = [], {}
    try:
        for name in cat.NAMES:
            p.resetSimulation(physicsClientId=client)
            textures.clear()
            body = cat.create_object(client, name, (0, 0, cat.half_extents(name)[2]), 0.3)
            if dirty:
                cat.draw_dirty(client, body, DIRTY)
            else:
                cat.draw_clean(client, body, name, textures)
            images.append(camera.render(client))
    finally:
        p.disconnect(client)
    return np.stack(images), list(cat.NAMES)
