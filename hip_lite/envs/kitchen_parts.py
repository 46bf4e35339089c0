"""The kitchen's bodies, built from boxes and cylinders with real joints, and its textures.

Every articulated thing is one PyBullet multibody (so its parts never collide with each other)
whose base is an invisible, shapeless anchor: the casing is a fixed link. The suction cup can thus
only ever grip links, which the arm drags through their joints and never teleports (`XArm6.carry`
teleports a gripped *base*: right for the free kettle, wrong for a whole cabinet). Joints hold
their value through a weak velocity motor (joint friction) and damping, and move only when the
cup drags a handle link.

The suction constraint is a *fixed* constraint and the arm's tip never changes its orientation,
so a handle on a rotating link would fight the constraint. Every rotary mechanism (microwave door,
knobs) therefore carries its handle on a passive, frictionless vertical pivot: the cup holds a
round pad that keeps its world orientation while the pivot point travels the joint's exact arc.
Drawers and the light switch slide, so their handles are rigid.

Coordinates (m): +x points from the robot towards the camera, image-left is world -y.
"""
from __future__ import annotations

import functools
import hashlib
import io
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from PIL import Image
from hip_lite.envs.bullet import p

from hip_lite.core.cache import atomic_write_bytes

# --- the cabinet (fixed): two drawers, two knobs, the light switch and the lamp -------------------
CABINET_MIN, CABINET_MAX = (0.26, -0.26), (0.375, -0.02)   # footprint corners (x, y)
CABINET_H = 0.075
DRAWER_Y = {"left": -0.20, "right": -0.08}   # drawer centres (image-left is -y)
DRAWER_W, DRAWER_H, DRAWER_DEPTH = 0.095, 0.05, 0.10
DRAWER_PROUD = 0.003                         # the front stands out of the cabinet face (no z-fighting)
DRAWER_Z = 0.012 + DRAWER_H / 2             # height of a drawer's centre (and link frame)
HANDLE = (0.025, 0.03, 0.041)                # drawer handle tab (x, y, z)
HANDLE_TOP = CABINET_H + 0.011               # above the counter, so the cup gripping it stays clear of it
DRAWER_GRIP = (DRAWER_PROUD + HANDLE[0] / 2, 0.0, HANDLE_TOP - DRAWER_Z)   # handle top, in the drawer's frame
KNOB_XY = {"top": (0.295, -0.105), "bottom": (0.355, -0.15)}   # top = the back row, as in the image
KNOB_R, KNOB_H, LEVER = 0.014, 0.012, 0.035  # the lever points -y at 0 and +x after a quarter turn
PAD_R, PAD_H = 0.008, 0.02                   # the round pad on a passive pivot that the cup holds
SWITCH_XY = (0.315, -0.235)                  # the slider's start; it slides +x
SWITCH_SIZE = 0.02
LAMP_XY, LAMP_POST_H, SHADE_R, SHADE_H = (0.28, -0.245), 0.085, 0.024, 0.03
LAMP_OFF, LAMP_ON = (0.22, 0.22, 0.24, 1.0), (1.0, 0.93, 0.35, 1.0)

# joint friction (N or N m): strong enough to hold a released part, far below the suction's 500 N
FRICTION = {"drawer": 2.0, "door": 0.3, "knob": 0.05, "switch": 1.0, "pivot": 0.0}
DAMPING = 1.0


@dataclass(frozen=True)
class Shape:
    kind: str                   # "box" (size = full x, y, z) or "cylinder" (size = radius, height)
    size: tuple
    color: tuple
    offset: tuple = (0.0, 0.0, 0.0)   # shape centre in its link's frame


@dataclass(frozen=True)
class Link:
    name: str
    shapes: tuple[Shape, ...]
    position: tuple             # the link (and joint) frame in its parent's frame
    parent: int = 0             # PyBullet's convention: 0 is the base, k the k-th link
    joint: int = p.JOINT_FIXED
    axis: tuple = (0.0, 0.0, 1.0)
    mass: float = 0.05
    friction: str = "pivot"     # key of FRICTION for movable joints
    limits: tuple = (0.0, 0.0)


@dataclass
class Articulated:
    """A built multibody: its id and link indices by name."""
    body: int
    links: dict[str, int] = field(default_factory=dict)


def _shape_arrays(client: int, shapes: tuple[Shape, ...]) -> tuple[int, int]:
    if not shapes:
        return -1, -1
    kinds = [p.GEOM_BOX if s.kind == "box" else p.GEOM_CYLINDER for s in shapes]
    half = [[c / 2 for c in s.size] if s.kind == "box" else [0, 0, 0] for s in shapes]
    radii = [s.size[0] if s.kind == "cylinder" else 0.0 for s in shapes]
    lengths = [s.size[1] if s.kind == "cylinder" else 0.0 for s in shapes]
    offsets = [s.offset for s in shapes]
    col = p.createCollisionShapeArray(kinds, radii=radii, halfExtents=half, lengths=lengths,
                                      collisionFramePositions=offsets, physicsClientId=client)
    vis = p.createVisualShapeArray(kinds, radii=radii, halfExtents=half, lengths=lengths,
                                   visualFramePositions=offsets, rgbaColors=[s.color for s in shapes],
                                   physicsClientId=client)
    return col, vis


def build(client: int, base: tuple[Shape, ...], position, yaw: float, links: list[Link],
          base_mass: float = 0.0) -> Articulated:
    """Create a multibody from shapes and links; set joint limits, friction and damping.

    A static thing (base_mass 0) gets its `base` shapes as a fixed link called "casing".
    """
    if base_mass == 0.0:
        links = [Link("casing", base, (0, 0, 0))] + [replace(k, parent=k.parent + 1 if k.parent else 0) for k in links]
        base = ()
    base_col, base_vis = _shape_arrays(client, base)
    shapes = [_shape_arrays(client, link.shapes) for link in links]
    n = len(links)
    body = p.createMultiBody(
        base_mass, base_col, base_vis, position, p.getQuaternionFromEuler((0, 0, yaw)),
        linkMasses=[link.mass for link in links], linkCollisionShapeIndices=[c for c, _ in shapes],
        linkVisualShapeIndices=[v for _, v in shapes], linkPositions=[link.position for link in links],
        linkOrientations=[(0, 0, 0, 1)] * n, linkInertialFramePositions=[(0, 0, 0)] * n,
        linkInertialFrameOrientations=[(0, 0, 0, 1)] * n, linkParentIndices=[link.parent for link in links],
        linkJointTypes=[link.joint for link in links], linkJointAxis=[link.axis for link in links],
        physicsClientId=client)
    built = Articulated(body)
    for j, link in enumerate(links):
        built.links[link.name] = j
        p.changeDynamics(body, j, lateralFriction=1.0, physicsClientId=client)
        if link.joint == p.JOINT_FIXED:
            continue
        p.changeDynamics(body, j, jointLowerLimit=link.limits[0], jointUpperLimit=link.limits[1],
                         jointDamping=DAMPING if link.friction != "pivot" else 0.0, physicsClientId=client)
        p.setJointMotorControl2(body, j, p.VELOCITY_CONTROL, targetVelocity=0.0,
                                force=FRICTION[link.friction], physicsClientId=client)
    return built


def _pad(name: str, parent: int, position) -> Link:
    """The passive pivot pad a rotary mechanism is operated by."""
    return Link(name, (Shape("cylinder", (PAD_R, PAD_H), (0.85, 0.20, 0.15, 1), (0, 0, PAD_H / 2)),),
                position, parent, p.JOINT_REVOLUTE, mass=0.01, limits=(-10.0, 10.0))


def cabinet_links() -> tuple[tuple[Shape, ...], tuple, list[Link]]:
    """The cabinet's base shape, base position and links (drawers, knobs, switch, lamp).

    Link positions are in the base frame, whose origin is the cabinet's footprint centre on the table.
    """
    (x0, y0), (x1, y1) = CABINET_MIN, CABINET_MAX
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    front = x1 - cx
    base = (Shape("box", (x1 - x0, y1 - y0, CABINET_H), (1, 1, 1, 1), (0, 0, CABINET_H / 2)),)
    links: list[Link] = []
    for side, y in DRAWER_Y.items():
        links.append(Link(f"{side} drawer", (Shape("box", (DRAWER_DEPTH, DRAWER_W, DRAWER_H), (1, 1, 1, 1),
                                                    (DRAWER_PROUD - DRAWER_DEPTH / 2, 0, 0)),),
                          (front, y - cy, DRAWER_Z), joint=p.JOINT_PRISMATIC, axis=(1, 0, 0),
                          mass=0.2, friction="drawer", limits=(0.0, 0.09)))
        grip_x, _, top = DRAWER_GRIP
        links.append(Link(f"{side} handle", (Shape("box", HANDLE, (0.75, 0.76, 0.80, 1), (grip_x, 0, top - HANDLE[2] / 2)),),
                          (0, 0, 0), parent=len(links), mass=0.02))
    for row, (x, y) in KNOB_XY.items():
        links.append(Link(f"{row} knob", (Shape("cylinder", (KNOB_R, KNOB_H), (0.15, 0.15, 0.17, 1), (0, 0, KNOB_H / 2)),
                                          Shape("box", (0.008, LEVER, 0.006), (0.15, 0.15, 0.17, 1),
                                                (0, -LEVER / 2, KNOB_H - 0.003))),
                          (x - cx, y - cy, CABINET_H), joint=p.JOINT_REVOLUTE, mass=0.03, friction="knob",
                          limits=(0.0, 1.7)))
        links.append(_pad(f"{row} knob pad", len(links), (0, -LEVER, KNOB_H)))
    links.append(Link("switch track", (Shape("box", (0.07, 0.012, 0.004), (0.3, 0.3, 0.32, 1), (0.025, 0, 0.002)),),
                      (SWITCH_XY[0] - cx, SWITCH_XY[1] - cy, CABINET_H)))
    links.append(Link("switch", (Shape("box", (SWITCH_SIZE,) * 3, (0.95, 0.95, 0.92, 1), (0, 0, SWITCH_SIZE / 2)),),
                      (0, 0, 0.004), parent=len(links), joint=p.JOINT_PRISMATIC, axis=(1, 0, 0), mass=0.02,
                      friction="switch", limits=(0.0, 0.045)))
    links.append(Link("lamp post", (Shape("cylinder", (0.006, LAMP_POST_H), (0.3, 0.3, 0.32, 1), (0, 0, LAMP_POST_H / 2)),),
                      (LAMP_XY[0] - cx, LAMP_XY[1] - cy, CABINET_H)))
    links.append(Link("lamp shade", (Shape("cylinder", (SHADE_R, SHADE_H), LAMP_OFF, (0, 0, SHADE_H / 2)),),
                      (0, 0, LAMP_POST_H), parent=len(links)))
    return base, (cx, cy, 0.0), links


# --- the microwave (3 instances) and the kettle (4 instances) ----------------------------------------
@dataclass(frozen=True)
class Microwave:
    name: str
    size: tuple                 # casing (depth x, width y, height z)
    casing: tuple
    door: tuple

    @property
    def door_width(self) -> float:
        return self.size[1] - 0.035   # a control panel on the right


MICROWAVES = (Microwave("white microwave", (0.085, 0.13, 0.075), (0.92, 0.92, 0.90, 1), (0.12, 0.12, 0.14, 1)),
              Microwave("steel microwave", (0.08, 0.12, 0.07), (0.62, 0.64, 0.67, 1), (0.04, 0.04, 0.05, 1)),
              Microwave("red microwave", (0.09, 0.125, 0.08), (0.72, 0.12, 0.10, 1), (0.72, 0.72, 0.74, 1)))
DOOR_T = 0.008


def microwave_links(m: Microwave) -> tuple[tuple[Shape, ...], list[Link]]:
    """Casing (base frame at its footprint centre) and door, hinged on the left; +q swings it open."""
    d, w, h = m.size
    base = (Shape("box", m.size, m.casing, (0, 0, h / 2)),
            Shape("box", (0.002, m.door_width - 0.01, h - 0.02), (0.05, 0.05, 0.05, 1),
                  (d / 2 + 0.001, -w / 2 + m.door_width / 2, h / 2)),                  # the dark cavity
            Shape("box", (0.002, 0.02, 0.04), (0.1, 0.1, 0.1, 1), (d / 2 + 0.001, w / 2 - 0.017, h * 0.55)))
    door_h = h - 0.01
    door = Link("door", (Shape("box", (DOOR_T, m.door_width, door_h), m.door, (DOOR_T / 2, m.door_width / 2, door_h / 2)),),
                (d / 2 + 0.002, -w / 2, 0.005), joint=p.JOINT_REVOLUTE, axis=(0, 0, -1), mass=0.1,
                friction="door", limits=(0.0, 1.6))
    return base, [door, _pad("door pad", 1, (DOOR_T + 0.006, m.door_width - 0.012, door_h))]


@dataclass(frozen=True)
class Kettle:
    name: str
    body: Shape                 # placed on the table (offset: its centre above the kettle's bottom)
    lid: float                  # height of the lid knob's top (the grasp point)
    color: tuple

    def shapes(self) -> tuple[Shape, ...]:
        """Body, lid knob, spout (+y) and handle (-y)."""
        top = self.lid - 0.012
        dark = (0.1, 0.1, 0.1, 1)
        reach = self.body.size[0] if self.body.kind == "cylinder" else self.body.size[1] / 2
        return (self.body, Shape("cylinder", (0.01, 0.012), dark, (0, 0, top + 0.006)),
                Shape("box", (0.012, 0.022, 0.012), self.color, (0, reach + 0.008, top - 0.015)),
                Shape("box", (0.01, 0.012, 0.035), dark, (0, -reach - 0.006, top - 0.025)))


KETTLES = (Kettle("red kettle", Shape("cylinder", (0.03, 0.06), (0.80, 0.15, 0.12, 1), (0, 0, 0.03)), 0.072,
                  (0.80, 0.15, 0.12, 1)),
           Kettle("tall steel kettle", Shape("cylinder", (0.025, 0.075), (0.70, 0.72, 0.75, 1), (0, 0, 0.0375)), 0.087,
                  (0.70, 0.72, 0.75, 1)),
           Kettle("blue box kettle", Shape("box", (0.05, 0.05, 0.06), (0.15, 0.30, 0.85, 1), (0, 0, 0.03)), 0.072,
                  (0.15, 0.30, 0.85, 1)),
           Kettle("wide green kettle", Shape("cylinder", (0.033, 0.05), (0.20, 0.60, 0.25, 1), (0, 0, 0.025)), 0.062,
                  (0.20, 0.60, 0.25, 1)))
KETTLE_RADIUS = 0.045        # the circle any kettle's footprint (with spout and handle) stays in


def build_kettle(client: int, k: Kettle, xy, yaw: float) -> int:
    """A free kettle body whose base frame is its bottom centre."""
    return build(client, k.shapes(), (*xy, 0.0), yaw, [], base_mass=0.3).body


# --- textures ---------------------------------------------------------------------------------------
def _noise(rng, shape, scale: float) -> np.ndarray:
    return rng.normal(0.0, scale, shape)


def _tiles(n: int, size: int, a, b, line, width: int = 1) -> np.ndarray:
    """An n x n grid of alternating colours a/b with grout lines."""
    idx = np.arange(size) * n // size
    img = np.where(((idx[:, None] + idx[None, :]) % 2 == 0)[..., None], a, b).astype(float)
    edge = (np.arange(size) % (size // n)) < width
    img[edge] = line
    img[:, edge] = line
    return img


def _planks(size: int, base, rng, rows: int, vertical: bool = False) -> np.ndarray:
    """Wood: rows of planks, each a little lighter or darker, with grain streaks."""
    y = np.arange(size)[:, None] * rows // size
    shade = rng.uniform(0.85, 1.15, rows)[y] * (1 + 0.08 * np.sin(np.arange(size)[None, :] * 0.7 + 5 * y))
    img = np.asarray(base, float) * shade[..., None]
    img[np.arange(size) % (size // rows) == 0] *= 0.6
    return img.transpose(1, 0, 2) if vertical else img


def _speckle(size: int, base, rng, amount: float) -> np.ndarray:
    return np.asarray(base, float) + _noise(rng, (size, size, 1), amount) + _noise(rng, (size, size, 3), amount / 8)


def _framed(size: int, face, frame, width: int) -> np.ndarray:
    img = np.tile(np.asarray(frame, float), (size, size, 1))
    img[width:-width, width:-width] = face
    return img


def _texture_arrays() -> dict[str, list[np.ndarray]]:
    rng = np.random.default_rng(2023)
    s = 64
    return {
        "counter": [_speckle(s, (150, 150, 155), rng, 25),                         # granite
                    _planks(s, (170, 120, 70), rng, 6),                            # butcher block
                    _tiles(8, s, (235, 235, 230), (205, 225, 240), (90, 110, 150))],  # tiles
        "floor": [_tiles(24, 192, (215, 215, 210), (125, 125, 130), (125, 125, 130), 0),  # checkerboard
                  _planks(192, (185, 140, 90), rng, 24),                           # parquet
                  _tiles(16, 192, (190, 95, 55), (175, 85, 50), (230, 215, 190), 2)],  # terracotta
        "drawer": [_planks(s, (150, 95, 50), rng, 4, vertical=True),               # oak
                   _framed(s, (240, 240, 235), (200, 200, 195), 6),                # white panel
                   _framed(s, (30, 120, 125), (20, 80, 85), 8)],                   # teal panel
    }


SURFACES = ("counter", "floor", "drawer")
TEXTURE_NAMES = {"counter": ("granite", "butcher block", "tiles"), "floor": ("checkerboard", "parquet", "terracotta"),
                 "drawer": ("oak", "white panel", "teal panel")}


@functools.lru_cache(maxsize=1)
def texture_paths() -> dict[str, tuple[Path, ...]]:
    """The 3 x 3 textures as PNG files in the temp dir (written once per content hash)."""
    paths = {}
    for surface, images in _texture_arrays().items():
        files = []
        for image in images:
            buffer = io.BytesIO()
            Image.fromarray(np.clip(image, 0, 255).astype(np.uint8)).save(buffer, format="PNG")
            data = buffer.getvalue()
            path = Path(tempfile.gettempdir()) / f"hip_lite_kitchen_{hashlib.sha256(data).hexdigest()[:10]}.png"
            if not path.exists():
                atomic_write_bytes(path, data)
            files.append(path)
        paths[surface] = tuple(files)
    return paths


def apply_texture(client: int, body: int, link: int, surface: str, index: int) -> None:
    """Draw `surface` texture number `index` on a body's link (white base colour, so it shows as is)."""
    texture = p.loadTexture(str(texture_paths()[surface][index]), physicsClientId=client)
    p.changeVisualShape(body, link, rgbaColor=(1, 1, 1, 1), textureUniqueId=texture, physicsClientId=client)
