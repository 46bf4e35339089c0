"""The scenes (hip_lite.core.scene): the compliant suction cup, how far off a plan may be, and the calibrated scene."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from hip_lite.core import scene
from hip_lite.report import pixel_tolerance
from hip_lite.envs.paint_block import BLOCK


def _drive(env, robot, tip, suction: float):
    q = robot.ik(tip, robot.joint_angles())
    env.step(np.append(q - robot.joint_angles(), suction), render=False)


def test_a_compliant_cup_reaches_under_its_face_and_gives_way(paint_block, paint_env):
    paint_env.reset(paint_block.sample_tasks("seen", 1, 0)[0])
    robot, block = paint_env.robot, paint_env.graspable_bodies()[0]
    x, y, z = paint_env.pose(block)
    top = z + BLOCK / 2
    robot.suction_stroke = 0.0                                       # the legacy scene's rigid cup
    _drive(paint_env, robot, (x, y, top + 0.02), 1.0)
    assert robot.grasped() is None                                   # a rigid cup 2 cm above holds nothing
    _drive(paint_env, robot, (x, y, 0.15), 0.0)
    robot.suction_stroke = 0.025
    _drive(paint_env, robot, (x + BLOCK / 2 + 0.03, y, top - 0.005), 1.0)
    assert robot.grasped() is None                                   # beside the block: not under the face
    _drive(paint_env, robot, (x, y, 0.15), 0.0)
    _drive(paint_env, robot, (x, y, top + 0.02), 1.0)
    assert robot.grasped() == (block, -1)                            # 2 cm under the face: engaged
    _drive(paint_env, robot, (x, y, top), 1.0)                       # pressed 2 cm into the table...
    assert paint_env.pose(block)[2] > BLOCK / 2 - 0.005              # ...the plunger gives way


def test_pixel_errors_move_the_plan_by_that_many_pixels(paint_block, paint_env):
    paint_env.reset(paint_block.sample_tasks("unseen", 1, 0)[0])
    waypoints = paint_env.subgoal_waypoints(paint_env.next_subgoal())
    moved = pixel_tolerance.offset_waypoints(paint_env.camera, waypoints, 2.0, 1.0, np.random.default_rng(0))
    cam = paint_env.camera
    for i in (1, 4):                                                  # pick and place
        before, after = np.array(waypoints[i].position), np.array(moved[i].position)
        flat = np.array(cam.project((*after[:2], before[2]))) - np.array(cam.project(before))
        assert abs(np.linalg.norm(flat) - 2.0) < 0.05                 # 2 px sideways in the image
        up = np.array(cam.project(after)) - np.array(cam.project((*after[:2], before[2])))
        assert abs(abs(up[1]) - 1.0) < 0.05                           # 1 px of height
        assert np.allclose(np.array(moved[i - 1].position[:2]), after[:2])   # the hover above moves with it
    rate, tried = pixel_tolerance.success_with_pixel_error("paint-block", 2, 0, 0)
    assert rate == 1.0 and tried == sum(len(paint_block.plan_of(t)) for t in paint_block.sample_tasks("unseen", 2, 0))


def test_calibrated_artifacts_are_kept_apart(monkeypatch):
    monkeypatch.setenv(scene.SCENE_ENV_VAR, "calibrated")
    assert scene.tagged_config({"env": "paint-block", "steps": 3}) == {"env": "paint-block", "steps": 3, "scene": "calibrated"}
    assert scene.tagged_config({"env": "kitchen-tasks"}) == {"env": "kitchen-tasks"}
    assert scene.tagged_weights_name("video_diffusion-object-arrange") == "video_diffusion-object-arrange@calibrated"
    assert scene.tagged_weights_name("language_model") == "language_model"
    with scene.legacy_scene():
        assert scene.tagged_weights_name("video_diffusion-object-arrange") == "video_diffusion-object-arrange"
    monkeypatch.setenv(scene.SCENE_ENV_VAR, "compliant")                # the legacy models serve the compliant cup
    assert scene.tagged_config({"env": "paint-block"}) == {"env": "paint-block"}
    monkeypatch.setenv(scene.SCENE_ENV_VAR, "nope")
    try:
        scene.active_scene()
    except ValueError as exc:
        assert "legacy, compliant, calibrated" in str(exc)
    else:
        raise AssertionError("an unknown scene was accepted")


def test_the_calibrated_scene_is_larger_and_the_oracle_solves_it():
    script = ("import json; from hip_lite.envs import paint_block as pb, object_catalogue as cat; "
              "from hip_lite.planners.evaluation import evaluate; "
              "print(json.dumps([pb.BLOCK, cat.MAX_EXTENT, pb.PaintBlockEnv.suction_stroke] + "
              "[evaluate(e, 'oracle', 'unseen', 3)['success_rate'] for e in ('paint-block', 'object-arrange')]))")
    env = {**os.environ, scene.SCENE_ENV_VAR: "calibrated", "HIP_LITE_PROGRESS": "0"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    block, extent, stroke, pb_success, oa_success = json.loads(out.stdout.strip().splitlines()[-1])
    assert np.isclose(block, 0.05) and np.isclose(extent, 0.0625) and stroke == 0.025
    assert pb_success == 1.0 and oa_success == 1.0


def test_a_calibrated_model_starts_from_the_legacy_release_and_trains_its_budget(monkeypatch, tmp_path):
    import torch

    from hip_lite.core.cache import ArtifactCache
    from hip_lite.core.training import legacy_start, train_resumable

    monkeypatch.setenv(scene.SCENE_ENV_VAR, "calibrated")
    full = {"env": "paint-block", "train_tasks": 1000}                     # the legacy release's own size
    state, log = legacy_start("inverse_dynamics-paint-block-resnet", full)
    assert log.start_only and log.steps_done == 0 and state                   # the legacy release, as a start
    assert legacy_start("inverse_dynamics-paint-block-resnet", {**full, "autoencoder": "x"}) is None
    assert legacy_start("inverse_dynamics-kitchen-tasks-resnet", {**full, "env": "kitchen-tasks"}) is None
    assert legacy_start("inverse_dynamics-paint-block-resnet", {**full, "train_tasks": 16}) is None   # a ci run

    model = torch.nn.Linear(2, 1)
    start = {k: torch.zeros_like(v) for k, v in model.state_dict().items()}
    loss = lambda m: (lambda net, rng: (net(torch.ones(1, 2)) - 1.0).pow(2).mean())
    result = train_resumable("toy", {"env": "paint-block"}, "toy-1", model, loss, 5, 0.1,
                             cache=ArtifactCache(tmp_path), warm_start=lambda: (start, type(log)(start_only=True)))
    assert result.done and not result.from_release and result.log.steps_done == 5   # trained, not taken as finished


def test_the_ladder_keeps_its_rungs_in_ladder_order_and_sums_what_they_cost(tmp_path, monkeypatch):
    from hip_lite.core import figures
    from hip_lite.report import ladder

    monkeypatch.setattr(figures, "figures_dir", lambda scale: tmp_path)
    row = lambda name, plan, hip: {"name": name, "change": "-", "plan_success": plan, "seeds": [0, 1], "loop_tasks": 50,
                                   "loop": {"hip": {"success": [hip, hip + 0.02]}, "hip-oracle-subgoals": {"success": [0.1, 0.1]}},
                                   "training_minutes": {"a": 10.0, "b": None, "c": 2.5}}
    ladder.record("paint-block", row("compliant cup", 0.62, 0.02))
    ladder.record("paint-block", row("released", 0.58, 0.0))      # measured later, listed first
    rungs = ladder.committed_rungs("paint-block")
    assert [r["name"] for r in rungs] == ["released", "compliant cup"]
    summary = ladder.rung_summary(rungs[1])
    assert summary["plan_success"] == 62 and abs(summary["hip"] - 3.0) < 1e-9 and summary["training_minutes"] == 12.5
    assert ladder.committed_rungs("object-arrange") == []
    assert len(ladder.ladder_figure({"paint-block": rungs}).axes) == 1
    lines = ladder.ladder_lines("paint-block", rungs)
    assert len(lines) == 1 + len(ladder.rungs_of("paint-block")) and "62%" in lines[2] and "not measured yet" in lines[3]
    # a rung skipped before a measured one was trained into that one's models: not "not measured yet"
    ladder.record("paint-block", row("wider head", 0.84, 0.22))
    lines = ladder.ladder_lines("paint-block", ladder.committed_rungs("paint-block"))
    assert "in the models of rung 'wider head'" in lines[3] and "not measured yet" in lines[-1]


def test_the_ladder_prices_each_rung_and_what_is_left_by_the_level_it_changed():
    from hip_lite.report import ladder_costs

    def row(name, hip, oracle, minutes):
        return {"name": name, "change": "-", "plan_success": 0.8, "scene": "calibrated", "training_minutes": minutes,
                "loop": {"hip": {"success": [hip]}, "hip-oracle-subgoals": {"success": [oracle]}}}
    # trained on: the minutes added; trained anew (fewer minutes, or a rung that retrains all): all its own
    assert ladder_costs.added_minutes({"a": 10.0, "b": 50.0}, {"a": 16.0, "b": 20.0, "c": None}) == 26.0
    assert ladder_costs.added_minutes({"a": 10.0}, {"a": 16.0}, anew=True) == 16.0
    rows = [row("point maps", 0.16, 0.42, {"video_diffusion-x": 100.0, "subgoal_classifier-x": 10.0}),
            row("wider head", 0.22, 0.62, {"video_diffusion-x": 100.0, "subgoal_classifier-x": 10.0}),
            row("more f_phi data", 0.30, 0.62, {"video_diffusion-x": 100.0, "subgoal_classifier-x": 18.0})]
    costs = ladder_costs.rung_costs("paint-block", rows)
    assert [(c["task_level"], c["scales"], c["minutes"]) for c in costs] == [(False, False, 0.0), (True, True, 8.0)]
    lines = ladder_costs.cost_lines("paint-block", rows)
    assert lines[2].split()[-1] == "1.0"             # 8 minutes for 8 points of hip, the level f_phi changes
    # what is left: f_phi loses 62 - 30 = 32 points (at 1 minute a point); the video level lacks 79.6 - 62
    assert "task level (f_phi): 32.0 points" in lines[3] and "~32 training minutes" in lines[3]
    assert "video and action levels: 17.6 points; no rung of more data" in lines[4]
    # a later rung of more data that bought nothing is named beside the rate of the last one that did
    rows = [row("own statistics", 0.55, 0.60, {"video_diffusion-x": 100.0}),
            row("grown video data (paint-block)", 0.60, 0.70, {"video_diffusion-x": 110.0}),
            row("longer video training (paint-block)", 0.60, 0.68, {"video_diffusion-x": 120.0})]
    lines = ladder_costs.cost_lines("paint-block", rows)
    assert "11.6 points; at rung 'grown video data (paint-block)''s rate (1.0 min a point) ~12 training minutes " \
           "(the later rung 'longer video training (paint-block)' moved it -2.0 in 10 min)" in lines[4]


def test_a_task_level_rung_measures_hip_alone_and_keeps_the_rest_of_the_rung_before(tmp_path, monkeypatch):
    from hip_lite.core import figures
    from hip_lite.report import ladder

    monkeypatch.setattr(figures, "figures_dir", lambda scale: tmp_path)
    monkeypatch.setenv("HIP_LITE_SCENE", "calibrated")
    monkeypatch.setattr(ladder, "active_scene", lambda: "calibrated")
    monkeypatch.setattr(ladder, "training_minutes", lambda env: {"f_phi": 1.0})
    task_rung = next(r for r in ladder.RUNGS if r.task_level)
    other = "paint-block" if task_rung.env != "paint-block" else "object-arrange"
    names = [r.name for r in ladder.rungs_of(task_rung.env)]
    assert task_rung.name not in [r.name for r in ladder.rungs_of(other)]    # another domain's ladder lacks it
    before = names[names.index(task_rung.name) - 1]
    with pytest.raises(ValueError, match="has not measured"):
        ladder.measure(task_rung.env, task_rung.name)
    oracle = {"success": [0.6, 0.5], "progress": [0.9, 0.8], "completion_after": {"first plan": [90, 100]}}
    ladder.record(task_rung.env, {"name": before, "plan_success": 0.8, "outcomes": {"done": 0.8}, "pick_error_cm": 1.0,
                                  "place_error_cm": 1.0, "seconds_per_plan": 2.0, "cases": 100, "given_oracle_maps": {},
                                  "seeds": [0, 2], "loop_tasks": 50, "seconds": 10.0,
                                  "loop": {"hip": {"success": [0.2, 0.3]}, "hip-oracle-subgoals": oracle}})
    asked = []

    def closed_loop(env, tasks, seeds, workers=1, planners=ladder.LOOP_PLANNERS):
        asked.append((tasks, list(seeds), tuple(planners)))
        return {p: {"success": [0.4] * len(seeds)} for p in planners}
    monkeypatch.setattr(ladder, "closed_loop", closed_loop)
    monkeypatch.setattr(ladder, "plan_success", lambda env: pytest.fail("a task-level rung plans nothing again"))
    row = ladder.measure(task_rung.env, task_rung.name)
    assert asked == [(50, [0, 2], ("hip",))] and row["carried_from"] == before and row["plan_success"] == 0.8
    assert row["loop"]["hip"]["success"] == [0.4, 0.4] and row["loop"]["hip-oracle-subgoals"] == oracle
    with pytest.raises(ValueError, match="alone"):
        ladder.measure(other, task_rung.name)
    # the rung before's other models must be the released ones (a worktree holding an older video model is refused)
    ladder.record(task_rung.env, {**ladder.rung_before(task_rung.env, task_rung.name),
                                  "training_minutes": {"video_diffusion-x": 5.0, "subgoal_classifier-x": 1.0}})
    monkeypatch.setattr(ladder, "training_minutes", lambda env: {"video_diffusion-x": 4.0, "subgoal_classifier-x": 2.0})
    with pytest.raises(RuntimeError, match="not rung"):
        ladder.measure(task_rung.env, task_rung.name)
    monkeypatch.setattr(ladder, "training_minutes", lambda env: {"video_diffusion-x": 5.0, "subgoal_classifier-x": 2.0})
    assert ladder.measure(task_rung.env, task_rung.name)["loop"]["hip"]["success"] == [0.4, 0.4]


def test_a_rung_takes_more_seeds_of_its_closed_loop(tmp_path, monkeypatch):
    from hip_lite.core import figures
    from hip_lite.report import ladder, ladder_loop

    monkeypatch.setattr(figures, "figures_dir", lambda scale: tmp_path)
    kinds = lambda a, b, c: dict(zip(("valid, completed", "valid, not completed", "not a valid next step"), (a, b, c)))
    loop = lambda success, first: {"success": [success], "progress": [0.5], "choices": kinds(30, 20, 10),
                                   "completion_after": {"first plan": [first, 50], "after a failed plan": [1, 9]}}
    ladder.record("paint-block", {"name": "wider head", "plan_success": 0.8, "seeds": [0], "loop_tasks": 50,
                                  "seconds": 10.0, "loop": {"hip": loop(0.2, 30)}})
    asked = []

    def closed_loop(env, tasks, seeds, workers=1):
        asked.append(list(seeds))
        return {"hip": {"success": [0.4] * len(seeds), "progress": [0.6] * len(seeds), "choices": kinds(40, 5, 15),
                        "completion_after": {"first plan": (40, 50), "after a failed plan": (2, 10)}}}
    monkeypatch.setattr(ladder, "closed_loop", closed_loop)
    row = ladder.with_seeds("paint-block", "wider head", [0, 1])
    assert asked == [[1]] and row["seeds"] == [0, 1] and row["plan_success"] == 0.8
    assert row["loop"]["hip"]["success"] == [0.2, 0.4] and row["loop"]["hip"]["progress"] == [0.5, 0.6]
    assert row["loop"]["hip"]["completion_after"] == {"first plan": [70, 100], "after a failed plan": [3, 19]}
    assert row["loop"]["hip"]["choices"] == kinds(70, 25, 25)
    assert ladder_loop.choice_lines([row]) == ["  rung 'wider head', hip's 120 choices: valid, completed 70 (58%); "
                                          "valid, not completed 25 (21%); not a valid next step 25 (21%)"]
    with pytest.raises(ValueError, match="not measured yet"):
        ladder.with_seeds("paint-block", "point maps", [1])


def test_plan_success_splits_by_what_each_subgoal_moves_and_a_rung_takes_the_split_only_from_its_own_models(
        tmp_path, monkeypatch):
    from types import SimpleNamespace

    from hip_lite.core import figures
    from hip_lite.envs import object_catalogue as cat
    from hip_lite.report import ladder
    from hip_lite.visual import plan_evaluation as pe

    subgoals = ["place flower pot in brown box", "place tray in blue box", "place flower pot in blue box"]
    by = pe.success_by_subject("object-arrange", subgoals, ["no grasp", "done", "done"])
    assert by == {"flower pot": [1, 2], "tray": [1, 1]}
    assert pe.success_by_subject("paint-block", ["place red block on blue block"], ["misplaced"]) == {"red": [0, 1]}
    heights = pe.success_by_height(by)
    tall = next(b for b in heights if b.startswith(">="))
    flat = next(b for b in heights if b.startswith("<"))
    assert 200 * cat.half_extents("tray")[2] < pe.HEIGHT_EDGES_CM[0] <= 200 * cat.half_extents("flower pot")[2]
    assert heights[flat] == [1, 1] and sum(d for d, _ in heights.values()) == 2 and sum(n for _, n in heights.values()) == 3
    # heights are those of the scene a result was measured in, whichever scene this process builds
    assert pe.success_by_height(by, "calibrated")[tall] == [1, 2] and pe.success_by_height(by, "legacy")[tall] == [0, 0]

    monkeypatch.setattr(figures, "figures_dir", lambda scale: tmp_path)
    ladder.record("object-arrange", {"name": "own statistics", "scene": "calibrated", "change": "-", "plan_success": 2 / 3,
                                     "cases": 3, "seeds": [0], "loop_tasks": 50, "loop": {}})
    planned = lambda outcomes: {"cases": [SimpleNamespace(subgoal=s) for s in subgoals], "outcomes": np.array(outcomes)}
    monkeypatch.setattr(ladder, "_released_plans", lambda env, n: planned(["done", "done", "done"]))
    with pytest.raises(RuntimeError, match="not the models"):
        ladder.with_success_by_subject("object-arrange", "own statistics")
    monkeypatch.setattr(ladder, "_released_plans", lambda env, n: planned(["no grasp", "done", "done"]))
    row = ladder.with_success_by_subject("object-arrange", "own statistics")
    assert row["success_by_subject"] == by and row["plan_success"] == 2 / 3
    lines = ladder.success_by_subject_lines("object-arrange", [row])
    assert f"{tall} 1/2" in lines[1] and "flower pot 1/2" in lines[2]


def test_a_rung_records_f_phi_s_choices_on_held_out_rows_of_unseen_and_unused_seen_tasks(monkeypatch):
    from types import SimpleNamespace

    from hip_lite.report import ladder
    from hip_lite.task import language, subgoal_classifier as tp
    from hip_lite.visual.grounding_refit import VALIDATION_SEED

    asked = []
    monkeypatch.setattr(language, "load_released", lambda: "lm")
    monkeypatch.setattr(tp, "load_released", lambda env, lm: SimpleNamespace(scene=object()))
    monkeypatch.setattr(tp.TextFeatures, "of", classmethod(lambda cls, model, lm: "text"))
    monkeypatch.setattr(ladder, "load_dataset", lambda env, n, seed, split: asked.append((n, seed, split)) or split)
    monkeypatch.setattr(tp, "evaluate_selection", lambda model, text, proposer, data, M, seed: {
        "rows": 200, "accuracy_lm": 0.5, "accuracy_lm_valid": 0.75, "first_rows_lm_valid": 0.625, "failures": [1]})
    monkeypatch.setattr(tp, "scene_readings", lambda model, text, data: {"dirty": data})
    selection = ladder.f_phi_selection("object-arrange")
    assert asked == [(50, 0, "unseen"), (100, VALIDATION_SEED, "seen")]   # no training set draws these
    assert "failures" not in selection["unseen"] and selection["held-out seen"]["scene"] == {"dirty": "seen"}
    assert ladder.selection_lines([{"name": "grown", "selection": selection}])[0] == (
        "  rung 'grown', unseen rows (200): valid next step 75.0% (exactly the oracle's 50.0%), on tasks' first rows 62.5%")
