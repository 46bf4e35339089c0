from dataclasses import replace

import numpy as np
import pytest
import torch

from hip_lite.action.encoders import EncoderConfig, make_encoder
from hip_lite.action.inverse_dynamics import (InverseDynamics, inverse_dynamics_config, state_errors,
                                       train_inverse_dynamics)
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.weights import WeightsError
from hip_lite.envs.datasets import load_dataset
from hip_lite.envs.oracle import oracle_states
from hip_lite.envs.robot import actions_from_states
from hip_lite.planners import make_planner


@pytest.mark.parametrize("kind", ["resnet", "vit"])
def test_encoders_map_images_to_features(kind):
    encoder = make_encoder(EncoderConfig(kind=kind, width=8, depth=2, feature_dim=32))
    out = encoder(torch.randint(0, 255, (5, 48, 64, 3), dtype=torch.uint8))
    assert out.shape == (5, 32) and torch.isfinite(out).all()


def test_unknown_encoder():
    with pytest.raises(ValueError, match="valid encoders: resnet, vit"):
        make_encoder(EncoderConfig(kind="mlp"))


@pytest.mark.parametrize("suction_mean,held", [(1.4, True), (0.3, False)])
def test_predictions_are_unstandardised_and_actions_follow_the_papers_semantics(suction_mean, held):
    """A zero head predicts the training mean in robot units (the suction clipped to [0, 1]); a bias moves a
    joint by bias x std; actions are consecutive differences with the suction thresholded at 0.5."""
    model = InverseDynamics(inverse_dynamics_config("paint-block", "resnet", "ci"))
    mean = torch.tensor([0.1, -0.2, 0.3, 0.0, 0.5, -0.6, suction_mean])
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()
        model.head.bias[1] = 0.5
        model.state_mean.copy_(mean)
        model.state_std.fill_(2.0)
    frames = np.random.default_rng(0).integers(0, 255, (16, 48, 64, 3), dtype=np.uint8)
    states, actions = model.predict_states(frames), model.predict_actions(frames)
    expected = mean[:6].numpy() + np.array([0, 1.0, 0, 0, 0, 0])
    assert states.shape == (16, 7) and np.allclose(states[:, :6], expected, atol=1e-6)
    assert np.allclose(states[:, 6], min(suction_mean, 1.0))
    assert actions.shape == (15, 7) and np.allclose(actions[:, :6], 0.0, atol=1e-6)
    assert (actions[:, 6] == float(held)).all()


def test_short_training_beats_the_mean_state_and_resumes(tmp_path):
    cache = ArtifactCache(tmp_path)
    cfg = inverse_dynamics_config("paint-block", "resnet", "ci")
    cfg = replace(cfg, train_tasks=2, steps=60, batch_size=32)
    partial = train_inverse_dynamics(cfg, minutes=0.0, cache=cache)     # stops after one step, checkpointed
    assert not partial.done and len(partial.log.steps) == 1
    result = train_inverse_dynamics(cfg, cache=cache)                   # resumes from the checkpoint
    assert result.done and result.log.steps[0] == 0 and result.log.steps[-1] == 59
    assert result.log.smoothed(10)[-1] < 0.7 * result.log.smoothed(10)[0]
    errors = state_errors(result.model, load_dataset("paint-block", 2, cache=cache))
    assert errors["state_mse"] < errors["mean_state_mse"]


def test_resumed_training_equals_uninterrupted_training(tmp_path):
    # width 16, not 8: torch 2.13's oneDNN convolution backward segfaults on 8 channels on AVX-512 CPUs (seen on
    # an Intel Xeon @ 2.00GHz; 16 and 32 run, as does width 8 with ONEDNN_MAX_CPU_ISA=AVX2)
    cfg = replace(inverse_dynamics_config("paint-block", "resnet", "ci"), train_tasks=1, steps=6, batch_size=8,
                  encoder=EncoderConfig(width=16, depth=2, feature_dim=16))
    straight = train_inverse_dynamics(cfg, cache=ArtifactCache(tmp_path / "a"))
    cache = ArtifactCache(tmp_path / "b")
    assert not train_inverse_dynamics(cfg, minutes=0.0, cache=cache).done
    resumed = train_inverse_dynamics(cfg, cache=cache)
    assert resumed.log.losses == straight.log.losses
    for key, value in straight.model.state_dict().items():
        assert torch.equal(value, resumed.model.state_dict()[key]), key


@pytest.mark.parametrize("cut", [0, 9])   # before the subgoal, and mid-grasp (the block held)
def test_snapshot_restore_replays_identically(paint_block, paint_env, cut):
    task = next(t for t in paint_block.sample_tasks("unseen", 20, 0) if t.needs_paint[0])
    paint_env.reset(task)
    subgoal = paint_env.next_subgoal()
    assert subgoal.startswith("place white block")           # painting changes colours: restore must undo
    actions = actions_from_states(oracle_states(paint_env, subgoal, 16))
    paint_env.execute(actions[:cut])
    assert (paint_env.robot.grasped() is not None) == (cut == 9)
    obs0, snap = paint_env.observe(), paint_env.snapshot()
    first = paint_env.execute(actions[cut:])
    assert paint_env.subgoal_done(subgoal)
    paint_env.restore(snap)
    assert np.array_equal(paint_env.observe(), obs0) and not paint_env.subgoal_done(subgoal)
    second = paint_env.execute(actions[cut:])
    assert all(np.array_equal(a, b) for a, b in zip(first, second)) and paint_env.subgoal_done(subgoal)


def test_replay_planner_without_weights_names_the_training_command(monkeypatch, tmp_path):
    monkeypatch.setenv("HIP_LITE_WEIGHTS", str(tmp_path))
    with pytest.raises(WeightsError, match="no released weights.*python -m hip_lite train inverse-dynamics-resnet"):
        make_planner("replay-resnet", "paint-block")
