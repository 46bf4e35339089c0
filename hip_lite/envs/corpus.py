"""The pretraining corpus: captioned clips of varied PyBullet scenes that are none of the task domains.

The paper pretrains its video model on Ego4D (344k captioned clips of everyday activity) and initialises its
inverse dynamics from VC-1 (a ViT trained on egocentric frames). Neither can be downloaded here, so this is
our stand-in for broad video: the same arm and table, but everything else varied and none of the domains'
goals. Each clip is T frames at 48 x 64 of one scene:

- 1 to 6 objects: boxes, cylinders and spheres of random sizes and colours, and procedurally generated
  `pybullet_data` meshes (`random_urdfs`, none of the ones object-arrange uses);
- a table of random colour, sometimes textured (a checker, a uv map), and a camera moved a few centimetres
  and degrees from the domains' fixed one;
- one arm motion that no domain's oracle makes: reaching to random points, pushing an object along the
  table, sweeping across it, lifting an object and dropping it from a height; or an object falling while
  the arm reaches elsewhere.

A caption says what happens ("the arm pushes the purple cylinder to the left on a checkered table"), from a
vocabulary wider than the goal language (`CAPTION_WORDS`). The robot states ride along with the frames, so the
same clips serve inverse-dynamics pretraining (masked autoencoding reads only the frames).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from hip_lite.core.cache import ArtifactCache, source_hash
from hip_lite.core.parallel import chunks, parallel_map
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.envs import object_catalogue
from hip_lite.envs.base import BulletWorld, Waypoint
from hip_lite.envs.bullet import p
from hip_lite.envs.camera import Camera
from hip_lite.envs.clips import execute_recorded
from hip_lite.envs.datasets import frames_complete, write_joined
from hip_lite.envs.oracle import waypoint_states
from hip_lite.envs.robot import actions_from_states

MOTIONS = ("reach", "push", "sweep", "lift and drop", "fall")
SHAPES = ("box", "cylinder", "ball", "gadget")
# named colours a caption may use (RGB in 0-1); objects are drawn near one of them, jittered
COLORS = {"red": (0.85, 0.15, 0.12), "orange": (0.95, 0.55, 0.10), "yellow": (0.95, 0.85, 0.15),
          "green": (0.20, 0.70, 0.25), "cyan": (0.15, 0.75, 0.80), "blue": (0.15, 0.30, 0.85),
          "purple": (0.55, 0.25, 0.75), "pink": (0.95, 0.55, 0.70), "white": (0.92, 0.92, 0.92),
          "black": (0.10, 0.10, 0.10), "gray": (0.50, 0.50, 0.50), "brown": (0.50, 0.32, 0.15)}
TEXTURES = {"patterned": "uvmap.png", "speckled": "tex256.png"}   # (checker_blue.png draws as one flat colour on the table)
SIZES = {"small": (0.02, 0.035), "large": (0.045, 0.07)}      # largest side, m
USED_BY_DOMAINS = {index for _, index in object_catalogue._GADGETS}
GADGETS = tuple(i for i in range(1000) if i not in USED_BY_DOMAINS)
WORKSPACE = ((0.22, 0.58), (-0.26, 0.26))                   # x (away from the robot), y (m)
CAPTION_WORDS = sorted({"the", "arm", "reaches", "to", "and", "then", "pushes", "sweeps", "across", "lifts",
                        "drops", "it", "a", "falls", "onto", "while", "moves", "on", "table", "left", "right",
                        "forward", "back", "high", "low", "through", "past", "box", "cylinder", "ball", "gadget", "plain",
                        *COLORS, *TEXTURES, *SIZES})


@dataclass(frozen=True)
class CorpusObject:
    shape: str                 # one of SHAPES
    color: str                 # a key of COLORS
    size: str                  # a key of SIZES
    extent: float              # its largest side (m)
    rgb: tuple                 # the colour it is drawn in (its named colour, jittered)
    position: tuple            # (x, y) on the table
    yaw: float
    gadget: int = -1           # random_urdfs index (shape "gadget")


@dataclass(frozen=True)
class CorpusScene:
    objects: tuple[CorpusObject, ...]
    table: str                 # a key of TEXTURES, or "plain"
    table_rgb: tuple
    camera: Camera
    motion: str                # one of MOTIONS
    actor: int                 # the object the motion acts on (push, lift and drop, fall)
    points: tuple              # the motion's tip targets or direction (its own meaning per motion)


def sample_scene(rng: np.random.Generator) -> CorpusScene:
    """A random scene and motion."""
    objects = tuple(_sample_object(rng) for _ in range(rng.integers(1, 7)))
    table = str(rng.choice(["plain", *TEXTURES], p=[0.6, 0.2, 0.2]))
    base = Camera()
    camera = Camera(eye=tuple(np.add(base.eye, rng.normal(0, [0.04, 0.05, 0.04]))),
                    target=tuple(np.add(base.target, rng.normal(0, [0.03, 0.04, 0.02]))),
                    fov_deg=float(base.fov_deg + rng.normal(0, 2.0)))
    motion = str(rng.choice(MOTIONS))
    (x0, x1), (y0, y1) = WORKSPACE
    points = tuple(tuple(rng.uniform([x0, y0, 0.08], [x1, y1, 0.30])) for _ in range(3))
    return CorpusScene(objects, table, tuple(rng.uniform(0.25, 0.95, 3)), camera, motion,
                       int(rng.integers(len(objects))), points)


def _sample_object(rng: np.random.Generator) -> CorpusObject:
    color, size = str(rng.choice(list(COLORS))), str(rng.choice(list(SIZES)))
    shape = str(rng.choice(SHAPES))
    rgb = tuple(np.clip(np.add(COLORS[color], rng.normal(0, 0.05, 3)), 0, 1))
    (x0, x1), (y0, y1) = WORKSPACE
    return CorpusObject(shape, color, size, float(rng.uniform(*SIZES[size])), rgb,
                        tuple(rng.uniform([x0, y0], [x1, y1])), float(rng.uniform(-np.pi, np.pi)),
                        int(rng.choice(GADGETS)) if shape == "gadget" else -1)


class CorpusWorld(BulletWorld):
    """The table set with a `CorpusScene`."""

    def __init__(self):
        super().__init__()
        self.bodies: list[int] = []

    def graspable_bodies(self) -> list[int]:
        return self.bodies

    def build(self, scene: CorpusScene) -> np.ndarray:
        """Reset to `scene` (its camera included); returns the first frame."""
        self.camera = scene.camera
        self.reset_world(table_color=(*scene.table_rgb, 1.0))
        if scene.table != "plain":     # loaded anew: a reset forgets textures
            texture = p.loadTexture(str(object_catalogue.DATA / TEXTURES[scene.table]), physicsClientId=self.client)
            p.changeVisualShape(self.table, -1, textureUniqueId=texture, physicsClientId=self.client)
        height = 0.30 if scene.motion == "fall" else 0.0      # the falling object starts in the air
        self.bodies = [self._spawn(o, height if i == scene.actor else 0.0) for i, o in enumerate(scene.objects)]
        self.settle(0.0 if scene.motion == "fall" else 0.25)
        return self.observe()

    def _spawn(self, o: CorpusObject, lift: float) -> int:
        c, half = self.client, o.extent / 2
        if o.shape == "box":
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[half, half * 0.8, half * 0.7], rgbaColor=(*o.rgb, 1),
                                      physicsClientId=c)
            col, z = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half, half * 0.8, half * 0.7], physicsClientId=c), half * 0.7
        elif o.shape == "cylinder":
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=half * 0.7, length=o.extent, rgbaColor=(*o.rgb, 1),
                                      physicsClientId=c)
            col, z = p.createCollisionShape(p.GEOM_CYLINDER, radius=half * 0.7, height=o.extent, physicsClientId=c), half
        elif o.shape == "ball":
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=half, rgbaColor=(*o.rgb, 1), physicsClientId=c)
            col, z = p.createCollisionShape(p.GEOM_SPHERE, radius=half, physicsClientId=c), half
        else:
            path = f"random_urdfs/{o.gadget:03d}/{o.gadget:03d}.obj"
            scale = object_catalogue.mesh_scale(object_catalogue.Part("mesh", (o.extent,), "white", mesh=path))
            vis = p.createVisualShape(p.GEOM_MESH, fileName=str(object_catalogue.DATA / path), meshScale=[scale] * 3,
                                      rgbaColor=(*o.rgb, 1), physicsClientId=c)
            col, z = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half * 0.6] * 3, physicsClientId=c), half * 0.6
        body = p.createMultiBody(0.1, col, vis, (*o.position, z + 0.002 + lift),
                                 p.getQuaternionFromEuler((0, 0, o.yaw)), physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=c)
        return body

    def motion_waypoints(self, scene: CorpusScene) -> list[Waypoint]:
        """The suction tip's targets for the scene's motion."""
        target = np.append(self.pose(self.bodies[scene.actor])[:2], 0.0)
        top = self.pose(self.bodies[scene.actor])[2] + scene.objects[scene.actor].extent / 2
        a, b, c = (np.asarray(q) for q in scene.points)
        if scene.motion == "reach":
            return [Waypoint(tuple(a), False), Waypoint(tuple(b), False)]
        if scene.motion == "fall":
            return [Waypoint(tuple(a), False)]
        if scene.motion == "push":     # down beside the object, then through it along a random direction
            d = (b - a)[:2] / max(np.linalg.norm((b - a)[:2]), 1e-6)
            start, end = target[:2] - 0.08 * d, target[:2] + 0.14 * d
            return [Waypoint((*start, 0.12), False), Waypoint((*start, 0.004), False), Waypoint((*end, 0.004), False)]
        if scene.motion == "sweep":    # low across the whole table, through the object's row, left to right or back
            y = (WORKSPACE[1][0], WORKSPACE[1][1]) if a[1] < b[1] else (WORKSPACE[1][1], WORKSPACE[1][0])
            return [Waypoint((target[0], y[0], 0.10), False), Waypoint((target[0], y[0], 0.008), False),
                    Waypoint((target[0], y[1], 0.008), False)]
        # lift and drop: onto the object's top, suction on, up, across, let go in the air, and away as it falls
        return [Waypoint((*target[:2], top + 0.05), False), Waypoint((*target[:2], top), True),
                Waypoint((*target[:2], 0.25), True), Waypoint((c[0], c[1], 0.25), False),
                Waypoint((c[0] - 0.12, c[1], 0.32), False)]


def caption(scene: CorpusScene, moved_m: float = 1.0) -> str:
    """What the clip shows, in words (`CAPTION_WORDS`); a push or sweep that moved its object less than 1 cm
    (`moved_m`: the kinematic cup grazed it or passed beside it) says the arm went past it instead."""
    o = scene.objects[scene.actor]
    thing = f"the {o.size} {o.color} {o.shape}"
    table = f"a {scene.table} table" if scene.table != "plain" else "the table"
    a, b = np.asarray(scene.points[0]), np.asarray(scene.points[1])
    side = "left" if b[1] < a[1] else "right"    # the robot's left is -y seen from the camera (notebook 00)
    height = "high" if a[2] > 0.2 else "low"
    touched = moved_m >= 0.01
    return {"reach": f"the arm reaches {height} to the {side} and then back on {table}",
            "push": f"the arm pushes {thing} to the {side} on {table}" if touched else
                    f"the arm moves low to the {side} past {thing} on {table}",
            "sweep": f"the arm sweeps across {table} to the {'right' if a[1] < b[1] else 'left'} "
                     f"{'through' if touched else 'past'} {thing}",
            "lift and drop": f"the arm lifts {thing} and drops it on {table}",
            "fall": f"{thing} falls onto {table} while the arm reaches {height}"}[scene.motion]


def corpus_clip(world: CorpusWorld, scene: CorpusScene, T: int) -> tuple[np.ndarray, np.ndarray, str]:
    """One clip of `scene`: frames (T, H, W, 3) uint8, robot states (T, 7) and its caption."""
    obs = world.build(scene)
    before = world.pose(world.bodies[scene.actor])
    actions = actions_from_states(waypoint_states(world, world.motion_waypoints(scene), T))
    frames, states = execute_recorded(world, obs, actions)
    moved = float(np.linalg.norm(world.pose(world.bodies[scene.actor]) - before))
    return np.stack(frames), np.stack(states).astype(np.float32), caption(scene, moved)


# --- the corpus as a dataset -------------------------------------------------------------------
# full: at least 5 times the largest domain's D_video (paint-block's 1,000 train tasks give 4,709 clips)
CORPUS_CLIPS = {"ci": 48, "full": 25_000}
SHARD_CLIPS = 2_500           # clips per cached shard (~370 MB of frames)
# What the clips are made by; not envs/datasets.py, whose joined-frames writer only lays the cached shards end to end
# (an edit there, e.g. to D_classify's candidates, must not cost a corpus regeneration)
CODE = ("envs/corpus.py", "envs/base.py", "envs/robot.py", "envs/camera.py", "envs/oracle.py", "envs/clips.py",
        "envs/object_catalogue.py")


@dataclass
class Corpus:
    frames: np.ndarray         # (N, T, H, W, 3) uint8 (beyond one shard: a read-only memory map)
    states: np.ndarray         # (N, T, 7) float32
    captions: list[str]
    motions: list[str]
    seconds: float             # generation wall time

    def __len__(self) -> int:
        return len(self.captions)


def _clips(job: tuple[int, list[int], int]) -> list[tuple]:
    """Worker: clips `indices` of the corpus of `seed` (clip i's scene drawn from its own stream)."""
    seed, indices, T = job
    world, out = CorpusWorld(), []
    try:
        for i in indices:
            scene = sample_scene(np.random.default_rng([seed, i]))
            out.append((*corpus_clip(world, scene, T), scene.motion))
    finally:
        world.close()
    return out


def generate_corpus(indices: list[int], seed: int = 0, T: int = FRAMES_PER_SUBGOAL, workers: int = 1) -> Corpus:
    """Clips `indices` of the corpus of `seed`, generated in `workers` processes."""
    start = time.time()
    jobs = [(seed, chunk, T) for chunk in chunks(indices, max(1, workers) * 4)]
    rows = [r for rs in parallel_map(_clips, jobs, workers, desc="pretraining corpus") for r in rs]
    return Corpus(np.stack([r[0] for r in rows]), np.stack([r[1] for r in rows]), [r[2] for r in rows],
                  [r[3] for r in rows], time.time() - start)


def load_corpus(n_clips: int, seed: int = 0, T: int = FRAMES_PER_SUBGOAL, workers: int = 1,
                cache: ArtifactCache | None = None) -> Corpus:
    """The first `n_clips` clips of the corpus of `seed`, generated on first use and cached in shards of
    `SHARD_CLIPS` (a killed build resumes at its next shard; a larger corpus reuses a smaller one's shards).
    Beyond one shard the frames are joined into one memory-mapped file beside the cache entry."""
    cache, code = cache or ArtifactCache(), source_hash(*CODE)
    shards = [cache.get_or_build("corpus_shard", {"seed": seed, "T": T, "start": start, "clips": n},
                                 code, lambda start=start, n=n: generate_corpus(list(range(start, start + n)), seed, T, workers))
              for start, n in ((s, min(SHARD_CLIPS, n_clips - s)) for s in range(0, n_clips, SHARD_CLIPS))]
    if len(shards) == 1:
        return shards[0]
    key = {"seed": seed, "T": T, "clips": n_clips}
    path = cache.path("corpus", key, code).with_suffix(".frames")
    shape = (n_clips,) + shards[0].frames.shape[1:]
    if not frames_complete(path, shape):
        write_joined(path, [shard.frames for shard in shards])
    return Corpus(np.memmap(path, dtype=np.uint8, mode="r", shape=shape), np.concatenate([s.states for s in shards]),
                  [c for s in shards for c in s.captions], [m for s in shards for m in s.motions],
                  sum(s.seconds for s in shards))
