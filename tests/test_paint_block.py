import itertools

import numpy as np
import pytest

from hip_lite.envs import get_domain
from hip_lite.envs.paint_block import COLOR_SPLITS, COLORS, LEFT
from hip_lite.planners import OraclePlanner
from hip_lite.planners.episodes import run_episode


def test_color_splits_are_disjoint_and_cover_all_triples():
    seen, unseen = COLOR_SPLITS["seen"], COLOR_SPLITS["unseen"]
    assert not seen & unseen
    assert len(seen | unseen) == len(list(itertools.combinations(COLORS, 3)))
    assert len(unseen) == 30


@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_sampled_tasks_stay_in_their_split(paint_block, split):
    tasks = paint_block.sample_tasks(split, 200, seed=3)
    assert all(paint_block.split_of(t) == split for t in tasks)
    assert all(frozenset(t.colors) in COLOR_SPLITS[split] for t in tasks)


def test_task_sampling_is_deterministic(paint_block):
    assert paint_block.sample_tasks("unseen", 20, 5) == paint_block.sample_tasks("unseen", 20, 5)
    assert paint_block.sample_tasks("unseen", 20, 5) != paint_block.sample_tasks("unseen", 20, 6)
    assert paint_block.sample_tasks("seen", 20, 5) != paint_block.sample_tasks("unseen", 20, 5)


def test_goal_round_trip(paint_block):
    for task in paint_block.sample_tasks("seen", 100, 0):
        colors, relations = paint_block.parse_goal(paint_block.goal_text(task))
        assert colors == task.colors and relations == task.relations


def test_the_papers_goal_phrasing_is_the_same_goal(paint_block):
    """The paper's example goal (section 3) leaves out "in brown box,"; it names the same task."""
    paper = "stack pink block on yellow block and place green block right of them"
    assert paint_block.parse_goal(paper) == paint_block.parse_goal("in brown box, " + paper) == \
        (("yellow", "pink", "green"), ("on", "right of"))
    task = paint_block.task_from_goal(paper, seed=0)
    assert paint_block.goal_text(task) == "in brown box, " + paper
    with pytest.raises(ValueError, match="grammar"):
        paint_block.parse_goal("in brown box stack pink block on yellow block")


@pytest.mark.parametrize("goal, needle", [
    ("in brown box, stack magenta block on red block and place blue block left of them", "valid colours"),
    ("in brown box, stack pink block under red block and place blue block left of them", "valid relations"),
    ("in brown box, place pink block on red block and place blue block left of them", "grammar"),
    ("stack pink block", "grammar"),
    ("in brown box, stack red block on red block and place blue block left of them", "three different"),
])
def test_bad_goals_raise_with_vocabulary(paint_block, goal, needle):
    with pytest.raises(ValueError, match=needle):
        paint_block.parse_goal(goal)


def test_malformed_subgoal_raises(paint_block):
    with pytest.raises(ValueError, match="malformed"):
        paint_block.parse_subgoal("paint the block")


def test_plans_have_four_to_six_subgoals(paint_block, paint_env):
    lengths = set()
    for task in paint_block.sample_tasks("seen", 40, 1):
        paint_env.reset(task)
        lengths.add(len(paint_env.plan()))
    assert lengths == {4, 5, 6}


def test_candidate_pool_contains_the_plan(paint_block, paint_env):
    for task in paint_block.sample_tasks("unseen", 10, 2):
        paint_env.reset(task)
        pool = paint_block.candidate_subgoals(paint_block.goal_text(task))
        assert set(paint_env.plan()) <= set(pool) and len(pool) == paint_block.num_candidates


@pytest.mark.parametrize("split", ["seen", "unseen"])
def test_oracle_solves_every_task(paint_block, paint_env, split):
    for task in paint_block.sample_tasks(split, 8, 11):
        result = run_episode(paint_block, paint_env, OraclePlanner(), task)
        assert result.success == 1.0, result.goal
        assert len(result.subgoals) == len(paint_env.plan())
        assert result.completed == [True] * len(result.subgoals), "an oracle subgoal's effect did not appear"


def test_nothing_is_solved_at_the_start(paint_block, paint_env):
    for task in paint_block.sample_tasks("unseen", 10, 4):
        paint_env.reset(task)
        assert paint_env.success() == 0.0


def test_white_block_is_painted_in_a_bowl(paint_block, paint_env):
    task = paint_block.sample_tasks("unseen", 1, 0)[0]
    paint_env.reset(task)
    subgoal = paint_env.next_subgoal()
    color = subgoal.split()[-2]
    assert subgoal.startswith("place white block in") and not paint_env.blocks_of(color)
    run_planner_step(paint_env, subgoal)
    assert paint_env.blocks_of(color) and paint_env.subgoal_done(subgoal)


def run_planner_step(env, subgoal):
    from hip_lite.envs.oracle import oracle_states
    from hip_lite.envs.robot import actions_from_states

    env.execute(actions_from_states(oracle_states(env, subgoal, 16)), render=False)


def test_left_is_image_left(paint_block, paint_env):
    """A block moved in the LEFT direction moves to smaller image columns (segmentation mask)."""
    from hip_lite.envs.bullet import p

    paint_env.reset(paint_block.sample_tasks("seen", 1, 0)[0])
    block = paint_env.graspable_bodies()[0]
    view, proj = paint_env.camera.matrices()

    def column_at(xy):
        p.resetBasePositionAndOrientation(block, (*xy, 0.3), (0, 0, 0, 1), physicsClientId=paint_env.client)
        seg = np.asarray(p.getCameraImage(64, 48, view, proj, renderer=p.ER_TINY_RENDERER,
                                          physicsClientId=paint_env.client)[4]).reshape(48, 64)
        return np.argwhere(seg == block)[:, 1].mean()

    centre = np.array([0.4, 0.0])
    assert column_at(centre + 0.1 * LEFT) < column_at(centre) - 3 < column_at(centre - 0.1 * LEFT) - 6


def _place(env, color, xyz):
    from hip_lite.envs.bullet import p

    body = env.blocks_of(color)[0]
    p.resetBasePositionAndOrientation(body, xyz, (0, 0, 0, 1), physicsClientId=env.client)


def _solved_layout(env, colors, relations, shift=(0.0, 0.0, 0.0)):
    """Paint every block its final colour and put them where the goal wants them (plus `shift` on C)."""
    from hip_lite.envs.paint_block import BLOCK, BOX_FLOOR, SLOT

    for body, color in zip(env.graspable_bodies(), colors):
        env.block_color[body] = color
    a = np.array([*env.box_xy, BOX_FLOOR + BLOCK / 2])
    side = {"left of": np.append(LEFT, 0) * SLOT, "right of": -np.append(LEFT, 0) * SLOT}
    b = a + (np.array([0, 0, BLOCK]) if relations[0] == "on" else side[relations[0]])
    if relations[1] == "on":
        c = b + np.array([0, 0, BLOCK])
    else:
        ends = [a, b] if relations[0] != "on" else [a]
        along = [float(x[:2] @ (LEFT if relations[1] == "left of" else -LEFT)) for x in ends]
        c = ends[int(np.argmax(along))] + side[relations[1]]
        c[2] = a[2]
    for color, xyz in zip(colors, (a, b, c + np.array(shift))):
        _place(env, color, xyz)


def test_success_check_accepts_the_goal_and_rejects_near_misses(paint_block, paint_env):
    for task in paint_block.sample_tasks("seen", 12, 9):
        paint_env.reset(task)
        _solved_layout(paint_env, task.colors, task.relations)
        assert paint_env.success() == 1.0, paint_block.goal_text(task)
        for shift in [(0.0, 0.03, 0.0), (0.0, -0.03, 0.0), (0.04, 0.0, 0.0), (0.0, 0.0, 0.06)]:
            _solved_layout(paint_env, task.colors, task.relations, shift)
            assert paint_env.success() == 0.0, (paint_block.goal_text(task), shift)


def test_swapped_relation_is_not_success(paint_block, paint_env):
    task = next(t for t in paint_block.sample_tasks("seen", 50, 2) if t.relations[0] != "on")
    paint_env.reset(task)
    flipped = ("right of" if task.relations[0] == "left of" else "left of", task.relations[1])
    _solved_layout(paint_env, task.colors, flipped)
    assert paint_env.success() == 0.0


def test_every_proposable_subgoal_is_executable_or_a_clear_error(paint_block, paint_env):
    """Each candidate has waypoints or says why it cannot be carried out; the plan's next subgoal has them."""
    for task in paint_block.sample_tasks("unseen", 6, 3):
        paint_env.reset(task)
        executable = []
        for subgoal in paint_block.candidate_subgoals(paint_block.goal_text(task)):
            try:
                assert len(paint_env.subgoal_waypoints(subgoal)) == 6
            except ValueError as err:
                assert "cannot be carried out" in str(err)
            else:
                executable.append(subgoal)
        assert paint_env.next_subgoal() in executable


@pytest.mark.parametrize("subgoal", ["place white block on cyan bowl", "place red block on brown block",
                                     "place red block in red box", "place red block on red block",
                                     "place white block in brown box"])
def test_nonsense_subgoals_are_rejected(paint_block, subgoal):
    with pytest.raises(ValueError, match="malformed"):
        paint_block.parse_subgoal(subgoal)


def test_observation_is_48x64_uint8(paint_block, paint_env):
    obs = paint_env.reset(paint_block.sample_tasks("seen", 1, 0)[0])
    assert obs.shape == (48, 64, 3) and obs.dtype == np.uint8 and obs.std() > 10


def test_unknown_env_lists_valid_names():
    with pytest.raises(ValueError, match="valid envs: paint-block"):
        get_domain("kitchen")

