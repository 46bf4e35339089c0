import itertools
from dataclasses import replace

import numpy as np
import pytest

from hip_lite.envs import kitchen_parts as parts
from hip_lite.envs.bullet import p
from hip_lite.envs.kitchen_tasks import (JOINT_GOALS, KETTLE_MOVED, SUBTASK_SPLITS, SUBTASKS, kitchen_images,
                                         split_of_subtasks)
from hip_lite.envs.oracle import oracle_states
from hip_lite.envs.robot import actions_from_states
from hip_lite.planners import OraclePlanner
from hip_lite.planners.episodes import run_episode

MECHANISMS = [s for s in SUBTASKS if s != "move kettle"]


def _task_with(kitchen, subtasks, completed=None, seed=0):
    """A task with the given subtasks (instances and layout of a sampled task)."""
    return replace(kitchen.sample_tasks("seen", 1, seed)[0], subtasks=tuple(subtasks), completed=completed)


def _set_joint(env, subtask, value):
    m = env.mechanisms[subtask]
    p.resetJointState(m.body, m.joint, value, physicsClientId=env.client)


# --- splits and tasks --------------------------------------------------------------------------
def test_splits_partition_the_35_combinations_and_every_subtask_is_in_both():
    seen, unseen = set(SUBTASK_SPLITS["seen"]), set(SUBTASK_SPLITS["unseen"])
    assert not seen & unseen and len(unseen) == 9
    assert seen | unseen == {frozenset(c) for c in itertools.combinations(SUBTASKS, 4)}
    for split in (seen, unseen):
        assert set().union(*split) == set(SUBTASKS)
    assert split_of_subtasks(SUBTASKS[:4]) == split_of_subtasks(SUBTASKS[:4][::-1])


def test_sampled_splits_are_disjoint_in_subtask_combinations(kitchen):
    combos = {s: {frozenset(t.subtasks) for t in kitchen.sample_tasks(s, 300, 3)} for s in ("seen", "unseen")}
    assert not combos["seen"] & combos["unseen"] and len(combos["unseen"]) == 9
    for split in ("seen", "unseen"):
        assert all(kitchen.split_of(t) == split for t in kitchen.sample_tasks(split, 100, 4))


def test_task_sampling_is_deterministic(kitchen):
    assert kitchen.sample_tasks("unseen", 20, 5) == kitchen.sample_tasks("unseen", 20, 5)
    assert kitchen.sample_tasks("unseen", 20, 5) != kitchen.sample_tasks("unseen", 20, 6)


def test_tasks_pick_4_subtasks_and_half_start_with_one_done(kitchen):
    tasks = kitchen.sample_tasks("seen", 400, 1)
    for task in tasks:
        assert len(set(task.subtasks)) == 4 and set(task.subtasks) <= set(SUBTASKS)
        assert task.completed is None or task.completed in task.subtasks
        plan = kitchen.plan_of(task)
        assert task.completed not in plan and len(plan) == 4 - (task.completed is not None)
    assert abs(np.mean([t.completed is not None for t in tasks]) - 0.5) < 0.08
    assert {t.microwave for t in tasks} == {0, 1, 2} and {t.kettle for t in tasks} == {0, 1, 2, 3}
    assert all({t.textures[i] for t in tasks} == {0, 1, 2} for i in range(3))


# --- language ----------------------------------------------------------------------------------
def test_goal_round_trip(kitchen):
    for task in kitchen.sample_tasks("unseen", 100, 0):
        goal = kitchen.goal_text(task)
        assert kitchen.parse_goal(goal) == task.subtasks
        assert kitchen.task_from_goal(goal, 7).subtasks == task.subtasks
    assert kitchen.goal_text(_task_with(kitchen, ("open microwave", "move kettle", "turn on light", "open left drawer"))) \
        == "open microwave, move kettle, turn on light, and open left drawer"


@pytest.mark.parametrize("goal, needle", [
    ("open microwave, move kettle, turn on light, and open upper drawer", "unknown word.*'upper'.*valid subtasks: open microwave"),
    ("open microwave, move kettle, turn on light, and boil water", "valid subtasks: open microwave, move kettle"),
    ("open kettle, move microwave, turn on light, and open left drawer", "unknown subtask.*valid subtasks"),
    ("open microwave, move kettle, and turn on light", "4 different subtasks"),
    ("open microwave, move kettle, open microwave, and turn on light", "4 different subtasks"),
])
def test_bad_goals_raise_with_vocabulary(kitchen, goal, needle):
    with pytest.raises(ValueError, match=needle):
        kitchen.parse_goal(goal)


def test_subgoal_round_trip_and_candidate_pool(kitchen):
    for task in kitchen.sample_tasks("seen", 50, 2):
        pool = kitchen.candidate_subgoals(kitchen.goal_text(task))
        assert set(kitchen.plan_of(task)) <= set(pool) and len(pool) == kitchen.num_candidates == 4
        assert all(kitchen.parse_subgoal(w) == w for w in pool)


@pytest.mark.parametrize("subgoal", ["open oven", "turn knob", "open microwave and move kettle", "close left drawer"])
def test_malformed_subgoals_raise_with_vocabulary(kitchen, subgoal):
    with pytest.raises(ValueError, match="malformed.*valid subtasks: open microwave"):
        kitchen.parse_subgoal(subgoal)


# --- simulator ---------------------------------------------------------------------------------
def test_observation_is_48x64_and_only_the_completed_subtask_holds_at_the_start(kitchen, kitchen_env):
    for task in kitchen.sample_tasks("unseen", 8, 4):
        obs = kitchen_env.reset(task)
        assert obs.shape == (48, 64, 3) and obs.dtype == np.uint8
        assert kitchen_env.success() == (0.25 if task.completed else 0.0)
        assert kitchen_env.next_subgoal() == kitchen.plan_of(task)[0]


@pytest.mark.parametrize("completed", SUBTASKS)
def test_an_already_completed_subtask_is_done_without_the_robot_and_not_planned(kitchen, kitchen_env, completed):
    others = [s for s in SUBTASKS if s != completed][:3]
    task = _task_with(kitchen, (completed, *others), completed)
    kitchen_env.reset(task)
    state = kitchen_env.state()
    assert kitchen_env.subgoal_done(completed) and kitchen_env.success() == 0.25
    assert completed not in kitchen.plan_of(task) and kitchen_env.next_subgoal() == others[0]
    for _ in range(5):                                # it stays done while the robot stands still
        kitchen_env.step(np.zeros(7))
    assert kitchen_env.subgoal_done(completed) and np.allclose(kitchen_env.state(), state)


def test_the_kitchen_is_in_view(kitchen, kitchen_env):
    for task in kitchen.sample_tasks("seen", 6, 2):
        kitchen_env.reset(task)
        points = [kitchen_env.pose(kitchen_env.kettle), [*kitchen_env.kettle_target, 0.0]]
        for subtask in MECHANISMS:
            _set_joint(kitchen_env, subtask, JOINT_GOALS[kitchen_env.mechanisms[subtask].kind][0])
            points += kitchen_env._handle_path(kitchen_env.mechanisms[subtask])
        for point in points:
            col, row = kitchen_env.camera.project(point)
            assert 1 <= col <= 63 and 1 <= row <= 47, point


def _run_subgoal(env, subgoal):
    """Execute the oracle's actions for `subgoal`, returning the subgoal's joint value after every step."""
    actions = actions_from_states(oracle_states(env, subgoal, 16))
    values, held = [], set()
    for action in actions:
        env.step(action, render=False)
        values.append(env.joint_value(subgoal))
        held.add(env.robot.grasped())
    return values, held


@pytest.mark.parametrize("subtask", MECHANISMS)
def test_the_oracle_moves_joints_by_dragging_handles(kitchen, kitchen_env, monkeypatch, subtask):
    kitchen_env.reset(_task_with(kitchen, (subtask, *[s for s in SUBTASKS if s != subtask][:3])))
    m = kitchen_env.mechanisms[subtask]
    teleported = []
    reset_joint = p.resetJointState
    monkeypatch.setattr(p, "resetJointState", lambda body, *a, **k: (teleported.append(body), reset_joint(body, *a, **k)))
    values, held = _run_subgoal(kitchen_env, subtask)
    assert m.body not in teleported                   # only the arm was teleported
    assert (m.body, m.handle) in held                 # the cup gripped the handle link
    goal, threshold = JOINT_GOALS[m.kind]
    assert values[0] < 0.02 and values[-1] > threshold and abs(values[-1] - goal) < 0.15 * goal
    moving = [v for v in values if 0.05 * goal < v < 0.9 * goal]
    assert len(moving) >= 2 and np.all(np.diff(values) > -0.01 * goal)   # it moved gradually, never back
    for _ in range(10):                               # released, it stays put (joint friction)
        kitchen_env.step(np.zeros(7), render=False)
    assert abs(kitchen_env.joint_value(subtask) - values[-1]) < 0.02 * goal
    assert kitchen_env.subgoal_done(subtask)


@pytest.mark.parametrize("subtask", MECHANISMS)
def test_a_mechanism_moved_only_a_little_is_not_done(kitchen, kitchen_env, subtask):
    kitchen_env.reset(_task_with(kitchen, (subtask, *[s for s in SUBTASKS if s != subtask][:3])))
    goal, threshold = JOINT_GOALS[kitchen_env.mechanisms[subtask].kind]
    for value, done in ((0.3 * goal, False), (0.95 * threshold, False), (1.05 * threshold, True)):
        _set_joint(kitchen_env, subtask, value)
        kitchen_env.step(np.zeros(7))
        assert kitchen_env.subgoal_done(subtask) == done, (subtask, value)


def test_light_follows_the_switch_and_snapshot_restores_the_lamp(kitchen, kitchen_env):
    kitchen_env.reset(_task_with(kitchen, ("turn on light", "move kettle", "open microwave", "turn top knob")))
    snap = kitchen_env.snapshot()
    _set_joint(kitchen_env, "turn on light", JOINT_GOALS["switch"][0])
    kitchen_env.step(np.zeros(7))
    assert kitchen_env.lamp_on
    shade = p.getVisualShapeData(kitchen_env.cabinet.body, physicsClientId=kitchen_env.client)
    assert any(tuple(row[7]) == parts.LAMP_ON for row in shade)
    kitchen_env.restore(snap)
    assert not kitchen_env.lamp_on and not kitchen_env.subgoal_done("turn on light")


@pytest.mark.parametrize("where", ["near", "lifted", "held"])
def test_kettle_near_its_spot_lifted_or_held_is_not_moved(kitchen, kitchen_env, where):
    env = kitchen_env
    env.reset(_task_with(kitchen, ("move kettle", "open microwave", "turn top knob", "turn on light")))
    side = -1.0 if env.spot[1] >= 0 else 1.0
    away = (*(env.spot + [0.0, side * (KETTLE_MOVED + 0.03)]), 0.0)
    start = {"near": (*(env.spot + [0.0, side * 0.6 * KETTLE_MOVED]), 0.0), "lifted": (*away[:2], 0.05), "held": away}
    p.resetBasePositionAndOrientation(env.kettle, start[where], (0, 0, 0, 1), physicsClientId=env.client)
    if where == "held":                               # the cup on the lid, vacuum on
        env.robot.set_joint_angles(env.robot.ik((*away[:2], env.kettle_kind.lid + 0.002), env.robot.joint_angles()))
        env.robot.set_suction(True, env.graspable_bodies())
        assert env.robot.grasped() == (env.kettle, -1)
    assert not env.subgoal_done("move kettle")
    env.robot.set_suction(False, [])
    p.resetBasePositionAndOrientation(env.kettle, away, (0, 0, 0, 1), physicsClientId=env.client)
    assert env.subgoal_done("move kettle")


@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_oracle_solves_tasks_and_leaves_the_rest_alone(kitchen, kitchen_env, split):
    for task in kitchen.sample_tasks(split, 3, 11):
        result = run_episode(kitchen, kitchen_env, OraclePlanner(), task)
        assert result.success == 1.0, result.goal
        assert result.subgoals == kitchen.plan_of(task)
        for subtask in set(MECHANISMS) - set(task.subtasks):
            assert abs(kitchen_env.joint_value(subtask)) < 1e-3, subtask
        if "move kettle" not in task.subtasks:
            assert np.linalg.norm(kitchen_env.pose(kitchen_env.kettle)[:2] - kitchen_env.spot) < 0.01


def test_every_proposable_subgoal_is_executable(kitchen, kitchen_env):
    for task in kitchen.sample_tasks("unseen", 3, 3):
        kitchen_env.reset(task)
        for subgoal in kitchen.candidate_subgoals(kitchen.goal_text(task)):
            assert len(oracle_states(kitchen_env, subgoal, 16)) == 16


def test_kitchen_images_show_every_instance_and_texture():
    images, names = kitchen_images()
    assert images.shape == (16, 48, 64, 3) and images.dtype == np.uint8 and len(names) == 16
    assert len({n.split(" (")[0] for n in names}) == 16
    for a, b in itertools.combinations(images, 2):
        assert np.abs(a.astype(int) - b).sum() > 0
    assert len(parts.MICROWAVES) == 3 and len(parts.KETTLES) == 4


def test_dataset_generation(kitchen):
    from hip_lite.envs.datasets import DatasetConfig, generate_dataset

    data = generate_dataset(DatasetConfig("kitchen-tasks", 4))
    tasks = kitchen.sample_tasks("seen", 4, 0, purpose="train")
    per_task = [len(kitchen.plan_of(t)) for t in tasks]
    assert np.bincount(data.task_index).tolist() == per_task and set(per_task) <= {3, 4}
    assert data.frames.shape == (sum(per_task), 16, 48, 64, 3) and data.frames.dtype == np.uint8
    assert all(len(c) == kitchen.num_candidates for c in data.candidates)
    assert [c[label] for c, label in zip(data.candidates, data.labels)] == data.subgoals


def test_doing_nothing_scores_the_subtasks_that_start_done(kitchen):
    """The floor beside kitchen-tasks' success: the subtask that may start done counts, 1/4 each; on
    paint-block nothing holds at the start."""
    from hip_lite.planners.evaluation import do_nothing_success
    tasks = kitchen.sample_tasks("unseen", 16, 3)
    expected = np.mean([0.25 if t.completed else 0.0 for t in tasks])
    assert 0 < expected < 0.25
    assert do_nothing_success("kitchen-tasks", "unseen", 16, seed=3) == pytest.approx(expected)
    assert do_nothing_success("paint-block", "unseen", 4, seed=3) == 0.0
