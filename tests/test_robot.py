import numpy as np
import pytest

from hip_lite.envs.bullet import p
from hip_lite.envs.robot import XArm6, actions_from_states, states_from_actions


def test_action_state_round_trip():
    rng = np.random.default_rng(0)
    states = np.concatenate([rng.normal(size=(16, 6)), rng.integers(0, 2, (16, 1))], axis=1)
    actions = actions_from_states(states)
    assert actions.shape == (15, 7)
    np.testing.assert_allclose(actions[:, :6], states[1:, :6] - states[:-1, :6])
    np.testing.assert_array_equal(actions[:, 6], states[1:, 6])
    np.testing.assert_allclose(states_from_actions(states[0], actions), states)


def test_step_applies_paper_action_semantics(paint_block, paint_env):
    paint_env.reset(paint_block.sample_tasks("seen", 1, 0)[0])
    s0 = paint_env.state()
    action = np.array([0.05, -0.03, 0.04, 0.0, 0.02, -0.05, 0.0])
    paint_env.step(action, render=False)
    s1 = paint_env.state()
    np.testing.assert_allclose(s1[:6] - s0[:6], action[:6], atol=1e-6)
    assert s1[6] == action[6]


def test_suction_action_grips_when_the_cup_reaches_a_block(paint_block, paint_env):
    """a_t[6] = 1 turns the vacuum on; it grips as soon as the cup touches a block, and 0 releases."""
    paint_env.reset(paint_block.sample_tasks("seen", 1, 0)[0])
    robot = paint_env.robot
    block = paint_env.graspable_bodies()[0]
    pos = paint_env.pose(block)
    above = robot.ik((pos[0], pos[1], 0.12), robot.joint_angles())
    touch = robot.ik((pos[0], pos[1], pos[2] + 0.021), above)
    paint_env.step(np.append(above - robot.joint_angles(), 1.0), render=False)
    assert paint_env.state()[6] == 1.0 and robot.grasped() is None          # vacuum on, out of reach
    paint_env.step(np.append(touch - robot.joint_angles(), 1.0), render=False)
    assert robot.grasped() == (block, -1)                                    # touched: gripped
    paint_env.step(np.append(above - robot.joint_angles(), 1.0), render=False)
    assert paint_env.pose(block)[2] > pos[2] + 0.05                          # carried up
    paint_env.step(np.zeros(7), render=False)
    assert robot.grasped() is None and paint_env.state()[6] == 0.0


@pytest.mark.parametrize("seed", [0, 1])
def test_primitive_arm_has_the_mesh_arm_kinematics(seed):
    """The primitive URDF only changes visuals: link6 poses agree with the original for random q."""
    c = p.connect(p.DIRECT)
    try:
        prim, mesh = XArm6(c), XArm6(c, meshes=True)
        rng = np.random.default_rng(seed)
        for _ in range(5):
            q = rng.uniform(np.maximum(prim.lower, -2), np.minimum(prim.upper, 2))
            prim.set_joint_angles(q)
            mesh.set_joint_angles(q)
            a = p.getLinkState(prim.body, prim.joints[-1], computeForwardKinematics=True, physicsClientId=c)[4]
            b = p.getLinkState(mesh.body, mesh.joints[-1], computeForwardKinematics=True, physicsClientId=c)[4]
            np.testing.assert_allclose(a, b, atol=1e-6)
    finally:
        p.disconnect(c)


def test_ik_reaches_the_workspace_corners(paint_env, paint_block):
    paint_env.reset(paint_block.sample_tasks("seen", 1, 0)[0])
    robot = paint_env.robot
    for target in [(0.25, -0.27, 0.03), (0.25, 0.27, 0.03), (0.58, -0.27, 0.03), (0.58, 0.27, 0.03)]:
        q = robot.ik(target, robot.joint_angles())
        np.testing.assert_allclose(robot.fk_tip(q), target, atol=3e-3)


def test_the_wrist_shows_the_suction_state(paint_block, paint_env):
    """The state must be visible in one frame: the wrist lights up while the vacuum is on, also after restore."""
    from hip_lite.envs.robot import SUCTION_ON_RGBA

    paint_env.reset(paint_block.sample_tasks("seen", 1, 0)[0])
    robot = paint_env.robot

    def wrist_rgba():
        shapes = p.getVisualShapeData(robot.body, physicsClientId=paint_env.client)
        return [tuple(s[7]) for s in shapes if s[1] == robot.joints[-1]]
    off = wrist_rgba()
    assert off and SUCTION_ON_RGBA not in off
    frame_off = paint_env.observe()
    snap = paint_env.snapshot()
    paint_env.step(np.append(np.zeros(6), 1.0), render=False)
    assert all(np.allclose(c, SUCTION_ON_RGBA) for c in wrist_rgba())
    assert np.abs(paint_env.observe().astype(int) - frame_off).sum() > 0     # and the camera sees it
    paint_env.restore(snap)
    assert np.allclose(wrist_rgba(), off) and np.array_equal(paint_env.observe(), frame_off)
