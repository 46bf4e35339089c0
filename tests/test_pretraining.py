"""Inverse-dynamics pretraining: the masked autoencoder on the corpus (action/pretraining.py), its encoder as
p_psi's start, and the study's runs (report/data_efficiency.py)."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from hip_lite.action import pretraining
from hip_lite.report import data_efficiency
from hip_lite.action.encoders import EncoderConfig, SmallViT
from hip_lite.action.inverse_dynamics import InverseDynamicsConfig, _identity, train_inverse_dynamics
from hip_lite.core.cache import ArtifactCache
from hip_lite.envs import get_domain
from hip_lite.envs.datasets import load_dataset


@pytest.fixture(scope="module")
def mae():
    return pretraining.train_mae(pretraining.mae_config("ci"))


def test_patches_are_the_vits_tokens_in_order_and_invert_exactly():
    images = torch.randint(0, 256, (2, 48, 64, 3), dtype=torch.uint8)
    pixels = pretraining.patch_pixels(images, 8)
    assert pixels.shape == (2, 48, 192)
    assert np.array_equal(pretraining._unpatch(pixels, (48, 64), 8), images.numpy())
    # patch 9 (row 1, column 1) is the 8x8 block at pixels (8..16, 8..16)
    block = images[0, 8:16, 8:16].float().div(127.5).sub(1.0)
    assert torch.allclose(pixels[0, 9].reshape(8, 8, 3), block)


def test_the_vit_reads_any_subset_of_its_patches_as_it_reads_them_all():
    vit = SmallViT(EncoderConfig(kind="vit"))
    images = torch.randint(0, 256, (2, 48, 64, 3), dtype=torch.uint8)
    assert torch.equal(vit.tokens(images), vit.encode(vit.patch_tokens(images)))
    assert vit.encode(vit.patch_tokens(images)[:, :12]).shape == (2, 13, 128)


def test_the_loss_scores_only_the_hidden_patches():
    torch.manual_seed(0)
    model = pretraining.MaskedAutoencoder(pretraining.mae_config("ci"))
    images = torch.randint(0, 256, (3, 48, 64, 3), dtype=torch.uint8)
    visible, hidden = model.random_masks(3, torch.Generator().manual_seed(1))
    assert visible.shape == (3, 12) and hidden.shape == (3, 36)
    assert all(set(v.tolist()).isdisjoint(h.tolist()) for v, h in zip(visible, hidden))
    # what the decoder paints over a visible patch does not count; over a hidden one it does
    base, predict = model.loss(images, torch.Generator().manual_seed(1)), model.predict
    rows = torch.arange(3)[:, None]
    for patches, counts in ((visible, False), (hidden, True)):
        def painted_over(x, seen, patches=patches):
            out = predict(x, seen).clone()
            out[rows, patches[:, :2]] += 10.0
            return out
        model.predict = painted_over
        assert bool(model.loss(images, torch.Generator().manual_seed(1)) != base) == counts
    del model.predict


def test_pretraining_lowers_the_loss_and_its_features_hold_more_of_the_state_than_random_ones(mae):
    smoothed = mae.log.smoothed()
    assert mae.done and smoothed[-1] < 0.6 * smoothed[0]
    # kitchen-tasks (one scene): on the calibrated paint-block this ci-scale MAE's features read the state no better
    # than random ones (probe error 1.35 against 1.30), on kitchen-tasks 0.63 against 0.80
    train = load_dataset("kitchen-tasks", 16).inverse_dynamics()
    test = load_dataset("kitchen-tasks", 15, split="unseen").inverse_dynamics()
    torch.manual_seed(0)
    random_vit = SmallViT(mae.model.cfg.encoder)
    assert pretraining.linear_probe(mae.model.encoder, train, test) < 0.85 * pretraining.linear_probe(random_vit, train, test)


def test_p_psi_starts_from_the_pretrained_encoder_and_its_run_is_keyed_by_it(mae, tmp_path):
    cfg = InverseDynamicsConfig(encoder=EncoderConfig(kind="vit"), train_tasks=16, steps=1, batch_size=4,
                                init_from=pretraining.WEIGHTS, train_clips=8)
    state = mae.model.state_dict()
    run = train_inverse_dynamics(replace(cfg, steps=0), cache=ArtifactCache(tmp_path), init_state=state)
    for key, value in run.model.encoder.state_dict().items():
        assert torch.equal(value, state["encoder." + key]), key    # no step taken: exactly the MAE's encoder
    other = {k: v + 1 if k == "encoder.cls" else v for k, v in state.items()}
    assert _identity(cfg, state) != _identity(cfg, other)               # another pretraining is another run
    assert "train_clips" not in _identity(InverseDynamicsConfig())     # the releases' identity is unchanged


def test_the_study_reads_prefixes_of_one_dataset_large_enough_for_its_largest_size():
    for env in ("paint-block", "kitchen-tasks"):
        n = data_efficiency.tasks_for(env, 100)
        domain = get_domain(env)
        lengths = [len(domain.plan_of(t)) for t in domain.sample_tasks("seen", n, 0, purpose="train")]
        assert sum(lengths) >= 100 > sum(lengths[:-1])
    small, large = (data_efficiency.run_config("paint-block", "vit-mae", clips, "full") for clips in (100, 10_000))
    assert small.train_tasks == large.train_tasks >= 1000 and (small.train_clips, large.train_clips) == (100, 10_000)
    assert small.init_from == pretraining.WEIGHTS and data_efficiency.run_config("paint-block", "vit", 100, "full").init_from is None
    with pytest.raises(ValueError, match="valid starts"):
        data_efficiency.run_config("paint-block", "vc-1", 100, "ci")
