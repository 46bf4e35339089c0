"""The one release mechanism, the `train` registry, the per-domain settings, and what the move to folders kept."""
import sys
import types
from dataclasses import dataclass

import pytest
import torch

from hip_lite.core import figures, training
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.training import TrainLog, TrainResult
from hip_lite.core.weights import WeightsError, weights_info
from hip_lite.envs import DOMAINS, SETTINGS, domain_settings
from hip_lite.models import TRAINABLE, train_model
from hip_lite.report import results


@dataclass(frozen=True)
class TinyConfig:
    env: str = "paint-block"
    width: int = 3


def _tiny(**options) -> TrainedModel:
    declared = dict(config=lambda env, scale: TinyConfig(env), build=lambda cfg: torch.nn.Linear(cfg.width, 1),
                    identity=lambda cfg, model: {"width": cfg.width}, train=None)
    return TrainedModel("tiny-model", "tiny-{env}", **{**declared, **options})


def _run(model, done=True, from_release=False) -> TrainResult:
    return TrainResult(model, TrainLog([0, 1], [2.0, 1.0], [0.5, 1.0]), done, from_release)


def test_a_declared_model_gets_its_name_retrain_command_release_and_verified_load(isolated_outputs):
    tiny = _tiny(full_precision=("bias",))
    assert tiny.weights_name("object-arrange") == "tiny-object-arrange"
    assert tiny.retrain_command("object-arrange") == "python -m hip_lite train tiny-model --env object-arrange --scale full --release"
    torch.manual_seed(0)
    trained = torch.nn.Linear(3, 1)
    tiny.release("object-arrange", TinyConfig("object-arrange"), _run(trained))
    info = weights_info("tiny-object-arrange")
    assert info["config"] == {"width": 3} and info["training_curve"]["steps"] == [1] and info["training_seconds"] == 1.0
    loaded = tiny.load_released("object-arrange")
    assert torch.equal(loaded.bias, trained.bias)                                 # kept in fp32
    assert torch.allclose(loaded.weight, trained.weight, atol=1e-3) and not loaded.training
    changed = _tiny(identity=lambda cfg, model: {"width": 4})
    with pytest.raises(WeightsError, match="differs in: width.*train tiny-model --env object-arrange"):
        changed.load_released("object-arrange")
    with pytest.raises(WeightsError, match="no released weights.*train tiny-model --env kitchen-tasks"):
        tiny.load_released("kitchen-tasks")


def test_a_model_for_every_domain_names_any_domain_in_its_retrain_command():
    lm_like = TrainedModel("language-model", "language_model", config=None, build=None, identity=None, train=None)
    assert lm_like.weights_name("kitchen-tasks") == "language_model"
    assert lm_like.retrain_command("kitchen-tasks") == "python -m hip_lite train language-model --env paint-block --scale full --release"


def test_a_model_of_a_scene_other_than_the_default_names_its_scene_in_its_retrain_command(monkeypatch):
    lm_like = TrainedModel("language-model", "language_model", config=None, build=None, identity=None, train=None)
    for scene, prefix in (("calibrated", ""), ("legacy", "HIP_LITE_SCENE=legacy "), ("compliant", "HIP_LITE_SCENE=legacy ")):
        monkeypatch.setenv("HIP_LITE_SCENE", scene)        # the compliant cup reads the legacy models
        assert _tiny().retrain_command("paint-block") == f"{prefix}python -m hip_lite train tiny-model --env paint-block --scale full --release"
        assert _tiny().retrain_command("kitchen-tasks").startswith("python -m")      # one scene only
        assert lm_like.retrain_command().startswith("python -m")                      # read by every scene


def test_the_release_guard():
    tiny, stoppable, model = _tiny(), _tiny(releases_stopped_runs=True), torch.nn.Linear(3, 1)
    assert tiny.releasable(_run(model), "full") and not tiny.releasable(_run(model), "ci")
    assert not tiny.releasable(_run(model, from_release=True), "full")      # the released weights taken as they are
    assert not tiny.releasable(_run(model, done=False), "full")              # stopped by --minutes
    assert stoppable.releasable(_run(model, done=False), "full")


def test_every_trainable_model_declares_itself_under_its_train_name(monkeypatch):
    for name, entry in TRAINABLE.items():
        if name in ("subgoal-classifier", "video-diffusion", "grounding-refit", "trajectory-classifier", "transformer-bc",
                    "gato", "trajectory-transformer", "action-diffuser", "saycan", "unipi", "video-pretrained"):
            continue      # these load released inputs; their declarations are checked by the released weights' tests
        model, inputs = entry("paint-block", "ci")
        assert model.name == name and inputs == ()
    with pytest.raises(ValueError, match="trainable models: language-model, subgoal-classifier"):
        train_model("nope", "paint-block", "ci")


def test_cache_entries_pickled_under_the_old_module_names_still_load(tmp_path, monkeypatch):
    """A checkpoint written before the package had folders holds a `hip_lite.training.TrainLog`."""
    old = types.ModuleType("hip_lite.training")
    old.TrainLog = TrainLog
    cache = ArtifactCache(tmp_path)
    with monkeypatch.context() as m:        # pickle as the flat layout did
        m.setitem(sys.modules, "hip_lite.training", old)
        m.setattr(TrainLog, "__module__", "hip_lite.training")
        path = cache.save("run.checkpoint", {"a": 1}, "v1", {"step": 3, "log": TrainLog([0, 1, 2], [1.0, 0.9, 0.8], [0.1, 0.2, 0.3])})
    assert b"hip_lite.training" in path.read_bytes() and "hip_lite.training" not in sys.modules
    loaded = cache.load("run.checkpoint", {"a": 1}, "v1")
    assert isinstance(loaded["log"], training.TrainLog) and loaded["log"].steps_done == 3


def test_every_domain_has_one_settings_entry():
    assert list(SETTINGS) == list(DOMAINS)
    assert domain_settings("paint-block").diffusion == {"steps": 48000}
    with pytest.raises(ValueError, match="valid envs: paint-block, object-arrange, kitchen-tasks"):
        domain_settings("nope")


def test_the_closing_block_saves_only_at_full_scale_and_names_the_command(isolated_outputs, monkeypatch, capsys):
    monkeypatch.setattr(figures, "REPO_ROOT", isolated_outputs)      # full scale writes <repo>/figures/
    assert results.commit_result("demo_result", "ci", lambda: {"x": 1}, "07", seeds=[0], tasks=1, label="a: ") is None
    assert capsys.readouterr().out == "a: no full-scale result committed yet: run `python -m hip_lite reproduce --scale full --only 07`\n"
    saved = results.commit_result("demo_result", "full", lambda: {"x": 1}, "07", seeds=[0], tasks=1)
    assert saved == {"x": 1} and capsys.readouterr().out == ""
    assert results.committed_beside("demo_result", "ci") == {"x": 1} and results.committed_beside("demo_result", "full") is None
