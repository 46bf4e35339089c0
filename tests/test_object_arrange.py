import itertools
import re

import numpy as np
import pytest

from hip_lite.envs import object_catalogue as cat
from hip_lite.envs.bullet import p
from hip_lite.envs.object_arrange import BOX_FLOOR, DIRTY, catalogue_images, split_of_targets
from hip_lite.planners import OraclePlanner
from hip_lite.planners.episodes import run_episode


def _put(env, name, xy, z_above_floor=0.0):
    """Teleport an object, at rest, to stand on the box floor level at `xy` (plus a lift)."""
    z = BOX_FLOOR + cat.half_extents(name)[2] + z_above_floor
    p.resetBasePositionAndOrientation(env.body_of[name], (*xy, z), (0, 0, 0, 1), physicsClientId=env.client)
    p.resetBaseVelocity(env.body_of[name], (0, 0, 0), (0, 0, 0), physicsClientId=env.client)


def _solve_by_hand(env, task):
    """Every target clean in its own brown-box slot."""
    env.restore_domain_state(frozenset())
    for name, slot in zip(task.targets, env.slots()):
        _put(env, name, slot)


# --- catalogue ---------------------------------------------------------------------------------
def test_catalogue_has_55_unique_lower_case_names_and_graspable_sizes():
    assert len(cat.NAMES) == 55 and len(set(cat.NAMES)) == 55
    for name in cat.NAMES:
        assert re.fullmatch(r"[a-z]+( [a-z]+)*", name), name
        assert not {"place", "in", "box", "and"} & set(name.split()), name
        size = 2 * cat.half_extents(name)
        assert 0.03 * cat.SCALE <= size.max() <= 0.06 * cat.SCALE ** 2 + 1e-9, (name, size)
    # the calibrated scene's known defect: the six meshes drawn at the default extent are scaled twice (MAX_EXTENT
    # already carries the scale); every calibrated object-arrange model was trained with them so
    oversized = [n for n in cat.NAMES if (2 * cat.half_extents(n))[:2].max() > cat.MAX_EXTENT + 1e-9]
    assert len(oversized) == (6 if cat.SCALE != 1.0 else 0), oversized
    assert all((2 * cat.half_extents(n))[:2].max() <= cat.MAX_EXTENT * cat.SCALE + 1e-9 for n in oversized)


def test_no_clean_object_is_the_colour_of_dirt():
    for kind in cat.CATALOGUE:
        for part in kind.parts:
            assert np.linalg.norm(np.array(cat.PALETTE[part.color]) - DIRTY[:3]) > 0.4, kind.name


def test_catalogue_images_show_every_category_and_dirt_changes_them():
    clean, names = catalogue_images()
    dirty, _ = catalogue_images(dirty=True)
    assert names == list(cat.NAMES) and clean.shape == (55, 48, 64, 3) and clean.dtype == np.uint8
    background = clean[:, 0, 0]
    assert all((np.abs(im.astype(int) - bg).sum(-1) > 60).sum() > 30 for im, bg in zip(clean, background))
    assert all(np.abs(c.astype(int) - d).sum() > 0 for c, d in zip(clean, dirty))


# --- splits and tasks --------------------------------------------------------------------------
def test_splits_partition_all_target_combinations_and_every_category_is_in_both():
    unseen, categories = 0, {"seen": set(), "unseen": set()}
    for combo in itertools.combinations(cat.NAMES, 4):
        split = split_of_targets(combo)
        unseen += split == "unseen"
        categories[split].update(combo)
    assert abs(unseen / 341055 - 0.25) < 0.01       # C(55, 4) = 341055
    assert categories["seen"] == categories["unseen"] == set(cat.NAMES)
    assert split_of_targets(("toy car", "bunny", "cake", "stone")) == split_of_targets(("stone", "cake", "bunny", "toy car"))


def test_sampled_splits_are_disjoint_in_target_combinations(arrange):
    combos = {s: {frozenset(t.targets) for t in arrange.sample_tasks(s, 300, 3)} for s in ("seen", "unseen")}
    assert not combos["seen"] & combos["unseen"]
    for split in ("seen", "unseen"):
        assert all(arrange.split_of(t) == split for t in arrange.sample_tasks(split, 100, 4))


def test_task_sampling_is_deterministic(arrange):
    assert arrange.sample_tasks("unseen", 20, 5) == arrange.sample_tasks("unseen", 20, 5)
    assert arrange.sample_tasks("unseen", 20, 5) != arrange.sample_tasks("unseen", 20, 6)


def test_tasks_draw_7_objects_with_3_distractors_and_one_dirty_target(arrange):
    lengths = set()
    for task in arrange.sample_tasks("seen", 200, 1):
        assert len(set(task.targets) | set(task.distractors)) == 7 and len(task.distractors) == 3
        assert task.dirty in task.targets and task.dirty not in task.preplaced
        assert set(task.preplaced) <= set(task.targets)
        plan = arrange.plan_of(task)
        assert not any(d in w for d in task.distractors for w in plan)
        lengths.add(len(plan))
    assert lengths == {3, 4, 5}


# --- language ----------------------------------------------------------------------------------
def test_goal_round_trip(arrange):
    for task in arrange.sample_tasks("unseen", 100, 0):
        goal = arrange.goal_text(task)
        assert arrange.parse_goal(goal) == task.targets
        assert arrange.task_from_goal(goal, 7).targets == task.targets
        assert not set(arrange.parse_goal(goal)) & set(task.distractors)


@pytest.mark.parametrize("goal, needle", [
    ("place red mug, toy car, green cylinder, and unicorn in brown box", "valid objects: rubber duck, red mug"),
    ("place red mug, toy car, green cylinder, and red car in brown box", "unknown object"),
    ("put red mug, toy car, green cylinder, and bunny in brown box", "valid objects"),
    ("place red mug, toy car, green cylinder, and bunny in blue box", "grammar"),
    ("place red mug, toy car, and bunny in brown box", "4 different objects"),
    ("place red mug, toy car, bunny, and bunny in brown box", "4 different objects"),
])
def test_bad_goals_raise_with_vocabulary(arrange, goal, needle):
    with pytest.raises(ValueError, match=needle):
        arrange.parse_goal(goal)


def test_subgoal_round_trip_and_candidate_pool(arrange):
    for task in arrange.sample_tasks("seen", 50, 2):
        pool = arrange.candidate_subgoals(arrange.goal_text(task))
        assert set(arrange.plan_of(task)) <= set(pool) and len(pool) == 8 >= arrange.num_candidates
        for subgoal in pool:
            name, box = arrange.parse_subgoal(subgoal)
            assert f"place {name} in {box} box" == subgoal


@pytest.mark.parametrize("subgoal", ["place unicorn in brown box", "place toy car in red box", "clean toy car",
                                     "place toy car on bunny"])
def test_malformed_subgoals_raise_with_vocabulary(arrange, subgoal):
    with pytest.raises(ValueError, match="malformed.*valid objects: rubber duck"):
        arrange.parse_subgoal(subgoal)


# --- simulator ---------------------------------------------------------------------------------
def test_observation_is_48x64_and_nothing_is_solved_at_the_start(arrange, arrange_env):
    for task in arrange.sample_tasks("unseen", 8, 4):
        obs = arrange_env.reset(task)
        assert obs.shape == (48, 64, 3) and obs.dtype == np.uint8
        assert arrange_env.success() == 0.0
        assert arrange_env.next_subgoal() == arrange.plan_of(task)[0]
        assert all(arrange_env.resting_in(n, "brown") for n in task.preplaced)


def _close_up_pixels(env, name):
    """The object's pixels in a 96x96 close-up from above (segmentation mask), as (N, 3) floats."""
    pos = env.pose(env.body_of[name])
    view = p.computeViewMatrix(pos + np.array([0.08, 0.0, 0.12]), pos, (0, 0, 1))
    proj = p.computeProjectionMatrixFOV(40, 1.0, 0.01, 2.0)
    _, _, rgba, _, seg = p.getCameraImage(96, 96, view, proj, renderer=p.ER_TINY_RENDERER, physicsClientId=env.client)
    mask = np.asarray(seg).reshape(96, 96) == env.body_of[name]
    return np.asarray(rgba, dtype=float).reshape(96, 96, 4)[mask][:, :3] / 255


def test_dirty_object_is_drawn_yellow_without_texture(arrange, arrange_env):
    task = next(t for t in arrange.sample_tasks("seen", 50, 0) if t.dirty == "sticker cube")
    arrange_env.reset(task)
    dirty = _close_up_pixels(arrange_env, task.dirty)
    rows = p.getVisualShapeData(arrange_env.body_of[task.dirty], physicsClientId=arrange_env.client)
    assert all(tuple(row[7]) == DIRTY for row in rows)
    chroma = dirty / dirty.max(1, keepdims=True)          # shading only scales the colour
    assert len(dirty) > 500 and np.abs(chroma - np.array(DIRTY[:3]) / 0.98).max() < 0.1
    arrange_env.restore_domain_state(frozenset())
    clean = _close_up_pixels(arrange_env, task.dirty)
    assert clean.std(0).mean() > 2 * dirty.std(0).mean()  # the sticker texture is back


def test_dirty_plan_goes_blue_box_then_brown_box(arrange):
    for task in arrange.sample_tasks("seen", 50, 8):
        plan = arrange.plan_of(task)
        i = plan.index(f"place {task.dirty} in blue box")
        assert plan[i + 1] == f"place {task.dirty} in brown box"
        assert sum(task.dirty in w for w in plan) == 2


def test_dirty_object_straight_into_brown_box_does_not_count(arrange, arrange_env):
    task = arrange.sample_tasks("unseen", 1, 3)[0]
    arrange_env.reset(task)
    _solve_by_hand(arrange_env, task)
    assert arrange_env.success() == 1.0
    arrange_env.restore_domain_state(frozenset({task.dirty}))
    assert not arrange_env.subgoal_done(f"place {task.dirty} in brown box")
    assert not arrange_env.subgoal_done(f"place {task.dirty} in blue box")
    assert arrange_env.success() == 0.0
    arrange_env.step(np.zeros(7))                       # resting in the brown box does not clean it
    assert task.dirty in arrange_env.dirty


def test_resting_in_the_blue_box_cleans_and_snapshot_restores_dirt(arrange, arrange_env):
    task = arrange.sample_tasks("seen", 1, 5)[0]
    arrange_env.reset(task)
    snap = arrange_env.snapshot()
    _put(arrange_env, task.dirty, arrange_env.box_xy["blue"])
    arrange_env.step(np.zeros(7))
    assert task.dirty not in arrange_env.dirty and arrange_env.subgoal_done(f"place {task.dirty} in blue box")
    arrange_env.restore(snap)
    assert arrange_env.dirty == {task.dirty}
    assert not arrange_env.subgoal_done(f"place {task.dirty} in blue box")


@pytest.mark.parametrize("miss", ["beside", "floating", "distractor"])
def test_success_check_rejects_near_misses(arrange, arrange_env, miss):
    for task in arrange.sample_tasks("seen", 6, 9):
        arrange_env.reset(task)
        _solve_by_hand(arrange_env, task)
        assert arrange_env.success() == 1.0, arrange.goal_text(task)
        brown, name = arrange_env.box_xy["brown"], task.targets[0]
        if miss == "beside":          # just outside the wall, on the table
            xy = brown + np.array([0.0, 0.08 + 0.008 + cat.half_extents(name)[1] + 0.005])
            _put(arrange_env, name, xy, -BOX_FLOOR)
        elif miss == "floating":      # over its slot, 4 cm up
            _put(arrange_env, name, arrange_env.slots()[0], 0.04)
        else:                         # a distractor in the box's free middle
            _put(arrange_env, task.distractors[0], brown)
        assert arrange_env.success() == 0.0, (arrange.goal_text(task), miss)


@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_oracle_solves_tasks_and_never_moves_distractors(arrange, arrange_env, split):
    for task in arrange.sample_tasks(split, 6, 11):
        arrange_env.reset(task)
        before = {n: arrange_env.pose(arrange_env.body_of[n]) for n in task.distractors}
        result = run_episode(arrange, arrange_env, OraclePlanner(), task)
        assert result.success == 1.0, result.goal
        assert result.subgoals == arrange.plan_of(task)
        for name, pos in before.items():
            assert np.linalg.norm(arrange_env.pose(arrange_env.body_of[name]) - pos) < 1e-3, name


def test_every_proposable_subgoal_is_executable(arrange, arrange_env):
    for task in arrange.sample_tasks("unseen", 4, 3):
        arrange_env.reset(task)
        for subgoal in arrange.candidate_subgoals(arrange.goal_text(task)):
            assert len(arrange_env.subgoal_waypoints(subgoal)) == 6


def test_dataset_generation(arrange):
    from hip_lite.envs.datasets import DatasetConfig, generate_dataset

    data = generate_dataset(DatasetConfig("object-arrange", 4))
    tasks = arrange.sample_tasks("seen", 4, 0, purpose="train")
    per_task = [len(arrange.plan_of(t)) for t in tasks]
    assert np.bincount(data.task_index).tolist() == per_task and set(per_task) <= {3, 4, 5}
    assert data.frames.shape == (sum(per_task), 16, 48, 64, 3) and data.frames.dtype == np.uint8
    assert all(len(c) == arrange.num_candidates for c in data.candidates)
    assert [c[label] for c, label in zip(data.candidates, data.labels)] == data.subgoals


def test_the_labelled_scene_names_every_object_where_it_stands(arrange):
    from hip_lite.report import visualize
    task = arrange.sample_tasks("unseen", 1, 0)[0]
    fig = visualize.labelled_scene(arrange, task)
    labels = {t.get_text(): t.xy for t in fig.axes[1].texts}
    assert set(labels) == {*task.targets, *task.distractors} - {task.dirty} | {f"{task.dirty} (dirty)"}
    large = fig.axes[1].images[0].get_array()
    assert large.shape[:2] == (5 * 48, 5 * 64) and fig.axes[0].images[0].get_array().shape[:2] == (48, 64)
    assert all(0 <= col < 5 * 64 and 0 <= row < 5 * 48 for col, row in labels.values())   # each points into the view
