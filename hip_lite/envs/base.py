"""What every domain shares: the task/domain interface and a PyBullet tabletop with the robot.

A *domain* (paint-block, ...) samples tasks, writes and parses goal text and builds its
environment. An *environment* is one PyBullet client: it resets to a task, renders 48x64
observations, executes 7-d actions with the paper's semantics, checks success, and (for the
scripted oracle, which may look at privileged simulator state) names the next subgoal and the
tip waypoints that achieve it.
"""
from __future__ import annotations

import abc
import weakref
from dataclasses import dataclass

import numpy as np
from hip_lite.envs.bullet import p

from hip_lite.envs.camera import Camera
from hip_lite.envs.robot import N_JOINTS, XArm6

SPLITS = ("seen", "unseen")
PURPOSES = ("eval", "train")
PHYSICS_HZ = 240
SUBSTEPS = 12            # physics steps per control step (one video frame): 0.05 s of simulated time
TABLE_COLOR = (0.80, 0.74, 0.62, 1.0)


@dataclass(frozen=True)
class Waypoint:
    """A suction-tip target; `suction` is the cup's state on arrival."""
    position: tuple[float, float, float]
    suction: bool


class Domain(abc.ABC):
    """A family of tasks: sampling, goal language and the environment that runs them."""

    name: str
    num_candidates: int          # M, the number of subgoal candidates the LM proposes
    max_subgoals: int            # episode budget in subgoals
    carry_z: float               # the height (m) at which the oracle's cup carries an object
    subgoal_words: tuple[str, ...] = ()   # the subgoal grammar's own words; the rest a subgoal copies from its goal
    starts_partly_done: bool = False      # success() can be above 0 before the robot moves (a floor to show beside it)

    @abc.abstractmethod
    def sample_task(self, rng: np.random.Generator, split: str):
        """One task from the given split."""

    @abc.abstractmethod
    def goal_text(self, task) -> str:
        """The language goal g of a task."""

    @abc.abstractmethod
    def parse_goal(self, text: str):
        """Goal text -> structured goal; raises ValueError naming the valid vocabulary."""

    @abc.abstractmethod
    def task_from_goal(self, text: str, seed: int):
        """A task (random layout from `seed`) whose goal is `text`."""

    @abc.abstractmethod
    def candidate_subgoals(self, goal_text: str) -> list[str]:
        """The subgoals a text-only planner could propose for this goal (negatives for D_classify)."""

    @abc.abstractmethod
    def make_env(self, **kwargs) -> "TabletopEnv":
        """A fresh environment for this domain."""

    @abc.abstractmethod
    def plan_of(self, task) -> list[str]:
        """The task's full subgoal sequence, from the task alone (text; no simulator needed)."""

    def split_of(self, task) -> str:
        """Which split a task belongs to."""
        raise NotImplementedError

    def sample_tasks(self, split: str, n: int, seed: int, purpose: str = "eval") -> list:
        """n tasks from `split`, deterministic in (split, seed, purpose).

        `purpose` ("eval" or "train") gives training data its own random stream, so no evaluation
        seed ever reproduces the exact training tasks (layouts) of the seen split.
        """
        check_split(split)
        rng = np.random.default_rng([seed, SPLITS.index(split), PURPOSES.index(purpose), 7919])
        return [self.sample_task(rng, split) for _ in range(n)]


def words(text: str) -> list[str]:
    """The word tokens of a goal or subgoal (lower case, commas dropped): what parsers and the LM read."""
    return text.lower().replace(",", " ").split()


def check_split(split: str) -> None:
    """Raise ValueError naming the valid splits unless `split` is one."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")


class BulletWorld(abc.ABC):
    """One PyBullet world (`p.DIRECT`): table, xArm6 with suction and a camera; what is on the table is the
    subclass's (a domain's task: `TabletopEnv`; a pretraining corpus scene: `envs.corpus`)."""

    suction_stroke = 0.0   # a rigid cup; domains of the calibrated scene mount a compliant one (hip_lite.core.scene)

    def __init__(self, camera: Camera = Camera(), meshes: bool = False):
        self.camera = camera
        self.meshes = meshes
        self.client = p.connect(p.DIRECT)
        self._finalizer = weakref.finalize(self, p.disconnect, self.client)  # no leaked clients
        self.robot: XArm6 | None = None

    # --- lifecycle ---------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the PyBullet client (also done when the env is garbage collected)."""
        self._finalizer()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def reset_world(self, table_color=TABLE_COLOR) -> None:
        """An empty table and the robot at its rest pose."""
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=c)
        self.table = self.add_box((1.2, 1.4, 0.02), (0.3, 0.0, -0.01), table_color, mass=0.0)
        self.robot = XArm6(c, meshes=self.meshes, suction_stroke=self.suction_stroke)
        self.robot.set_joint_angles(self.home_joints())

    def settle(self, seconds: float = 0.25) -> None:
        """Let the objects come to rest (no control, no frames)."""
        for _ in range(int(PHYSICS_HZ * seconds)):
            p.stepSimulation(physicsClientId=self.client)

    def home_joints(self) -> np.ndarray:
        """The arm's rest pose: tip above the middle of the workspace, pointing down."""
        return self.robot.ik((0.30, 0.0, 0.30), np.zeros(N_JOINTS))

    # --- observation and action ----------------------------------------------------------------
    def observe(self) -> np.ndarray:
        """The current camera image (H, W, 3) uint8."""
        return self.camera.render(self.client)

    def state(self) -> np.ndarray:
        """The 7-d robot state s."""
        return self.robot.state()

    def step(self, action: np.ndarray, render: bool = True) -> np.ndarray | None:
        """Apply a_t: joints move by a_t[:6] (interpolated over the substeps), suction set to a_t[6]."""
        q0 = self.robot.joint_angles()
        q1 = np.clip(q0 + np.asarray(action[:N_JOINTS]), self.robot.lower, self.robot.upper)
        for k in range(1, SUBSTEPS + 1):
            self.robot.drive_to(q0 + (q1 - q0) * k / SUBSTEPS)
            p.stepSimulation(physicsClientId=self.client)
        self.robot.set_joint_angles(q1)  # the arm is kinematic: it ends exactly where commanded
        self.robot.carry()
        self.robot.set_suction(bool(action[N_JOINTS] > 0.5), self.graspable_bodies())
        self.after_step()
        return self.observe() if render else None

    def execute(self, actions: np.ndarray, render: bool = True) -> list[np.ndarray]:
        """Run an open-loop action sequence; returns the observation after each action."""
        frames = [self.step(a, render=render) for a in actions]
        return frames if render else []

    def snapshot(self) -> dict:
        """Everything needed to come back to this moment (used to imagine a rollout, then undo it)."""
        return {"bullet": p.saveState(physicsClientId=self.client), "robot": self.robot.snapshot(),
                "domain": self.domain_state()}

    def restore(self, snap: dict) -> None:
        """Return to a `snapshot` (each snapshot can be restored once)."""
        p.restoreState(snap["bullet"], physicsClientId=self.client)
        p.removeState(snap["bullet"], physicsClientId=self.client)
        self.robot.restore(snap["robot"])
        self.restore_domain_state(snap["domain"])

    def domain_state(self):
        """Domain-specific state that PyBullet does not save (e.g. which blocks are painted)."""
        return None

    def restore_domain_state(self, state) -> None:
        """Inverse of `domain_state`."""

    # --- helpers for building scenes -----------------------------------------------------------
    def add_box(self, size, position, color, mass: float = 0.1, yaw: float = 0.0) -> int:
        """A box body (mass 0: static) with the given full size, colour and yaw."""
        half = [s / 2 for s in size]
        c = self.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=color, physicsClientId=c)
        body = p.createMultiBody(mass, col, vis, position, p.getQuaternionFromEuler((0, 0, yaw)),
                                 physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=c)
        return body

    def add_cylinder(self, radius, height, position, color, mass: float = 0.0) -> int:
        """An upright cylinder body."""
        c = self.client
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=color,
                                  physicsClientId=c)
        return p.createMultiBody(mass, col, vis, position, physicsClientId=c)

    def pose(self, body: int) -> np.ndarray:
        """A body's base position."""
        return np.array(p.getBasePositionAndOrientation(body, physicsClientId=self.client)[0])

    def set_color(self, body: int, color) -> None:
        """Recolour a body's base visual."""
        p.changeVisualShape(body, -1, rgbaColor=color, physicsClientId=self.client)

    @abc.abstractmethod
    def graspable_bodies(self) -> list[int]:
        """Bodies the suction cup may attach to."""

    def after_step(self) -> None:
        """Rules applied after every control step (e.g. a domain's painting)."""


class TabletopEnv(BulletWorld):
    """A domain's world: the table set for one of its tasks, and the task's success, plan and subgoals."""

    def __init__(self, domain: Domain, camera: Camera = Camera(), meshes: bool = False):
        super().__init__(camera, meshes)
        self.domain = domain
        self.task = None

    def reset(self, task) -> np.ndarray:
        """Rebuild the world for `task`; returns the first observation."""
        self.reset_world()
        self.task = task
        self.build_scene(task)
        self.settle()
        return self.observe()

    # --- what each domain provides ---------------------------------------------------------------
    @abc.abstractmethod
    def build_scene(self, task) -> None:
        """Create the task's objects."""

    @abc.abstractmethod
    def success(self) -> float:
        """1.0 if the goal holds (kitchen-tasks: fraction of subtasks done)."""

    def plan(self) -> list[str]:
        """The current task's full subgoal sequence (what an oracle task planner would say)."""
        return self.domain.plan_of(self.task)

    @abc.abstractmethod
    def subgoal_done(self, subgoal: str) -> bool:
        """Whether the effect of `subgoal` already holds in the simulator."""

    @abc.abstractmethod
    def subgoal_waypoints(self, subgoal: str) -> list[Waypoint]:
        """Privileged: the suction-tip waypoints that carry out `subgoal` from the current state."""

    def next_subgoal(self) -> str | None:
        """The first subgoal of the plan whose effect does not hold yet (None when all do)."""
        return next((w for w in self.plan() if not self.subgoal_done(w)), None)
