"""The xArm6 with a suction end effector, drawn with primitive shapes for fast rendering.

The kinematics (joint origins, axes, limits) come from `pybullet_data/xarm/xarm6_robot.urdf`; its
visual meshes are replaced by cylinders because TinyRenderer draws the meshes about ten times
slower (measured in notebook 00 with `benchmarks.render_fps`). Only the suction cup has a collision shape, so the arm never
shoves objects: it touches the world only through suction, as in Ravens.

Robot state s (7-d) = 6 joint angles + suction on/off. The paper's action semantics:
a_t[:6] = s_{t+1}[:6] - s_t[:6] and a_t[6] = s_{t+1}[6].
"""
from __future__ import annotations

import functools
import hashlib
import math
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
from hip_lite.envs.bullet import p
import pybullet_data

from hip_lite.core.cache import atomic_write_bytes

N_JOINTS = 6
STATE_DIM = N_JOINTS + 1
SUCTION_OFFSET = 0.06      # suction-cup tip below the flange (m)
SUCTION_RANGE = 0.012      # "close" attaches the object whose surface is this near the tip (m)
UNDER_CUP = 0.006          # a compliant cup engages a surface this near (m, sideways) the point under its face
DOWN = p.getQuaternionFromEuler((math.pi, 0.0, 0.0))   # tool z-axis pointing at the table
_LINK_COLORS = ("0.92 0.92 0.94 1", "0.55 0.57 0.62 1")  # joint housings, links
# The wrist housing lights up while the vacuum is on, like a suction gripper's status light. Without
# it the state is not observable from one frame: the cup touching a block looks the same when it is
# about to grasp (on) and when it has just released (off), and p_psi predicts states from single frames.
SUCTION_ON_RGBA = (0.55, 1.0, 0.0, 1.0)


def actions_from_states(states: np.ndarray) -> np.ndarray:
    """Paper semantics: a_t[:6] = s_{t+1}[:6] - s_t[:6], a_t[6] = s_{t+1}[6]. (T,7) -> (T-1,7)."""
    states = np.asarray(states, dtype=np.float64)
    actions = np.empty((len(states) - 1, STATE_DIM))
    actions[:, :N_JOINTS] = states[1:, :N_JOINTS] - states[:-1, :N_JOINTS]
    actions[:, N_JOINTS] = states[1:, N_JOINTS]
    return actions


def states_from_actions(s0: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Inverse of `actions_from_states` given the first state. (T-1,7) -> (T,7)."""
    actions = np.asarray(actions, dtype=np.float64)
    states = np.empty((len(actions) + 1, STATE_DIM))
    states[0] = s0
    states[1:, :N_JOINTS] = s0[:N_JOINTS] + np.cumsum(actions[:, :N_JOINTS], axis=0)
    states[1:, N_JOINTS] = actions[:, N_JOINTS]
    return states


def _rpy_aligning_z_to(v: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw that rotates the z-axis onto direction v (cylinders are drawn along z)."""
    v = v / np.linalg.norm(v)
    pitch = math.atan2(math.hypot(v[0], v[1]), v[2])
    yaw = math.atan2(v[1], v[0])
    return 0.0, pitch, yaw


def _visual(link: ET.Element, xyz, rpy, geometry: str, color: str) -> None:
    vis = ET.SubElement(link, "visual")
    ET.SubElement(vis, "origin", xyz=" ".join(f"{c:.5f}" for c in xyz), rpy=" ".join(f"{c:.5f}" for c in rpy))
    ET.SubElement(vis, "geometry").append(ET.fromstring(geometry))
    mat = ET.SubElement(vis, "material", name="m" + color.replace(" ", "_").replace(".", ""))
    ET.SubElement(mat, "color", rgba=color)


def primitive_urdf_text() -> str:
    """The xArm6 URDF with mesh visuals replaced by primitives and a suction cup added to link6."""
    tree = ET.parse(Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_robot.urdf")
    robot = tree.getroot()
    child_offset = {}  # link name -> origin of its child joint, in the link's frame
    for joint in robot.findall("joint"):
        origin = joint.find("origin")
        xyz = np.array([float(c) for c in origin.get("xyz").split()]) if origin is not None else np.zeros(3)
        child_offset[joint.find("parent").get("link")] = xyz
    for link in robot.findall("link"):
        for tag in ("visual", "collision"):
            for element in link.findall(tag):
                link.remove(element)
        name = link.get("name")
        if name == "world":
            continue
        housing = '<cylinder radius="0.045" length="0.09"/>' if name != "link_base" else \
            '<cylinder radius="0.07" length="0.03"/>'
        _visual(link, (0, 0, 0), (0, 0, 0), housing, _LINK_COLORS[0])
        offset = child_offset.get(name, np.zeros(3))
        if np.linalg.norm(offset) > 0.03:
            _visual(link, offset / 2, _rpy_aligning_z_to(offset),
                    f'<cylinder radius="0.032" length="{np.linalg.norm(offset):.5f}"/>', _LINK_COLORS[1])
    _add_suction_cup(robot)
    return ET.tostring(robot, encoding="unicode")


def _add_suction_cup(robot: ET.Element) -> None:
    cup = ET.SubElement(robot, "link", name="suction_cup")
    inertial = ET.SubElement(cup, "inertial")
    ET.SubElement(inertial, "mass", value="0.05")
    ET.SubElement(inertial, "inertia", ixx="1e-5", iyy="1e-5", izz="1e-5", ixy="0", ixz="0", iyz="0")
    _visual(cup, (0, 0, -SUCTION_OFFSET / 2), (0, 0, 0),
            f'<cylinder radius="0.012" length="{SUCTION_OFFSET:.4f}"/>', "0.15 0.15 0.17 1")
    col = ET.SubElement(cup, "collision")
    ET.SubElement(col, "origin", xyz="0 0 -0.005", rpy="0 0 0")
    ET.SubElement(ET.SubElement(col, "geometry"), "cylinder", radius="0.01", length="0.01")
    joint = ET.SubElement(robot, "joint", name="suction_joint", type="fixed")
    ET.SubElement(joint, "parent", link="link6")
    ET.SubElement(joint, "child", link="suction_cup")
    ET.SubElement(joint, "origin", xyz=f"0 0 {SUCTION_OFFSET:.4f}", rpy="0 0 0")  # frame at the cup's tip


@functools.lru_cache(maxsize=1)
def primitive_urdf_path() -> Path:
    """Write the primitive URDF once per content hash into the temp dir and return its path."""
    text = primitive_urdf_text()
    path = Path(tempfile.gettempdir()) / f"hip_lite_xarm6_{hashlib.sha256(text.encode()).hexdigest()[:10]}.urdf"
    if not path.exists():
        atomic_write_bytes(path, text.encode())
    return path


class XArm6:
    """The robot inside one PyBullet client: joint state, IK, suction."""

    def __init__(self, client: int, base_position=(0.0, 0.0, 0.0), meshes: bool = False,
                 suction_stroke: float = 0.0):
        """`suction_stroke` > 0: the cup rides on a compliant plunger (a bellows cup or a spring-loaded level
        compensator) and also engages a surface up to that far below its face."""
        self.client = client
        self.suction_stroke = suction_stroke
        if meshes:  # the original meshes, kept only to measure rendering speed against
            p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
            urdf = str(Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_robot.urdf")
        else:
            urdf = str(primitive_urdf_path())
        self.body = p.loadURDF(urdf, base_position, useFixedBase=True, physicsClientId=client)
        names = {p.getJointInfo(self.body, j, physicsClientId=client)[1].decode(): j
                 for j in range(p.getNumJoints(self.body, physicsClientId=client))}
        self.joints = [names[f"joint{i}"] for i in range(1, N_JOINTS + 1)]
        self.tip = names.get("suction_joint", self.joints[-1])
        info = [p.getJointInfo(self.body, j, physicsClientId=client) for j in self.joints]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        self.suction_on = False
        self._grasp: tuple[int, int, int] | None = None  # (constraint id, body, link)
        self._wrist = self.joints[-1]                    # link6, whose housing shows the suction state

    # --- state -------------------------------------------------------------------------------
    def joint_angles(self) -> np.ndarray:
        """The 6 joint angles (rad)."""
        return np.array([p.getJointState(self.body, j, physicsClientId=self.client)[0] for j in self.joints])

    def state(self) -> np.ndarray:
        """s = (6 joint angles, suction on/off)."""
        return np.append(self.joint_angles(), float(self.suction_on))

    def set_joint_angles(self, q: np.ndarray) -> None:
        """Teleport the joints to q (no physics step)."""
        for j, angle in zip(self.joints, q):
            p.resetJointState(self.body, j, float(angle), 0.0, physicsClientId=self.client)

    def drive_to(self, q: np.ndarray) -> None:
        """Teleport the joints to q and hold them there with stiff motors during the next physics step."""
        self.set_joint_angles(q)
        p.setJointMotorControlArray(self.body, self.joints, p.POSITION_CONTROL, targetPositions=list(q),
                                    forces=[500.0] * N_JOINTS, physicsClientId=self.client)
        self.carry()

    def carry(self) -> None:
        """Keep a held free object rigidly at the cup (a teleported arm outruns any constraint).

        Articulated links (drawers, doors) are not teleported: the fixed constraint drags them
        along their joints.
        """
        if self._grasp is None or self._grasp[2] != -1:
            return
        body = self._grasp[1]
        tip_pos, tip_orn = self.tip_pose()
        pos, orn = p.multiplyTransforms(tip_pos, tip_orn, *self._grasp_offset)
        p.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=self.client)
        if self.suction_stroke > 0 and (depth := self._pressed_into(body)) > 0:   # the plunger gives way
            pos = (pos[0], pos[1], pos[2] + min(depth, self.suction_stroke))
            p.resetBasePositionAndOrientation(body, pos, orn, physicsClientId=self.client)
        p.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0), physicsClientId=self.client)

    def _pressed_into(self, held: int) -> float:
        """How deep (m) the held object sits in a surface under it: what a compliant cup's plunger takes up."""
        depth = 0.0
        for other in range(p.getNumBodies(physicsClientId=self.client)):
            body = p.getBodyUniqueId(other, physicsClientId=self.client)
            if body in (held, self.body):
                continue
            for point in p.getClosestPoints(held, body, 0.0, physicsClientId=self.client):
                if point[8] < 0 and abs(point[7][2]) > 0.7:      # penetrating, across a (near) horizontal face
                    depth = max(depth, -point[8])
        return depth

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position and orientation (quaternion) of the suction cup's tip."""
        link = p.getLinkState(self.body, self.tip, computeForwardKinematics=True, physicsClientId=self.client)
        return np.array(link[4]), np.array(link[5])

    # --- inverse kinematics ------------------------------------------------------------------
    def ik(self, position, seed_q: np.ndarray, orientation=DOWN, iterations: int = 4) -> np.ndarray:
        """Joint angles putting the suction tip at `position`, pointing down, starting from `seed_q`.

        Restores the current joint angles afterwards, so planning never moves the robot.
        """
        saved = self.joint_angles()
        q = np.asarray(seed_q, dtype=np.float64)
        for _ in range(iterations):  # PyBullet's IK starts from the current pose: refine from the last result
            self.set_joint_angles(q)
            q = np.array(p.calculateInverseKinematics(
                self.body, self.tip, position, orientation, lowerLimits=list(self.lower),
                upperLimits=list(self.upper), jointRanges=list(self.upper - self.lower),
                restPoses=list(q), maxNumIterations=100, residualThreshold=1e-5,
                physicsClientId=self.client))[:N_JOINTS]
        q = np.clip(q, self.lower, self.upper)
        self.set_joint_angles(saved)
        return q

    def fk_tip(self, q: np.ndarray) -> np.ndarray:
        """Tip position for joint angles q (restores the current pose)."""
        saved = self.joint_angles()
        self.set_joint_angles(q)
        pos = self.tip_pose()[0]
        self.set_joint_angles(saved)
        return pos

    # --- suction -----------------------------------------------------------------------------
    def grasped(self) -> tuple[int, int] | None:
        """(body, link) held by suction, or None."""
        return None if self._grasp is None else self._grasp[1:]

    def set_suction(self, on: bool, candidates: list[int]) -> None:
        """Suction on: attach the nearest candidate in reach (retried every step while nothing is held); off: release."""
        if on and self._grasp is None:  # vacuum on and nothing held: grip whatever touches the cup
            self._set_vacuum(True)
            self._attach(candidates)
        elif not on and self.suction_on:
            self._set_vacuum(False)
            if self._grasp is not None:
                p.removeConstraint(self._grasp[0], physicsClientId=self.client)
                self._grasp = None

    def snapshot(self) -> tuple:
        """The suction state (the joints are saved with the PyBullet state)."""
        return self.suction_on, None if self._grasp is None else (self._grasp[1], self._grasp[2], self._grasp_offset)

    def restore(self, snap: tuple) -> None:
        """Undo suction changes since `snapshot` (call after restoring the PyBullet state)."""
        if self._grasp is not None:
            p.removeConstraint(self._grasp[0], physicsClientId=self.client)
            self._grasp = None
        self._set_vacuum(snap[0])
        grasp = snap[1]
        if grasp is not None:
            body, link, (rel_pos, rel_orn) = grasp
            self._constrain(body, link, rel_pos, rel_orn)

    def _set_vacuum(self, on: bool) -> None:
        if on != self.suction_on:
            rgba = SUCTION_ON_RGBA if on else tuple(float(c) for c in _LINK_COLORS[0].split())
            p.changeVisualShape(self.body, self._wrist, rgbaColor=rgba, physicsClientId=self.client)
        self.suction_on = on

    def _attach(self, candidates: list[int]) -> None:
        best = None
        for body in candidates:
            for point in p.getClosestPoints(self.body, body, max(SUCTION_RANGE, self.suction_stroke),
                                            linkIndexA=self.tip, physicsClientId=self.client):
                if self._in_reach(point) and (best is None or point[8] < best[8]):
                    best = point
        if best is None:
            return  # suction on, nothing in reach: like a real cup sucking air
        body, link = best[2], best[4]
        tip_pos, tip_orn = self.tip_pose()
        if link == -1:
            obj_pos, obj_orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        else:
            obj_pos, obj_orn = p.getLinkState(body, link, physicsClientId=self.client)[4:6]
        if self.suction_stroke > 0 and link == -1 and best[8] < 0:
            # a cup pressed into the object: held where the extended plunger will carry it (`carry` lifts it
            # back out of whatever it rests on while the plunger is still pressed in)
            obj_pos = (obj_pos[0], obj_pos[1], obj_pos[2] + max(best[8], -self.suction_stroke))
        inv_pos, inv_orn = p.invertTransform(tip_pos, tip_orn)
        self._constrain(body, link, *p.multiplyTransforms(inv_pos, inv_orn, obj_pos, obj_orn))

    def _in_reach(self, point) -> bool:
        """Touching the cup, or (compliant cup) a surface right under its face within the plunger's stroke."""
        if point[8] <= SUCTION_RANGE:
            return True
        on_cup, on_object = np.array(point[5]), np.array(point[6])
        return bool(point[8] <= self.suction_stroke and on_object[2] < on_cup[2]
                    and np.linalg.norm(on_object[:2] - on_cup[:2]) <= UNDER_CUP)

    def _constrain(self, body: int, link: int, rel_pos, rel_orn) -> None:
        constraint = p.createConstraint(self.body, self.tip, body, link, p.JOINT_FIXED, (0, 0, 0),
                                        parentFramePosition=rel_pos, childFramePosition=(0, 0, 0),
                                        parentFrameOrientation=rel_orn, physicsClientId=self.client)
        p.changeConstraint(constraint, maxForce=500, physicsClientId=self.client)
        self._grasp = (constraint, body, link)
        self._grasp_offset = (rel_pos, rel_orn)
