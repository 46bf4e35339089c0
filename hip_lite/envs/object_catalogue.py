"""The object-arrange catalogue: 55 named object categories and how to build each in PyBullet.

The paper draws tasks from 55 objects but does not list them. Ours come from three sources, all
shipped with `pybullet_data` or built here: 15 meshes (duck, mug, soccer ball, ...), 12
procedurally generated `random_urdfs/` (blocky shapes without names, so we call them gadgets and
tell them apart by colour) and 28 objects built from primitives (cubes, balls, a toy car, ...).

Every object is 2-5 cm tall with a footprint of at most 5 x 5 cm, and whatever it looks like, it
collides as one box (its bounding box): it rests without rolling and the suction cup can always
grip the flat top from above. Clean objects are never yellow, the colour of dirt.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pybullet_data
from hip_lite.core.scene import object_scale
from hip_lite.envs.bullet import p

DATA = Path(pybullet_data.getDataPath())
SCALE = object_scale("object-arrange")   # the calibrated scene's objects are larger (hip_lite.core.scene)
MAX_EXTENT = 0.05 * SCALE  # no side of an object's bounding box is longer (m)
HALF_PI = math.pi / 2
Y_UP = (HALF_PI, 0.0, 0.0)  # many pybullet_data meshes are modelled with y up

PALETTE = {
    "red": (0.86, 0.12, 0.12), "orange": (0.98, 0.50, 0.05), "green": (0.15, 0.65, 0.20),
    "cyan": (0.10, 0.80, 0.90), "blue": (0.12, 0.25, 0.90), "purple": (0.55, 0.15, 0.75),
    "pink": (1.00, 0.45, 0.75), "white": (0.95, 0.95, 0.95), "gray": (0.50, 0.50, 0.50),
    "black": (0.08, 0.08, 0.08), "teal": (0.00, 0.50, 0.50), "navy": (0.05, 0.10, 0.45),
    "maroon": (0.50, 0.05, 0.10), "lime": (0.45, 0.85, 0.20), "olive": (0.40, 0.42, 0.10),
    "magenta": (0.85, 0.10, 0.60), "tan": (0.72, 0.52, 0.32), "silver": (0.75, 0.76, 0.80),
}


@dataclass(frozen=True)
class Part:
    """One visual piece of an object, placed by the bottom-centre of its bounding box."""
    shape: str                     # "box", "cylinder", "sphere" or "mesh"
    size: tuple                    # box: full size; cylinder: (radius, length); sphere: (radius,); mesh: (largest side,)
    color: str
    at: tuple = (0.0, 0.0, 0.0)    # bottom-centre of the part in the object frame (z = 0 is the table)
    euler: tuple = (0.0, 0.0, 0.0)
    mesh: str = ""                 # .obj path under pybullet_data
    texture: str = ""              # image under pybullet_data, drawn on the part when clean


@dataclass(frozen=True)
class ObjectKind:
    name: str
    parts: tuple[Part, ...]
    source: str                    # "mesh", "random_urdfs" or "primitives"


def _mesh(name: str, path: str, color: str, extent: float = MAX_EXTENT, euler=(0.0, 0.0, 0.0),
          texture: str = "") -> ObjectKind:
    return ObjectKind(name, (Part("mesh", (extent,), color, euler=euler, mesh=path, texture=texture),), "mesh")


def _gadget(color: str, index: int) -> ObjectKind:
    path = f"random_urdfs/{index:03d}/{index:03d}.obj"
    return ObjectKind(f"{color} gadget", (Part("mesh", (0.045,), color, mesh=path),), "random_urdfs")


def _prims(name: str, *parts: Part) -> ObjectKind:
    return ObjectKind(name, parts, "primitives")


def _box(size, color, at=(0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0)) -> Part:
    return Part("box", tuple(size), color, tuple(at), tuple(euler))


def _cyl(radius, length, color, at=(0.0, 0.0, 0.0), euler=(0.0, 0.0, 0.0)) -> Part:
    return Part("cylinder", (radius, length), color, tuple(at), tuple(euler))


def _ball(radius, color, at=(0.0, 0.0, 0.0)) -> Part:
    return Part("sphere", (radius,), color, tuple(at))


def _wheels(x: float, y: float, radius: float) -> tuple[Part, ...]:
    return tuple(_cyl(radius, 0.008, "black", (sx * x, sy * y, 0.0), (HALF_PI, 0, 0)) for sx in (-1, 1) for sy in (-1, 1))


# Random_urdfs picked for being compact (high fill of their bounding box), so they read as one
# blob at 48x64 instead of a thin stick.
_GADGETS = (("teal", 968), ("navy", 792), ("maroon", 740), ("lime", 279), ("magenta", 529), ("olive", 793),
            ("cyan", 40), ("orange", 764), ("gray", 347), ("white", 343), ("black", 735), ("pink", 393))

CATALOGUE: tuple[ObjectKind, ...] = (
    # meshes from pybullet_data
    _mesh("rubber duck", "duck.obj", "orange", euler=Y_UP, texture="duckCM.png"),
    _mesh("red mug", "objects/mug.obj", "red", 0.045, euler=Y_UP),
    _mesh("soccer ball", "soccerball.obj", "white", 0.045, texture="colors16.png"),
    _mesh("bunny", "bunny.obj", "pink", 0.045, euler=Y_UP),
    _mesh("lego brick", "lego/lego.obj", "green", 0.04, euler=Y_UP),
    _mesh("domino", "domino/domino.obj", "white", euler=Y_UP, texture="domino/domino.jpg"),
    _mesh("wooden cube", "jenga/jenga.obj", "white", 0.04, texture="jenga/jenga.png"),
    _mesh("sticker cube", "cube.obj", "white", 0.04, texture="cube.png"),
    _mesh("prism", "toys/prism.obj", "purple", 0.045),
    _mesh("checkered ring", "torus/torus_textured.obj", "white", euler=Y_UP, texture="checker_blue.png"),
    _mesh("teddy bear", "teddy2_VHACD_CHs.obj", "tan", euler=Y_UP),
    _mesh("checkered ball", "textured_sphere_smooth.obj", "white", 0.04, texture="checker_huge.gif"),
    _mesh("shape sorter", "toys/shape_sorter.obj", "white", 0.045, texture="table/table.png"),
    _mesh("stone", "stone.obj", "gray"),
    _mesh("tray", "tray/tray_textured.obj", "white", texture="tray/tray.jpg"),
    # procedurally generated random_urdfs
    *(_gadget(color, index) for color, index in _GADGETS),
    # single primitives
    _prims("red cube", _box((0.04, 0.04, 0.04), "red")),
    _prims("green cube", _box((0.04, 0.04, 0.04), "green")),
    _prims("blue cube", _box((0.04, 0.04, 0.04), "blue")),
    _prims("white cube", _box((0.04, 0.04, 0.04), "white")),
    _prims("orange cylinder", _cyl(0.02, 0.045, "orange")),
    _prims("green cylinder", _cyl(0.02, 0.045, "green")),
    _prims("purple cylinder", _cyl(0.02, 0.045, "purple")),
    _prims("cyan cylinder", _cyl(0.02, 0.045, "cyan")),
    _prims("red ball", _ball(0.021, "red")),
    _prims("blue ball", _ball(0.021, "blue")),
    _prims("pink ball", _ball(0.021, "pink")),
    _prims("black ball", _ball(0.021, "black")),
    # objects assembled from primitives
    _prims("toy car", _box((0.046, 0.026, 0.014), "red", (0, 0, 0.006)), _box((0.024, 0.022, 0.012), "cyan", (-0.004, 0, 0.02)),
           *_wheels(0.014, 0.013, 0.007)),
    _prims("snowman", _ball(0.017, "white"), _ball(0.011, "white", (0, 0, 0.03)), _cyl(0.004, 0.012, "orange", (0.012, 0, 0.038),
                                                                                        (0, HALF_PI, 0))),
    _prims("mushroom", _cyl(0.009, 0.022, "white"), _cyl(0.022, 0.012, "red", (0, 0, 0.02))),
    _prims("dumbbell", _cyl(0.004, 0.044, "silver", (0, 0, 0.007), (HALF_PI, 0, 0)), _ball(0.011, "black", (0, -0.013, 0)),
           _ball(0.011, "black", (0, 0.013, 0))),
    _prims("hamburger", _cyl(0.022, 0.01, "tan"), _cyl(0.023, 0.006, "maroon", (0, 0, 0.01)),
           _cyl(0.024, 0.003, "green", (0, 0, 0.016)), _cyl(0.022, 0.012, "tan", (0, 0, 0.019))),
    _prims("cake", _cyl(0.024, 0.022, "pink"), _cyl(0.024, 0.005, "white", (0, 0, 0.022)), _ball(0.006, "red", (0, 0, 0.027))),
    _prims("top hat", _cyl(0.025, 0.004, "black"), _cyl(0.016, 0.036, "black", (0, 0, 0.004)),
           _cyl(0.0165, 0.006, "red", (0, 0, 0.008))),
    _prims("soda can", _cyl(0.017, 0.044, "red"), _cyl(0.016, 0.003, "silver", (0, 0, 0.044))),
    _prims("present", _box((0.042, 0.042, 0.034), "purple"), _box((0.044, 0.01, 0.036), "white"),
           _box((0.01, 0.044, 0.036), "white")),
    _prims("tablet", _box((0.05, 0.036, 0.008), "black"), _box((0.042, 0.03, 0.001), "cyan", (0, 0, 0.008))),
    _prims("book", _box((0.048, 0.036, 0.018), "white"), _box((0.05, 0.038, 0.003), "blue"),
           _box((0.05, 0.038, 0.003), "blue", (0, 0, 0.018)), _box((0.05, 0.003, 0.021), "blue", (0, -0.0175, 0))),
    _prims("t block", _box((0.048, 0.016, 0.02), "teal", (0, -0.016, 0)), _box((0.016, 0.032, 0.02), "teal", (0, 0.008, 0))),
    _prims("l block", _box((0.016, 0.048, 0.02), "orange", (-0.016, 0, 0)), _box((0.032, 0.016, 0.02), "orange", (0.008, 0.016, 0))),
    _prims("flower pot", _cyl(0.017, 0.026, "tan"), _ball(0.016, "green", (0, 0, 0.02)), _ball(0.006, "pink", (0, 0, 0.046))),
    _prims("traffic cone", _box((0.045, 0.045, 0.004), "orange"), _cyl(0.016, 0.012, "orange", (0, 0, 0.004)),
           _cyl(0.012, 0.01, "white", (0, 0, 0.016)), _cyl(0.008, 0.016, "orange", (0, 0, 0.026))),
    _prims("alarm clock", _cyl(0.019, 0.016, "red", (0, 0, 0.0), (HALF_PI, 0, 0)), _cyl(0.015, 0.002, "white", (0, -0.008, 0.004),
                                                                                      (HALF_PI, 0, 0)),
           _ball(0.007, "silver", (0, 0, 0.034)), _box((0.03, 0.012, 0.004), "black", (0, 0, 0))),
)


def _scaled(kind: ObjectKind, scale: float) -> ObjectKind:
    """The object `scale` times larger (the calibrated scene's objects, hip_lite.core.scene)."""
    parts = tuple(replace(q, size=tuple(scale * v for v in q.size), at=tuple(scale * v for v in q.at)) for q in kind.parts)
    return replace(kind, parts=parts)


CATALOGUE = tuple(_scaled(kind, SCALE) for kind in CATALOGUE) if SCALE != 1.0 else CATALOGUE
NAMES = tuple(kind.name for kind in CATALOGUE)
KINDS = {kind.name: kind for kind in CATALOGUE}


# --- geometry --------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _mesh_vertices(path: str) -> np.ndarray:
    with open(DATA / path) as f:
        return np.array([[float(x) for x in line.split()[1:4]] for line in f if line.startswith("v ")])


def _rotation(euler) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler(euler))).reshape(3, 3)


def _local_points(part: Part) -> np.ndarray:
    """Points spanning the part's bounding box in its own frame, before rotation (meshes: unscaled)."""
    if part.shape == "mesh":
        return _mesh_vertices(part.mesh)
    half = {"box": lambda s: np.array(s) / 2, "cylinder": lambda s: np.array([s[0], s[0], s[1] / 2]),
            "sphere": lambda s: np.full(3, s[0])}[part.shape](part.size)
    return np.array(np.meshgrid(*[(-h, h) for h in half])).reshape(3, -1).T


def mesh_scale(part: Part) -> float:
    """Uniform scale that makes a mesh's largest rotated side `part.size[0]` long."""
    pts = _local_points(part) @ _rotation(part.euler).T
    return part.size[0] / float((pts.max(0) - pts.min(0)).max())


def part_frame(part: Part) -> tuple[np.ndarray, np.ndarray]:
    """(centre of the shape's own origin, bounding box half extents) in the object frame."""
    pts = _local_points(part) @ _rotation(part.euler).T
    if part.shape == "mesh":
        pts = pts * mesh_scale(part)
    lo, hi = pts.min(0), pts.max(0)
    bottom_centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return np.asarray(part.at) - bottom_centre, (hi - lo) / 2


@functools.lru_cache(maxsize=None)
def bounds(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(centre, half extents) of an object's bounding box in its frame (z = 0 is its bottom)."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for part in KINDS[name].parts:
        _, half = part_frame(part)
        centre = np.asarray(part.at) + np.array([0.0, 0.0, half[2]])
        lo, hi = np.minimum(lo, centre - half), np.maximum(hi, centre + half)
    return (lo + hi) / 2, (hi - lo) / 2


def half_extents(name: str) -> np.ndarray:
    """Half extents of the object's collision box."""
    return bounds(name)[1]


# --- building and drawing ----------------------------------------------------------------------
def create_object(client: int, name: str, position, yaw: float) -> int:
    """A dynamic body for category `name` with its base (the box centre) at `position`."""
    centre, half = bounds(name)
    parts = KINDS[name].parts
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(half), physicsClientId=client)
    shape = {"box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER, "sphere": p.GEOM_SPHERE, "mesh": p.GEOM_MESH}
    vis = p.createVisualShapeArray(
        [shape[q.shape] for q in parts],
        halfExtents=[list(np.array(q.size) / 2) if q.shape == "box" else [0, 0, 0] for q in parts],
        radii=[q.size[0] if q.shape in ("cylinder", "sphere") else 0 for q in parts],
        lengths=[q.size[1] if q.shape == "cylinder" else 0 for q in parts],
        fileNames=[str(DATA / q.mesh) if q.mesh else "" for q in parts],
        meshScales=[[mesh_scale(q)] * 3 if q.shape == "mesh" else [1, 1, 1] for q in parts],
        rgbaColors=[(*PALETTE[q.color], 1.0) for q in parts],
        visualFramePositions=[list(part_frame(q)[0] - centre) for q in parts],
        visualFrameOrientations=[p.getQuaternionFromEuler(q.euler) for q in parts],
        physicsClientId=client)
    body = p.createMultiBody(0.1, col, vis, position, p.getQuaternionFromEuler((0, 0, yaw)), physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=client)
    return body


def draw_clean(client: int, body: int, name: str, textures: dict[str, int]) -> None:
    """Give `body` its category's own colours and textures (`textures` caches loaded images)."""
    for i, part in enumerate(KINDS[name].parts):
        if part.texture and part.texture not in textures:
            textures[part.texture] = p.loadTexture(str(DATA / part.texture), physicsClientId=client)
        p.changeVisualShape(body, -1, shapeIndex=i, rgbaColor=(*PALETTE[part.color], 1.0),
                            textureUniqueId=textures[part.texture] if part.texture else -1, physicsClientId=client)


def draw_dirty(client: int, body: int, color) -> None:
    """Dirt: every part in one flat colour, textures removed (the paper's 'no texture, yellow')."""
    p.changeVisualShape(body, -1, rgbaColor=color, textureUniqueId=-1, physicsClientId=client)
