from dataclasses import replace

import pytest
import torch

from hip_lite.models import TRAINABLE
from hip_lite.report import video_pretraining as vp
from hip_lite.visual import pretraining
from hip_lite.visual import video_diffusion as vd
from hip_lite.visual.noise_model import VideoDiffusion, diffusion_config, identity


class _Stub:
    """What `identity` reads of an autoencoder or text encoder: a fingerprint of some weights."""

    def __init__(self, value: float):
        self.weight = torch.full((2,), value)

    def state_dict(self):
        return {"weight": self.weight}


def test_the_pretrained_network_is_the_domains_without_text_or_grounding():
    cfg = pretraining.pretrain_config("kitchen-tasks", "full")
    net = pretraining.network_config(cfg)
    domain = diffusion_config("kitchen-tasks", "full")
    assert (net.grounding_heads, net.p_uncond, net.width) == (0, 1.0, domain.width)
    ci = pretraining.pretrain_config("kitchen-tasks", "ci")
    assert ci.corpus_clips < cfg.corpus_clips and pretraining.network_config(ci).width == diffusion_config(
        "kitchen-tasks", "ci").width
    assert "video-pretrained" in TRAINABLE


def test_the_releases_keep_their_identity_and_each_start_has_its_own():
    ae, lm = _Stub(1.0), _Stub(2.0)
    released = diffusion_config("kitchen-tasks", "full")
    assert "start" not in identity(released, ae, lm)     # the released models predate the field
    scratch = vp.run_config("kitchen-tasks", "scratch", 1.0, "full")
    assert scratch.train_tasks == released.train_tasks and identity(scratch, ae, lm)["start"] == "scratch"
    assert vp.run_config("kitchen-tasks", "corpus", 0.5, "full").start == "init"
    assert vp.run_config("kitchen-tasks", "corpus", 0.75, "full").train_tasks == round(0.75 * released.train_tasks)
    with pytest.raises(ValueError, match="unknown start"):
        vp.run_config("kitchen-tasks", "imagenet", 1.0, "full")


def test_a_run_reads_init_weights_exactly_when_its_start_says_so():
    cfg = replace(diffusion_config("kitchen-tasks", "ci"), grounding_heads=0)
    with pytest.raises(ValueError, match="init_state"):
        vd.train_diffusion(replace(cfg, start="init"), None, None)
    with pytest.raises(ValueError, match="init_state"):
        vd.train_diffusion(cfg, None, None, init_state={})
    with pytest.raises(ValueError, match="unknown start"):
        vd.train_diffusion(replace(cfg, start="corpus"), None, None)


def test_a_start_from_given_weights_copies_them_and_counts_its_steps_from_zero():
    cfg = replace(diffusion_config("kitchen-tasks", "ci"), grounding_heads=0)
    torch.manual_seed(0)
    given = VideoDiffusion(cfg, 8, 16)
    given.ema_updates += 7
    model = VideoDiffusion(cfg, 8, 16)
    state, log = vd._from_init(pretraining.ema_state(given), cfg, model, training_data=None)
    assert log.steps_done == 0 and int(state["ema_updates"]) == 0
    for key, value in given.state_dict().items():
        if key.startswith("ema."):
            assert torch.equal(state[key], value) and torch.equal(state["net." + key[4:]], value)


def test_gaps_count_a_gain_of_pretraining_as_positive_for_both_measures():
    rows = [{"start": s, "fraction": f, "seed": seed, "plan_success": p, "video_distance": d}
            for s, f, p, d in (("scratch", 1.0, 0.6, 0.5), ("corpus", 1.0, 0.7, 0.4),
                               ("scratch", 0.5, 0.3, 0.8), ("corpus", 0.5, 0.5, 0.6)) for seed in (0, 1)]
    gains = vp.gaps(rows)
    assert gains[1.0]["plan_success"] == pytest.approx(0.1) and gains[1.0]["video_distance"] == pytest.approx(0.1)
    assert gains[0.5]["plan_success"] == pytest.approx(0.2) and gains[0.5]["video_distance"] == pytest.approx(0.2)
    fractions, mean, se = vp.by_fraction(rows, "corpus", "plan_success")
    assert fractions == [0.5, 1.0] and mean == pytest.approx([0.5, 0.7]) and se == pytest.approx([0.0, 0.0])
