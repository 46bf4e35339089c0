"""kitchen-tasks (paper section 4.1): do 4 of 7 kitchen subtasks; one may already be done.

Goal: "open microwave, move kettle, turn on light, and open left drawer". The kitchen
(`kitchen_parts.py`) is a low cabinet with a left and a right drawer (prismatic), a top and a
bottom knob (revolute; "top" is the back row, higher in the image, as the burners of the Franka
kitchen), a light switch (a prismatic slider; the lamp lights up once it passes a threshold), a
microwave with a hinged door (3 instances) and a kettle on its spot (4 instances). Counter, floor
and drawer fronts each wear one of 3 textures; the microwave and the kettle start at random poses.

A task picks 4 of the 7 subtasks in a random order. With probability 0.5 one of them starts done
(the joint is set open at build time, or the kettle starts off its spot) and is left out of the
plan: plans have 3 or 4 subgoals, each subgoal text being the subtask's name. The metric is the
subtask completion rate: `success()` is the fraction of the task's 4 subtasks done (the one that
started done counts). The other 3 mechanisms are distractors the robot leaves alone.

The oracle operates everything through the joints: the cup grips a handle, the tip follows the
joint's own path (a straight pull for drawers and the switch, an arc of waypoints about the hinge
for the door and the knobs) and lets go; physics moves the joint. See `kitchen_parts.py` for why
rotary handles sit on passive pivots.

Seen/unseen tasks use disjoint sets of subtask combinations (the unordered 4 of 7): a fixed
permutation of the 35 combinations makes 9 of them unseen; every subtask occurs in both splits.
Instances and textures are drawn independently in both splits.
"""
from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass

import numpy as np
from hip_lite.envs.bullet import p

from hip_lite.envs import kitchen_parts as parts
from hip_lite.envs.base import Domain, TabletopEnv, Waypoint, check_split
from hip_lite.envs.camera import Camera

SUBTASKS = ("open microwave", "move kettle", "turn on light", "turn bottom knob", "turn top knob",
            "open left drawer", "open right drawer")
N_SUBTASKS = 4
P_COMPLETED = 0.5
N_UNSEEN = 9                 # of the C(7, 4) = 35 subtask combinations

# (oracle's final joint value, "done" beyond this): drawers/switch in m, door/knobs in rad
JOINT_GOALS = {"drawer": (0.085, 0.06), "door": (1.35, 1.0), "knob": (math.pi / 2, 1.2), "switch": (0.04, 0.025)}
ARC_STEP = 0.4               # rad between the waypoints of an arc
TIP_GAP = 0.002              # the cup stops this far above the surface it grips
APPROACH = 0.05              # height above a handle from which the cup comes straight down
HOVER_Z = 0.20               # kettle carry height: a 9 cm kettle under the cup clears the kitchen
MICROWAVE_X, MICROWAVE_Y, MICROWAVE_YAW = (0.295, 0.315), (0.11, 0.16), 0.2
KETTLE_X, KETTLE_Y, KETTLE_YAW = (0.535, 0.555), (-0.19, 0.19), 0.4   # a band clear of open doors and drawers
KETTLE_SHIFT = 0.14          # the oracle moves the kettle this far along y, towards the middle
KETTLE_MOVED = 0.08          # "moved": its centre is this far from the spot, and it rests on the table
SPOT_RADIUS, SPOT_COLOR = 0.04, (0.25, 0.25, 0.27, 1.0)

_GOAL_WORDS = ("and",)
_VOCABULARY = sorted({w for s in SUBTASKS for w in s.split()} | set(_GOAL_WORDS))


@dataclass(frozen=True)
class KitchenTask:
    subtasks: tuple[str, ...]        # the goal's 4 subtasks, in goal-text order
    completed: str | None            # the one that starts done (not in the plan), if any
    microwave: int                   # index into kitchen_parts.MICROWAVES
    kettle: int                      # index into kitchen_parts.KETTLES
    textures: tuple[int, int, int]   # counter, floor and drawer texture indices
    layout_seed: int


def _combinations_by_split() -> dict[str, tuple[frozenset, ...]]:
    combos = [frozenset(c) for c in itertools.combinations(SUBTASKS, N_SUBTASKS)]
    order = np.random.default_rng(20230602).permutation(len(combos))
    unseen = tuple(combos[i] for i in sorted(order[:N_UNSEEN]))
    return {"unseen": unseen, "seen": tuple(c for c in combos if c not in unseen)}


SUBTASK_SPLITS = _combinations_by_split()


def split_of_subtasks(subtasks) -> str:
    """The split of a subtask combination (order does not matter)."""
    return "unseen" if frozenset(subtasks) in SUBTASK_SPLITS["unseen"] else "seen"


def _vocabulary_error(what: str) -> ValueError:
    return ValueError(f"{what}; valid subtasks: {', '.join(SUBTASKS)} (other words: {', '.join(_GOAL_WORDS)})")


class KitchenTasks(Domain):
    name = "kitchen-tasks"
    num_candidates = 4
    max_subgoals = 6
    carry_z = HOVER_Z
    starts_partly_done = True      # a subtask that starts done counts (P_COMPLETED)

    def sample_task(self, rng: np.random.Generator, split: str) -> KitchenTask:
        check_split(split)
        combos = SUBTASK_SPLITS[split]
        combo = sorted(combos[rng.integers(len(combos))], key=SUBTASKS.index)
        return self._complete_task(tuple(str(s) for s in rng.permutation(combo)), rng)

    def _complete_task(self, subtasks: tuple[str, ...], rng: np.random.Generator) -> KitchenTask:
        """The already-done subtask, instances, textures and a layout seed for `subtasks`."""
        completed = str(subtasks[rng.integers(N_SUBTASKS)]) if rng.random() < P_COMPLETED else None
        return KitchenTask(subtasks, completed, int(rng.integers(len(parts.MICROWAVES))),
                           int(rng.integers(len(parts.KETTLES))), tuple(int(i) for i in rng.integers(3, size=3)),
                           int(rng.integers(2**31)))

    def plan_of(self, task: KitchenTask) -> list[str]:
        return [s for s in task.subtasks if s != task.completed]

    def split_of(self, task: KitchenTask) -> str:
        return split_of_subtasks(task.subtasks)

    def goal_text(self, task: KitchenTask) -> str:
        *first, last = task.subtasks
        return f"{', '.join(first)}, and {last}"

    def parse_goal(self, text: str) -> tuple[str, ...]:
        """Goal text -> the 4 subtasks in order. Raises ValueError naming the vocabulary."""
        words = text.lower().replace(",", " ").split()
        unknown = [w for w in words if w not in _VOCABULARY]
        if unknown:
            raise _vocabulary_error(f"unknown word(s) {', '.join(map(repr, unknown))} in goal")
        items = [s.strip() for s in re.split(r",\s*and\s+|,|\s+and\s+", " ".join(text.lower().split()))]
        bad = [s for s in items if s not in SUBTASKS]
        if bad:
            raise _vocabulary_error(f"unknown subtask(s) {', '.join(map(repr, bad))} in goal, e.g. 'open microwave, "
                                    f"move kettle, turn on light, and open left drawer'")
        if len(items) != N_SUBTASKS or len(set(items)) != N_SUBTASKS:
            raise ValueError(f"a goal names {N_SUBTASKS} different subtasks, got {items}")
        return tuple(items)

    def task_from_goal(self, text: str, seed: int) -> KitchenTask:
        return self._complete_task(self.parse_goal(text), np.random.default_rng(seed))

    def candidate_subgoals(self, goal_text: str) -> list[str]:
        """The goal's 4 subtasks (M = 4): a text-only planner cannot tell which one is already done."""
        return list(self.parse_goal(goal_text))

    def parse_subgoal(self, text: str) -> str:
        """Subgoal text -> the subtask; ValueError naming the vocabulary if it is not one."""
        subtask = " ".join(text.lower().split())
        if subtask not in SUBTASKS:
            raise _vocabulary_error(f"malformed kitchen-tasks subgoal {text!r}")
        return subtask

    def make_env(self, **kwargs) -> "KitchenEnv":
        return KitchenEnv(self, **kwargs)


@dataclass(frozen=True)
class Mechanism:
    """A joint the robot operates: which link it drives, which link the cup grips and where."""
    body: int
    joint: int                       # the driven joint (its link's index)
    handle: int                      # the link the cup grips
    grip: tuple                      # the gripped surface point in the handle link's frame
    kind: str                        # key of JOINT_GOALS


class KitchenEnv(TabletopEnv):
    domain: KitchenTasks

    # --- scene ---------------------------------------------------------------------------------
    def build_scene(self, task: KitchenTask) -> None:
        rng = np.random.default_rng(task.layout_seed)
        self._build_furniture(task, rng)
        self._place_kettle(task, rng)
        self.mechanisms = self._mechanisms()
        if task.completed in self.mechanisms:  # set up as done; during execution only the cup moves joints
            m = self.mechanisms[task.completed]
            p.resetJointState(m.body, m.joint, JOINT_GOALS[m.kind][0], physicsClientId=self.client)
        self.restore_domain_state(self._switch_on())

    def _build_furniture(self, task: KitchenTask, rng: np.random.Generator) -> None:
        """The textured floor and cabinet, and the microwave at a random pose."""
        c = self.client
        counter, floor, drawer = task.textures
        parts.apply_texture(c, self.table, -1, "floor", floor)
        casing, origin, links = parts.cabinet_links()
        self.cabinet = parts.build(c, casing, origin, 0.0, links)
        parts.apply_texture(c, self.cabinet.body, self.cabinet.links["casing"], "counter", counter)
        for side in ("left", "right"):
            parts.apply_texture(c, self.cabinet.body, self.cabinet.links[f"{side} drawer"], "drawer", drawer)
        casing, door = parts.microwave_links(parts.MICROWAVES[task.microwave])
        xy = (rng.uniform(*MICROWAVE_X), rng.uniform(*MICROWAVE_Y))
        self.microwave = parts.build(c, casing, (*xy, 0.0), rng.uniform(-MICROWAVE_YAW, MICROWAVE_YAW), door)

    def _place_kettle(self, task: KitchenTask, rng: np.random.Generator) -> None:
        """The kettle's spot (a dark disc), the place the oracle moves it to, and the kettle."""
        c = self.client
        self.spot = np.array([rng.uniform(*KETTLE_X), rng.uniform(*KETTLE_Y)])
        self.kettle_target = self.spot - np.array([0.0, KETTLE_SHIFT if self.spot[1] >= 0 else -KETTLE_SHIFT])
        disc = p.createVisualShape(p.GEOM_CYLINDER, radius=SPOT_RADIUS, length=0.002, rgbaColor=SPOT_COLOR,
                                   physicsClientId=c)
        p.createMultiBody(0, -1, disc, (*self.spot, 0.001), physicsClientId=c)   # drawn only: the kettle stands on the table
        start = self.kettle_target if task.completed == "move kettle" else self.spot
        yaw = rng.uniform(-KETTLE_YAW, KETTLE_YAW) + math.pi * rng.integers(2)   # spout to +y or -y
        self.kettle_kind = parts.KETTLES[task.kettle]
        self.kettle = parts.build_kettle(c, self.kettle_kind, start, yaw)

    def _mechanisms(self) -> dict[str, Mechanism]:
        cab, links = self.cabinet.body, self.cabinet.links
        out = {f"open {side} drawer": Mechanism(cab, links[f"{side} drawer"], links[f"{side} handle"],
                                                parts.DRAWER_GRIP, "drawer")
               for side in ("left", "right")}
        out.update({f"turn {row} knob": Mechanism(cab, links[f"{row} knob"], links[f"{row} knob pad"],
                                                  (0, 0, parts.PAD_H), "knob") for row in ("bottom", "top")})
        out["turn on light"] = Mechanism(cab, links["switch"], links["switch"], (0, 0, parts.SWITCH_SIZE), "switch")
        mw = self.microwave.links
        out["open microwave"] = Mechanism(self.microwave.body, mw["door"], mw["door pad"], (0, 0, parts.PAD_H), "door")
        return out

    def joint_value(self, subtask: str) -> float:
        """The position of the joint a mechanism subtask is about (m or rad)."""
        m = self.mechanisms[subtask]
        return p.getJointState(m.body, m.joint, physicsClientId=self.client)[0]

    def _switch_on(self) -> bool:
        return self.joint_value("turn on light") > JOINT_GOALS["switch"][1]

    def domain_state(self) -> bool:
        return self.lamp_on

    def restore_domain_state(self, state: bool) -> None:
        """Whether the lamp is lit (PyBullet's saveState does not save visual colours)."""
        self.lamp_on = bool(state)
        p.changeVisualShape(self.cabinet.body, self.cabinet.links["lamp shade"],
                            rgbaColor=parts.LAMP_ON if self.lamp_on else parts.LAMP_OFF, physicsClientId=self.client)

    def after_step(self) -> None:
        """The lamp follows the switch."""
        if self._switch_on() != self.lamp_on:
            self.restore_domain_state(self._switch_on())

    def graspable_bodies(self) -> list[int]:
        return [self.kettle, self.cabinet.body, self.microwave.body]

    # --- task logic ----------------------------------------------------------------------------
    def kettle_moved(self) -> bool:
        """The kettle rests on the table, not held, its centre KETTLE_MOVED or more from its spot."""
        held = self.robot.grasped()
        pos = self.pose(self.kettle)
        return bool((not held or held[0] != self.kettle) and pos[2] < 0.01
                    and np.linalg.norm(pos[:2] - self.spot) > KETTLE_MOVED)

    def subgoal_done(self, subgoal: str) -> bool:
        subtask = self.domain.parse_subgoal(subgoal)
        if subtask == "move kettle":
            return self.kettle_moved()
        if subtask == "turn on light":
            return self.lamp_on
        return self.joint_value(subtask) > JOINT_GOALS[self.mechanisms[subtask].kind][1]

    def success(self) -> float:
        """Subtask completion rate: the fraction of the task's 4 subtasks that hold."""
        return float(np.mean([self.subgoal_done(s) for s in self.task.subtasks]))

    def subgoal_waypoints(self, subgoal: str) -> list[Waypoint]:
        subtask = self.domain.parse_subgoal(subgoal)
        if subtask == "move kettle":
            return self._kettle_waypoints()
        path = self._handle_path(self.mechanisms[subtask])
        lift = np.array([0.0, 0.0, APPROACH])
        return ([Waypoint(tuple(path[0] + lift), False), Waypoint(tuple(path[0]), True)]
                + [Waypoint(tuple(q), True) for q in path[1:-1]]
                + [Waypoint(tuple(path[-1]), False), Waypoint(tuple(path[-1] + lift), False)])

    def _handle_path(self, m: Mechanism) -> list[np.ndarray]:
        """Tip positions from gripping the handle now to the joint at its goal: the joint's own path."""
        c = self.client
        q0, goal = p.getJointState(m.body, m.joint, physicsClientId=c)[0], JOINT_GOALS[m.kind][0]
        joint_pos, joint_orn = p.getLinkState(m.body, m.joint, physicsClientId=c)[4:6]
        handle_pos, handle_orn = p.getLinkState(m.body, m.handle, physicsClientId=c)[4:6]
        grip = np.array(p.multiplyTransforms(handle_pos, handle_orn, m.grip, (0, 0, 0, 1))[0]) + [0, 0, TIP_GAP]
        info = p.getJointInfo(m.body, m.joint, physicsClientId=c)
        axis = np.array(p.getMatrixFromQuaternion(joint_orn)).reshape(3, 3) @ info[13]   # joint axis, world frame
        if info[2] == p.JOINT_PRISMATIC:
            return [grip, grip + axis * (goal - q0)]
        n = max(1, math.ceil(abs(goal - q0) / ARC_STEP))
        return [np.asarray(joint_pos) + _rotation(axis, (goal - q0) * k / n) @ (grip - joint_pos) for k in range(n + 1)]

    def _kettle_waypoints(self) -> list[Waypoint]:
        pick, (tx, ty) = self.pose(self.kettle), self.kettle_target
        top = pick[2] + self.kettle_kind.lid
        return [Waypoint((pick[0], pick[1], HOVER_Z), False), Waypoint((pick[0], pick[1], top + TIP_GAP), True),
                Waypoint((pick[0], pick[1], HOVER_Z), True), Waypoint((tx, ty, HOVER_Z), True),
                Waypoint((tx, ty, self.kettle_kind.lid + 0.004), False), Waypoint((tx, ty, HOVER_Z), False)]


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """The 3x3 rotation by `angle` about the unit vector `axis`."""
    return np.array(p.getMatrixFromQuaternion(p.getQuaternionFromAxisAngle(list(axis), angle))).reshape(3, 3)


def kitchen_images(size: tuple[int, int] = (48, 64)) -> tuple[np.ndarray, list[str]]:
    """Close-ups (N, H, W, 3) of the 3 microwaves, the 4 kettles and the 3 x 3 textures, with names."""
    client = p.connect(p.DIRECT)
    images, names = [], []
    try:
        def shoot(eye, target, fov):
            camera = Camera(height=size[0], width=size[1], eye=eye, target=target, fov_deg=fov)
            images.append(camera.render(client))
        for mw in parts.MICROWAVES:
            p.resetSimulation(physicsClientId=client)
            casing, door = parts.microwave_links(mw)
            built = parts.build(client, casing, (0, 0, 0), 0.0, door)
            p.resetJointState(built.body, built.links["door"], 0.8, physicsClientId=client)
            shoot((0.30, 0.08, 0.20), (0, 0, 0.04), 40.0)
            names.append(f"{mw.name} (door ajar)")
        for kettle in parts.KETTLES:
            p.resetSimulation(physicsClientId=client)
            parts.build_kettle(client, kettle, (0, 0), 0.0)
            shoot((0.16, 0.05, 0.12), (0, 0, 0.035), 40.0)
            names.append(kettle.name)
        for surface in parts.SURFACES:
            for i, texture in enumerate(parts.TEXTURE_NAMES[surface]):
                p.resetSimulation(physicsClientId=client)
                box = p.createMultiBody(0, -1, p.createVisualShape(p.GEOM_BOX, halfExtents=(0.1, 0.1, 0.01),
                                                                   physicsClientId=client), physicsClientId=client)
                parts.apply_texture(client, box, -1, surface, i)
                shoot((0.0, 0.0, 0.3), (0.0, 0.001, 0.0), 40.0)
                names.append(f"{surface}: {texture}")
    finally:
        p.disconnect(client)
    return np.stack(images), names
