import numpy as np

from hip_lite.core.cache import ArtifactCache
from hip_lite.envs.datasets import CODE, load_dataset
from hip_lite.envs.robot import actions_from_states
from hip_lite.task.subgoal_classifier import task_starts


def test_oracle_dataset_views_and_labels(tmp_path, paint_block):
    data = load_dataset("paint-block", 3, cache=ArtifactCache(tmp_path))
    n = len(data)
    assert 12 <= n <= 18                                  # 4-6 subgoals per task
    assert data.frames.shape == (n, 16, 48, 64, 3) and data.frames.dtype == np.uint8
    x1, goals, candidates, labels = data.classify()
    assert x1.shape == (n, 48, 64, 3)
    assert all(len(c) == paint_block.num_candidates and len(set(c)) == len(c) for c in candidates)
    assert [c[label] for c, label in zip(candidates, labels)] == data.subgoals
    frames, states = data.inverse_dynamics()
    assert frames.shape == (n * 16, 48, 64, 3) and states.shape == (n * 16, 7)
    same_task = data.task_index[1:] == data.task_index[:-1]
    starts = task_starts(data.task_index)       # a task's first row starts from its task's initial scene
    assert starts.sum() == 3 and list(starts[1:]) == list(~same_task) and starts[0]
    assert list(task_starts([])) == [] and list(task_starts([4])) == [True]
    # consecutive subgoals of one task chain: the last frame of one clip is the first of the next
    assert all(np.array_equal(data.frames[i + 1, 0], data.frames[i, -1]) for i in np.flatnonzero(same_task))
    # suction switches on once and off once per pick-and-place, and is off at the end
    for clip_states in data.states:
        switches = np.diff(clip_states[:, 6])
        assert np.count_nonzero(switches > 0) == 1 and np.count_nonzero(switches < 0) == 1
        assert clip_states[0, 6] == 0 and clip_states[-1, 6] == 0
        assert np.abs(actions_from_states(clip_states)[:, :6]).max() < 0.6


def test_dataset_is_cached_and_train_tasks_are_seen(tmp_path, paint_block):
    cache = ArtifactCache(tmp_path)
    first = load_dataset("paint-block", 2, cache=cache)
    second = load_dataset("paint-block", 2, cache=cache)
    assert first.seconds == second.seconds              # loaded, not regenerated
    for goal in first.goals:
        colors, _ = paint_block.parse_goal(goal)
        assert paint_block.split_of(type("T", (), {"colors": colors})()) == "seen"


def test_the_datasets_code_version_is_the_simulator_not_the_model_settings():
    """Raising a model's step budget (its domain settings) must not regenerate the oracle datasets."""
    assert {"envs/oracle.py", "envs/robot.py", "envs/paint_block.py", "envs/datasets.py"} <= set(CODE)
    assert not {"envs/settings.py", "envs/__init__.py"} & set(CODE)


def test_a_large_dataset_is_built_in_shards_with_its_frames_on_disk(tmp_path, monkeypatch):
    from hip_lite.envs import datasets
    from hip_lite.envs.datasets import DatasetConfig, generate_dataset

    monkeypatch.setattr(datasets, "SHARD_TASKS", 2)
    cache = ArtifactCache(tmp_path)
    large = load_dataset("paint-block", 5, cache=cache)             # shards of 2, 2 and 1 tasks
    whole = generate_dataset(DatasetConfig("paint-block", 5))
    assert isinstance(large.frames, np.memmap) and large.frames.shape == whole.frames.shape
    assert np.array_equal(large.frames, whole.frames) and np.array_equal(large.states, whole.states)
    assert large.subgoals == whole.subgoals and list(large.task_index) == list(whole.task_index)
    first = load_dataset("paint-block", 2, cache=cache)             # shard 0 is the two-task dataset itself
    assert large.candidates[:len(first)] == first.candidates
    assert [c[label] for c, label in zip(large.candidates, large.labels)] == large.subgoals
    again = load_dataset("paint-block", 5, cache=cache)
    assert again.seconds == large.seconds and np.array_equal(again.frames, large.frames)   # loaded, not rebuilt


def test_another_valid_order_is_a_valid_next_step_and_a_wrong_step_is_not(tmp_path, paint_block):
    """valid_next_steps: the row's own subgoal is valid; painting the other missing colour first is too
    (the oracle still completes the task); a subgoal outside the plan, or the last build step first, is not."""
    from hip_lite.envs.datasets import valid_next_steps
    data = load_dataset("paint-block", 6, cache=ArtifactCache(tmp_path))
    tasks = paint_block.sample_tasks("seen", 6, 0, purpose="train")
    i = next(i for i in range(len(data)) if data.task_index[i] != data.task_index[i - 1] and
             sum(tasks[data.task_index[i]].needs_paint) >= 2)    # a task's first row, two colours to paint
    task = tasks[data.task_index[i]]
    plan = paint_block.plan_of(task)
    painted_later = next(c for c, need in zip(task.colors, task.needs_paint) if need and plan[0] != f"place white block in {c} bowl")
    choices = [f"place white block in {painted_later} bowl",                     # another valid order
               next(w for w in paint_block.candidate_subgoals(data.goals[i]) if w not in plan),   # not in the plan
               plan[-1]]                                                           # the last build step first
    verdicts = []
    for w in choices:
        chosen = list(data.subgoals)
        chosen[i] = w
        verdicts.append(bool(valid_next_steps(data, chosen)[i]))
    assert verdicts == [True, False, False], list(zip(choices, verdicts))
    assert valid_next_steps(data, list(data.subgoals)).all()


def test_recovery_clips_are_the_oracles_motions_from_the_scenes_its_noisy_twin_leaves(tmp_path, paint_block):
    from hip_lite.envs.oracle import oracle_episode
    from hip_lite.visual import recovery_clips as rc
    exact = rc.RecoveryConfig("paint-block", 2, pick_sigma_m=0.0, place_sigma_m=0.0)
    data = rc.load_recovery_dataset(exact, cache=ArtifactCache(tmp_path))
    tasks = paint_block.sample_tasks("seen", 2, exact.seed, purpose="train")
    with paint_block.make_env() as env:        # without noise the twin is the oracle: its episodes, clip by clip
        oracle = [clip for task in tasks for clip in oracle_episode(paint_block, env, task, exact.T)[2]]
    assert data.subgoals == [c.subgoal for c in oracle] and data.frames.shape[1:] == (16, 48, 64, 3)
    assert np.abs(data.states - np.stack([c.states for c in oracle])).max() < 1e-4
    assert [c[label] for c, label in zip(data.candidates, data.labels)] == data.subgoals
    noisy = rc.load_recovery_dataset(rc.RecoveryConfig("paint-block", 3, pick_sigma_m=0.05, place_sigma_m=0.05),
                                     cache=ArtifactCache(tmp_path))
    again = [i for i in range(1, len(noisy)) if noisy.task_index[i] == noisy.task_index[i - 1]
             and noisy.subgoals[i] == noisy.subgoals[i - 1]]
    assert again                                # a missed subgoal is done again, from the scene the miss left
    assert not np.array_equal(noisy.frames[again[0], 0], noisy.frames[again[0] - 1, 0])
