import json
import warnings

import numpy as np
import pytest
import torch

from hip_lite.core import scene
from hip_lite.core.cache import ArtifactCache, artifact_key, source_hash
from hip_lite.core.figures import figures_dir, load_provenance, load_result, save_figure, save_result
from hip_lite.core.scales import get_scale
from hip_lite.core.seeding import set_seed
from hip_lite.core.training import TrainLog, released_run, train_resumable
from hip_lite.core.weights import WeightsError, load_weights, save_weights, weights_info
from hip_lite.planners.evaluation import completion_after, do_nothing_success, mean_and_stderr, percent_mean_and_stderr
from hip_lite.report import results


def test_cache_builds_once_then_reuses(tmp_path):
    cache, calls = ArtifactCache(tmp_path), []

    def build():
        calls.append(1)
        return {"x": np.arange(5)}

    first = cache.get_or_build("thing", {"n": 5}, "v1", build)
    second = cache.get_or_build("thing", {"n": 5}, "v1", build)
    assert len(calls) == 1 and np.array_equal(first["x"], second["x"])
    cache.get_or_build("thing", {"n": 6}, "v1", build)   # other config
    cache.get_or_build("thing", {"n": 5}, "v2", build)   # other code version
    assert len(calls) == 3


@pytest.mark.parametrize("damage", ["corrupt", "truncate", "no_sidecar"])
def test_cache_rebuilds_a_damaged_entry(tmp_path, damage):
    cache = ArtifactCache(tmp_path)
    cache.get_or_build("thing", {"n": 1}, "v", lambda: [1, 2, 3])
    path = cache.path("thing", {"n": 1}, "v")
    if damage == "corrupt":
        data = bytearray(path.read_bytes())
        data[-3] ^= 0xFF
        path.write_bytes(bytes(data))
    elif damage == "truncate":
        path.write_bytes(path.read_bytes()[:5])
    else:
        path.with_suffix(".json").unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert cache.get_or_build("thing", {"n": 1}, "v", lambda: [4, 5]) == [4, 5]
    assert cache.load("thing", {"n": 1}, "v") == [4, 5]


def test_cache_location_follows_the_environment(isolated_outputs):
    assert ArtifactCache().root == isolated_outputs / "cache"


def test_artifact_key_and_source_hash_are_stable():
    assert artifact_key("a", {"x": 1, "y": 2}, "c") == artifact_key("a", {"y": 2, "x": 1}, "c")
    assert artifact_key("a", {"x": 1}, "c") != artifact_key("a", {"x": 2}, "c")
    assert source_hash("envs/robot.py") == source_hash("envs/robot.py") != source_hash("envs/camera.py")


def test_weights_round_trip_and_verification(isolated_outputs):
    torch = pytest.importorskip("torch")
    state = {"w": torch.randn(4, 3), "steps": torch.tensor(7)}
    config = {"width": 3, "layers": [1, 2]}
    save_weights("tiny", state, config, retrain_command="python -m hip_lite train tiny --scale full")
    loaded = load_weights("tiny", config)
    assert torch.allclose(loaded["w"], state["w"], atol=1e-2) and loaded["steps"].item() == 7
    info = weights_info("tiny")
    assert {"commit", "sha256", "config", "retrain_command"} <= set(info)
    with pytest.raises(WeightsError, match="differs in: width.*python -m hip_lite train tiny"):
        load_weights("tiny", {"width": 4, "layers": [1, 2]})
    path = isolated_outputs / "weights" / "tiny.pt"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(WeightsError, match="corrupt"):
        load_weights("tiny", config)
    with pytest.raises(WeightsError, match="no released weights"):
        load_weights("missing", config)


def test_figures_go_to_runs_below_full_scale(isolated_outputs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1])
    png = save_figure(fig, "demo", "ci", paper_figure=True, seeds=[0], tasks=3)
    plt.close(fig)
    assert png.parent == figures_dir("ci") == isolated_outputs / "runs" / "ci" / "figures"
    assert png.exists() and png.with_suffix(".pdf").exists()
    record = json.loads(png.with_suffix(".json").read_text())
    assert {"scale", "seeds", "tasks", "scene", "commit", "device", "wall_time_s"} <= set(record)
    assert record["scene"] == scene.active_scene()     # what results.measured_scene reads back
    save_result({"acc": 0.5}, "table", "ci", seeds=[0], tasks=3)
    assert load_result("table", "ci") == {"acc": 0.5}
    assert load_provenance("table", "ci")["seeds"] == [0] and load_result("nothing", "ci") is None


def test_unknown_scale():
    with pytest.raises(ValueError, match="valid scales: ci, full"):
        get_scale("huge")


def test_set_seed_makes_everything_repeatable():
    import random

    import torch

    set_seed(3)
    a = (random.random(), np.random.rand(), torch.rand(1).item())
    set_seed(3)
    assert a == (random.random(), np.random.rand(), torch.rand(1).item())


def _regression_run(steps, cache, warm_start=None):
    """An extendable run of a linear regression (data and init fixed by seed 0)."""
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 1)
    x, y = torch.randn(64, 3), torch.randn(64, 1)

    def make_loss(_):
        def loss(net, rng):
            idx = rng.integers(0, 64, 8)
            return ((net(x[idx]) - y[idx]) ** 2).mean()
        return loss
    return train_resumable("extendable", {"budget": "not in the key"}, "v1", model, make_loss, steps, 1e-2,
                           cache=cache, extendable=True, warm_start=warm_start)


def test_extendable_training_continues_a_finished_run(tmp_path):
    """A longer budget continues the finished run, exactly as one uninterrupted run would go."""
    extended = ArtifactCache(tmp_path / "extended")
    short, longer = _regression_run(30, extended), _regression_run(50, extended)
    straight = _regression_run(50, ArtifactCache(tmp_path / "straight"))
    assert len(short.log.losses) == 30 and longer.log.losses[:30] == short.log.losses
    assert longer.log.losses == straight.log.losses
    assert all(torch.equal(a, b) for a, b in zip(longer.model.state_dict().values(), straight.model.state_dict().values()))


def test_warm_start_continues_released_weights_on_an_empty_cache(tmp_path):
    """A fresh machine (empty cache) continues from given weights and their log, not from scratch."""
    released = _regression_run(30, ArtifactCache(tmp_path / "first"))
    offered = []

    def warm_start():
        offered.append(1)
        return released.model.state_dict(), TrainLog.from_curve(released.log.curve(window=5, points=10))
    fresh = ArtifactCache(tmp_path / "fresh")
    continued = _regression_run(50, fresh, warm_start)
    assert offered == [1] and continued.log.steps_done == 50
    assert continued.log.steps[-20:] == list(range(30, 50))
    # its first step starts from the released weights: the same loss as step 30 of an uninterrupted run
    straight = _regression_run(50, ArtifactCache(tmp_path / "straight"))
    assert continued.log.losses[-20] == straight.log.losses[30]
    _regression_run(50, fresh, warm_start)   # finished in the cache: not offered again
    assert offered == [1]
    # no warm start offered (None) trains from scratch
    assert _regression_run(50, ArtifactCache(tmp_path / "none"), lambda: None).log.steps[0] == 0


class _Standardised(torch.nn.Module):
    """A regression whose target statistics are a buffer its make_loss sets from the data."""
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(1, 1)
        self.register_buffer("target_mean", torch.zeros(1))


def test_the_datas_statistics_replace_those_a_start_brought(tmp_path):
    """A start's buffers (another scene's normalisation) give way to this run's data: its network is trained
    on targets standardised by the data, so the buffers it predicts with must be the data's."""
    def make_loss(net):
        net.target_mean.fill_(5.0)          # this run's data
        return lambda net, rng: (net.lin(torch.ones(1, 1)) - 1.0).pow(2).mean()
    start = _Standardised().state_dict()
    start["target_mean"] = torch.full((1,), 3.0)    # what the start was trained under
    for log in (TrainLog(start_only=True), TrainLog()):   # a first start, a continued run
        result = train_resumable("toy", {"log": log.start_only}, "toy-1", _Standardised(), make_loss, 3, 0.1,
                                 cache=ArtifactCache(tmp_path), extendable=True, warm_start=lambda: (start, log))
        assert result.model.target_mean.item() == 5.0


def test_mean_and_stderr_over_seeds():
    mean, se = mean_and_stderr([1.0, 0.0, 0.5])
    assert mean == pytest.approx(0.5) and se == pytest.approx(0.5 / np.sqrt(3))   # sample std 0.5
    mean, se = mean_and_stderr([0.8])
    assert mean == 0.8 and np.isnan(se)
    assert percent_mean_and_stderr([1.0, 0.0, 0.5]) == pytest.approx((50.0, 50 / np.sqrt(3)))


def test_completion_after_counts_each_plan_by_the_one_before_it():
    reports = [{"results": [{"completed": [True, False, False, True]}, {"completed": [False]}]},
               {"results": [{"completed": [True, True]}]}]
    assert completion_after(reports) == {"first plan": (2, 3), "after a completed plan": (1, 2),
                                         "after a failed plan": (1, 2)}


def test_choice_kinds_split_by_what_came_before_each_choice():
    from hip_lite.planners.evaluation import AFTER, choice_kinds
    # plans: first (valid, done), after a completed (invalid), after a failed (valid, not done), after a failed (valid, done)
    reports = [{"results": [{"completed": [True, False, False, True], "valid": [True, False, True, True]}]}]
    split = {k: choice_kinds(reports, k) for k in AFTER}
    assert split["first plan"] == {"valid, completed": 1, "valid, not completed": 0, "not a valid next step": 0}
    assert split["after a completed plan"] == {"valid, completed": 0, "valid, not completed": 0, "not a valid next step": 1}
    assert split["after a failed plan"] == {"valid, completed": 1, "valid, not completed": 1, "not a valid next step": 0}
    assert {k: sum(s[k] for s in split.values()) for k in split["first plan"]} == choice_kinds(reports)


def test_committed_hip_summary_is_in_percent_beside_the_papers_numbers(monkeypatch):
    result = {"success": {"hip": {"seen": [0.9, 1.0, 0.8], "unseen": [0.5, 0.5, 0.5]},
                          "hip-no-refinement": {"unseen": [0.1, 0.2, 0.3]}}, "failure_causes": {}}
    monkeypatch.setattr(results, "load_result", lambda name, scale="full":
                        result if name == "hip_kitchen-tasks" and scale == "full" else None)
    monkeypatch.setattr(results, "load_provenance", lambda name, scale="full":
                        {"seeds": [0, 1], "tasks": {"seen": 3, "unseen": 3}} if name == "hip_kitchen-tasks" else None)
    rows = results.hip_summary(["paint-block", "kitchen-tasks"])
    assert [(r["env"], r["planner"]) for r in rows] == [("kitchen-tasks", "hip"), ("kitchen-tasks", "hip-no-refinement")]
    assert rows[0]["seen"] == pytest.approx((90.0, 10 / np.sqrt(3))) and rows[0]["unseen"] == (50.0, 0.0)
    assert rows[0]["paper_unseen"] == (83.5, 10.2)
    assert rows[1]["paper_unseen"] is None and "seen" not in rows[1]
    # kitchen-tasks can start partly done: each row carries the do-nothing floor of the result's own tasks
    floor = results.do_nothing_floor("kitchen-tasks", "unseen", 3, [0, 1])
    assert rows[0]["do_nothing_unseen"] == rows[1]["do_nothing_unseen"] == floor and "do_nothing_seen" in rows[0]
    assert floor == pytest.approx(percent_mean_and_stderr([do_nothing_success("kitchen-tasks", "unseen", 3, seed=s) for s in (0, 1)]))
    assert results.success_summary(["kitchen-tasks"], "baselines") == []   # another notebook's result: none committed
    lines = results.success_lines(rows)
    assert len(lines) == 3 and "83.5 +- 10.2" in lines[1] and lines[2].split()[2:4] == ["-", "20.0"]
    # a paint-block result recorded before records named their scene was measured on the legacy one (the default then)
    assert results.measured_scene({"seeds": [0]}, "paint-block") == "legacy"
    assert results.measured_scene({"scene": "calibrated"}, "object-arrange") == "calibrated"
    assert results.measured_scene({"scene": "calibrated"}, "kitchen-tasks") is None and rows[0]["scene"] is None
    marked = results.success_lines([{**rows[0], "env": "paint-block", "scene": "another"}])
    assert marked[1].startswith("paint-block (another)  hip")
    from hip_lite.report.visualize import success_chart
    fig = success_chart(rows)      # one bar per (planner, split): hip seen and unseen, hip-no-refinement unseen
    assert len(fig.axes[0].patches) == 3


def test_released_weights_of_a_fixed_budget_are_a_finished_run(isolated_outputs, tmp_path):
    """On an empty cache, released weights of the same identity are returned as they are: no data is
    loaded and nothing trains (a full-scale notebook on a fresh machine must not retrain for hours)."""
    torch.manual_seed(0)
    trained = torch.nn.Linear(3, 1)
    identity = {"width": 3, "steps": 40}
    save_weights("fixed", trained.state_dict(), identity, retrain_command="python -m hip_lite train fixed",
                 half=False, training_curve={"steps": [9, 39], "loss": [1.0, 0.5], "seconds": [1.0, 4.0]})

    def run(identity):
        def make_loss(_):
            raise AssertionError("the data was loaded")
        model = torch.nn.Linear(3, 1)
        return train_resumable("fixed", identity, "v1", model, make_loss, 40, 1e-2, cache=ArtifactCache(tmp_path),
                               warm_start=released_run("fixed", identity))
    result = run(identity)
    assert result.done and result.from_release and result.log.steps_done == 40
    assert torch.equal(result.model.weight, trained.weight)
    with pytest.raises(AssertionError, match="the data was loaded"):
        run({"width": 3, "steps": 41})   # another identity: released_run offers nothing, so it trains
    save_weights("fixed", trained.state_dict(), identity, retrain_command="python -m hip_lite train fixed",
                 half=False)   # released without its loss curve, as the LM was
    result = run(identity)
    assert result.done and result.from_release and result.log.steps == []


def test_the_plan_scrubber_counts_cases_and_frames_from_1_as_its_titles_do():
    from hip_lite.report.visualize import plan_scrubber
    videos = np.zeros((3, 16, 48, 64, 3), np.uint8)
    case, t = plan_scrubber(videos, videos, ["a", "b", "c"]).children[:2]
    assert (case.min, case.max, t.min, t.max) == (1, 3, 1, 16)


def test_the_task_browser_counts_tasks_from_1_and_shows_the_last(paint_block, monkeypatch):
    import matplotlib.pyplot as plt
    from hip_lite.report.visualize import task_browser
    titles = []
    monkeypatch.setattr(plt, "show", lambda: titles.append(plt.gca().get_title()))
    split, task = task_browser(paint_block, n=3).children[:2]
    assert split.value == "unseen" and (task.min, task.max, task.value) == (1, 3, 1)
    task.value = 3
    assert titles[-1].startswith("unseen task 3 of 3: ")
    assert titles[-1].endswith(paint_block.goal_text(paint_block.sample_tasks("unseen", 3, 0)[2]))
