"""The grounding head of the video model: its labels, its maps, that it can learn, the grown model, and
the released snapshots of its training run."""
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from hip_lite.core.cache import ArtifactCache
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.core.training import TrainLog
from hip_lite.envs import get_domain
from hip_lite.envs.oracle import oracle_states
from hip_lite.task import language
from hip_lite.visual import grounding, grounding_refit, video_diffusion
from hip_lite.visual import video_planner as vp
from hip_lite.visual.noise_model import CODE_VERSION, DiffusionConfig, VideoDiffusion, identity
from hip_lite.visual.snapshots import release_snapshots, snapshots
from hip_lite.visual.video_diffusion import _grown_from_ungrounded, grow


def _chebyshev(a: int, b: int) -> int:
    return max(abs(a // grounding.COLS - b // grounding.COLS), abs(a % grounding.COLS - b % grounding.COLS))


def test_the_pick_cell_is_where_a_block_of_the_named_colour_is():
    domain = get_domain("paint-block")
    with domain.make_env() as env:
        env.reset(domain.sample_tasks("seen", 1, 0)[0])
        subgoal = env.next_subgoal()
        named = env.blocks_of(domain.parse_subgoal(subgoal)[0])
        named_cells = [grounding.cell_of(env, env.pose(b)) for b in named]
        other_cells = [grounding.cell_of(env, env.pose(b)) for b in env.graspable_bodies() if b not in named]
        states = oracle_states(env, subgoal, FRAMES_PER_SUBGOAL)
    pick, place = grounding.grasp_cells("paint-block", states[None])[0]
    assert min(_chebyshev(pick, c) for c in named_cells) <= 1
    assert pick not in other_cells and place >= 0 and place != pick


def test_no_suction_means_no_label():
    still = np.zeros((1, FRAMES_PER_SUBGOAL, 7), dtype=np.float32)
    assert grounding.grasp_cells("paint-block", still).tolist() == [[-1, -1]]


def test_maps_have_the_canvas_layout_and_vanish_for_the_null_text():
    head = grounding.GroundingHead(latent_channels=4, text_dim=8, heads=3)
    first, text = torch.randn(2, 4, 40, 16), torch.randn(2, 12, 8)
    mask = torch.zeros(2, 12, dtype=torch.bool)
    mask[0, :5], mask[1, :1] = True, True           # a subgoal, then the null text (one token)
    maps = head.channels(first, text, mask)
    assert maps.shape == (2, 3, 40, 16)
    assert torch.allclose(maps[0, :, :12].flatten(1).amax(1), torch.ones(3))    # z^T rows: peak 1
    assert torch.allclose(maps[0, :, 12], maps[0, :, 27])                     # z^H rows: constant in time
    assert torch.allclose(maps[0, :, 28:, 0], maps[0, :, 28:, 15])            # z^W columns: constant in time
    assert maps[1].abs().max() == 0


def _named_feature_scenes(n, seed):
    """Scenes with four features at random cells and a text naming one (pick and place: that cell)."""
    rng = np.random.default_rng(seed)
    first, text = torch.zeros(n, 4, 40, 16), torch.zeros(n, 12, 4)
    cells = torch.zeros(n, 2, dtype=torch.long)
    for i in range(n):
        where = rng.choice(192, 4, replace=False)
        for feature, cell in enumerate(where):
            first[i, feature, cell // 16, cell % 16] = 3.0
        named = rng.integers(4)
        text[i, :2, named] = 1.0
        cells[i] = int(where[named])
    return first, text, torch.ones(n, 12, dtype=torch.bool), cells


def test_bilinear_labels_say_where_inside_its_cell_a_point_is():
    points = torch.tensor([[[10.0, 7.0], [33.3, 21.9]], [[float("nan")] * 2, [2.0, 2.0]]])
    targets = grounding.bilinear_targets(points)
    assert targets.shape == (2, 2, 192)
    assert torch.allclose(targets[0].sum(-1), torch.ones(2)) and targets[1, 0].sum() == 0    # no point: no label
    assert targets[1, 1, 0] == pytest.approx(1.0)                      # a cell centre: all of it in that cell
    assert torch.allclose(grounding.map_points(targets[:1]), points[:1], atol=1e-4)          # read back exactly
    assert grounding.cells_of_points(points.numpy()).tolist() == [[1 * 16 + 2, 5 * 16 + 8], [-1, 0]]


def test_point_maps_are_one_sharp_spot_where_the_map_points():
    """A map that hesitates between two places becomes the sub-cell map of the point around its peak;
    a map that already is one stays as it is."""
    points = torch.tensor([[[10.0, 7.0], [33.3, 21.9]]])
    sharp = grounding.bilinear_targets(points)
    assert torch.allclose(grounding.point_logits((sharp + 1e-9).log()).exp(), sharp, atol=1e-6)
    far = grounding.bilinear_targets(torch.tensor([[[50.0, 40.0], [5.0, 40.0]]]))
    torn = (0.6 * sharp + 0.4 * far + 1e-9).log()                       # most of it at `points`, some far off
    point = grounding.point_logits(torn).exp()
    assert torch.allclose(point, sharp, atol=1e-5)
    assert torch.allclose(grounding.map_points(torn.softmax(-1)), points, atol=1e-4)


def test_context_layers_widen_what_a_key_sees():
    """With the plain keys a pixel 24 columns away leaves a cell's score unchanged; with two dilated
    layers (`context=2`) it changes it. The plain head keeps the first releases' weight names."""
    torch.manual_seed(0)
    frames, text, mask = torch.zeros(1, 3, 48, 64), torch.randn(1, 6, 8), torch.ones(1, 6, dtype=torch.bool)
    moved = frames.clone()
    moved[0, :, 20:24, 56:60] = 1.0                                     # cells (5, 14); probe cell (5, 8)
    for context, sees in ((0, False), (2, True)):
        head = grounding.PixelGroundingHead(8, context=context)
        cell = 5 * grounding.COLS + 8
        changed = (head.logits(moved, text, mask)[0, :, cell] - head.logits(frames, text, mask)[0, :, cell]).abs().max()
        assert (changed > 1e-6) == sees, context
    plain = set(grounding.PixelGroundingHead(8).state_dict())
    assert plain == set(grounding.PixelGroundingHead(8, dim=32, width=64, context=0).state_dict())
    assert len(set(grounding.PixelGroundingHead(8, context=2).state_dict()) - plain) == 4   # 2 convs x (weight, bias)


def test_soft_labels_train_as_cross_entropy_and_skip_missing_points():
    torch.manual_seed(0)
    head = grounding.GroundingHead(latent_channels=4, text_dim=4, heads=2, dim=16, width=32)
    first, text, mask, cells = _named_feature_scenes(8, 3)
    one_hot = torch.nn.functional.one_hot(cells, 192).float()
    hard = grounding.grounding_loss(head, first, text, mask, cells)
    assert grounding.grounding_loss(head, first, text, mask, one_hot).item() == pytest.approx(hard.item(), rel=1e-5)
    one_hot[4:] = 0                                                     # the last four: no label
    kept = grounding.grounding_loss(head, first[:4], text[:4], mask[:4], cells[:4])
    assert grounding.grounding_loss(head, first, text, mask, one_hot).item() == pytest.approx(kept.item(), rel=1e-5)


def test_pixel_validation_keeps_the_weights_whose_maps_point_closest():
    torch.manual_seed(0)
    head = grounding.GroundingHead(latent_channels=4, text_dim=4, heads=2, dim=16, width=32).requires_grad_(False)
    train, val = _named_feature_scenes(64, 1), _named_feature_scenes(100, 2)
    centres = lambda cells: torch.stack([cells % 16 * 4 + 2.0, cells // 16 * 4 + 2.0], -1)   # (N, 2, 2) pixels
    train = (*train[:3], grounding.bilinear_targets(centres(train[3])))
    val = (*val[:3], centres(val[3]))
    curve = grounding.fit_early_stopped(head, train, val, steps=200, lr=3e-3, batch=32, check_every=50)
    kept = grounding.validation_scores(head, *val)
    best = min(curve, key=lambda c: c["pick_px"] + c["place_px"])
    assert kept["pick_px"] + kept["place_px"] == pytest.approx(best["pick_px"] + best["place_px"])
    assert kept["pick_px"] < 1.0 and kept["pick_exact"] > 0.5


def test_the_head_learns_to_find_the_named_feature():
    torch.manual_seed(0)
    head = grounding.GroundingHead(latent_channels=4, text_dim=4, heads=2, dim=16, width=32)
    opt = torch.optim.Adam(head.parameters(), 3e-3)
    test = _named_feature_scenes(200, 0)
    before = grounding.cell_accuracy(head, *test)["pick_exact"]
    for step in range(300):
        loss = grounding.grounding_loss(head, *_named_feature_scenes(32, 1000 + step))
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = grounding.cell_accuracy(head, *test)
    assert before < 0.1 and after["pick_exact"] > 0.8 and after["place_exact"] > 0.8


def test_a_grown_model_predicts_what_the_ungrounded_one_did():
    plain = VideoDiffusion(DiffusionConfig(width=16, heads=2, grounding_heads=0), latent_channels=4, text_dim=8)
    for p in plain.ema.parameters():                    # as if trained: nothing at its zero init
        torch.nn.init.normal_(p, std=0.05)
    ema = {k: v for k, v in plain.state_dict().items() if not k.startswith("net.")}
    grounded = VideoDiffusion(DiffusionConfig(width=16, heads=2, grounding_heads=3), latent_channels=4, text_dim=8)
    grounded.load_state_dict(grow(ema, grounded))
    z, first, text = torch.randn(2, 4, 40, 16), torch.randn(2, 4, 40, 16), torch.randn(2, 12, 8)
    mask, k = torch.ones(2, 12, dtype=torch.bool), torch.tensor([5, 700])
    assert torch.allclose(grounded.ema(z, k, first, text, mask), plain.ema(z, k, first, text, mask), atol=1e-5)
    assert grounded.ema.grounding.channels(first, text, mask).abs().max() > 0   # it does see maps


class _Stub(torch.nn.Module):
    """Stands in for the autoencoder and LM where only their fingerprint matters."""
    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))


def test_ungrounded_identity_is_that_of_the_first_releases():
    Stub = _Stub
    plain = identity(DiffusionConfig(grounding_heads=0), Stub(), Stub())
    assert "grounding_heads" not in plain and "grounding_weight" not in plain
    assert identity(DiffusionConfig(), Stub(), Stub())["grounding_heads"] == 4


def test_a_grounded_run_grows_only_where_the_ungrounded_one_left_budget(tmp_path, monkeypatch):
    monkeypatch.setattr(video_diffusion, "HEAD_PRETRAIN_STEPS", 5)
    cache, ae, lm = ArtifactCache(tmp_path), _Stub(), _Stub()
    cfg = DiffusionConfig(width=16, heads=2, steps=100)
    plain = VideoDiffusion(replace(cfg, grounding_heads=0), latent_channels=4, text_dim=8)
    log = TrainLog(list(range(100)), [1.0] * 100, [0.0] * 100)
    cache.save("video_diffusion", identity(replace(cfg, grounding_heads=0), ae, lm), CODE_VERSION,
               {"model": plain.state_dict(), "log": log})
    data = lambda: {"first": torch.randn(8, 4, 40, 16), "tokens": torch.randn(8, 12, 8),
                    "mask": torch.ones(8, 12, dtype=torch.bool), "cells": torch.randint(0, 192, (8, 2))}
    model = VideoDiffusion(cfg, latent_channels=4, text_dim=8)
    assert _grown_from_ungrounded(cfg, ae, lm, model, cache, data) is None      # its budget is used up
    state, grown_log = _grown_from_ungrounded(replace(cfg, steps=150), ae, lm, model, cache, data)
    assert grown_log.steps_done == 100 and state["ema.inp.weight"][:, 8:].abs().max() == 0
    assert torch.equal(state["ema.grounding.keys.0.weight"], state["net.grounding.keys.0.weight"])


def test_released_snapshots_stand_in_for_a_lost_training_cache(isolated_outputs):
    ae, lm = _Stub(), _Stub()
    ae.cfg, lm.cfg = SimpleNamespace(latent_channels=4), SimpleNamespace(dim=8)
    cfg = DiffusionConfig(width=16, heads=2, steps=200, snapshot_every=50, grounding_heads=0)
    cache = ArtifactCache(isolated_outputs / "training")
    for step in (50, 100, 150, 200):
        torch.manual_seed(step)
        state = {k: v for k, v in VideoDiffusion(cfg, 4, 8).state_dict().items() if not k.startswith("net.")}
        cache.save("video_diffusion.snapshot", {**identity(cfg, ae, lm), "step": step}, CODE_VERSION, state)
    assert release_snapshots(video_diffusion.MODEL, cfg, ae, lm, cache, every=100) == [100, 200]
    assert release_snapshots(video_diffusion.MODEL, cfg, ae, lm, cache, every=100) == []         # nothing twice
    assert sorted(snapshots(cfg, ae, lm, cache)) == [50, 100, 150, 200]
    fresh = snapshots(cfg, ae, lm, ArtifactCache(isolated_outputs / "another machine"))
    assert sorted(fresh) == [100, 200]
    cached = snapshots(cfg, ae, lm, cache)
    for step in (100, 200):       # the same weights, to fp16 rounding
        assert torch.allclose(fresh[step].ema.inp.weight, cached[step].ema.inp.weight, atol=1e-3)
    assert not torch.allclose(fresh[100].ema.inp.weight, fresh[200].ema.inp.weight)


def test_early_stopping_keeps_the_weights_that_found_the_most_validation_cells():
    torch.manual_seed(0)
    head = grounding.GroundingHead(latent_channels=4, text_dim=4, heads=2, dim=16, width=32).requires_grad_(False)
    train, val = _named_feature_scenes(64, 1), _named_feature_scenes(100, 2)
    log = TrainLog()
    curve = grounding.fit_early_stopped(head, train, val, steps=300, lr=3e-3, batch=32, check_every=50, log=log)
    assert [c["step"] for c in curve] == [50, 100, 150, 200, 250, 300] and log.steps_done == 300
    kept = grounding.cell_accuracy(head, *val)
    best = max(curve, key=lambda c: c["pick_exact"] + c["place_exact"])
    assert kept["pick_exact"] + kept["place_exact"] == best["pick_exact"] + best["place_exact"] > 0.5
    assert not any(p.requires_grad for p in head.parameters())     # handed back frozen, as it came


def test_a_model_trained_on_the_demonstrations_maps_reads_them_in_its_loss():
    """`map_labels="bilinear"`: the loss reads the given pick and place maps (other maps, other loss at the
    same noise); the first releases' identity has no such field."""
    torch.manual_seed(0)
    cfg = DiffusionConfig(width=16, heads=2, grounding_heads=3, map_labels="bilinear")
    model = VideoDiffusion(cfg, latent_channels=4, text_dim=8)
    for p in model.net.parameters():
        torch.nn.init.normal_(p, std=0.05)
    z, first, text = torch.randn(2, 4, 40, 16), torch.randn(2, 4, 40, 16), torch.randn(2, 12, 8)
    mask = torch.ones(2, 12, dtype=torch.bool)
    maps = lambda cell: (torch.nn.functional.one_hot(torch.full((2, 2), cell), 192).float() + 1e-9).log()
    loss = lambda logits: model.loss(z, first, text, mask, np.random.default_rng(0), pick_place_logits=logits).item()
    assert loss(maps(5)) == loss(maps(5)) != loss(maps(100))
    own = lambda c: {k for k in identity(c, SimpleNamespace(), SimpleNamespace()) if k not in ("autoencoder", "text_encoder")}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("hip_lite.visual.noise_model.fingerprint", lambda m: "x")
        assert "map_labels" in own(cfg) and "map_labels" not in own(replace(cfg, map_labels="own"))


def test_given_maps_reach_the_noise_model_in_place_of_its_heads():
    """The noise model reads the logits it is given exactly as its own head's (same output for the same
    scores), and different scores change its prediction."""
    torch.manual_seed(0)
    model = VideoDiffusion(DiffusionConfig(width=16, heads=2, grounding_heads=3), latent_channels=4, text_dim=8)
    for p in model.ema.parameters():
        torch.nn.init.normal_(p, std=0.05)
    z, first, text = torch.randn(2, 4, 40, 16), torch.randn(2, 4, 40, 16), torch.randn(2, 12, 8)
    mask, k = torch.ones(2, 12, dtype=torch.bool), torch.tensor([5, 700])
    own = model.ema.grounding.logits(first, text, mask)
    plain = model.ema(z, k, first, text, mask)
    assert torch.allclose(model.ema(z, k, first, text, mask, own), plain)
    assert not torch.allclose(model.ema(z, k, first, text, mask, own.roll(17, -1)), plain)


def test_a_model_trained_on_point_maps_reads_the_refit_heads_as_point_maps():
    torch.manual_seed(0)
    head = grounding.PixelGroundingHead(8)
    first, text = torch.randn(2, 4, 40, 16), torch.randn(2, 6, 8)
    mask, observations = torch.ones(2, 6, dtype=torch.bool), np.zeros((2, 48, 64, 3), np.uint8)
    refit = head.logits(grounding.frame_pixels(observations), text, mask)
    for labels, expected in (("own", refit), ("bilinear", grounding.point_logits(refit))):
        model = VideoDiffusion(DiffusionConfig(width=16, heads=2, grounding_heads=3, map_labels=labels), 4, 8)
        planner = vp.VideoPlanner(None, model, None, pick_place_head=head)
        logits = planner.grounding_logits(observations, first, text, mask)
        assert torch.equal(logits[:, :2], expected) and logits.shape == (2, 3, 192)


@pytest.mark.slow
def test_the_released_planner_reads_the_refit_pick_and_place_maps():
    """Paint-block's released planner takes its pick and place maps from the refit pixel head (as maps of the points
    they name, on the calibrated scene) and the free ones from the video model's head; kitchen-tasks has no refit."""
    planner = vp.VideoPlanner.released("paint-block", language.load_released())
    assert isinstance(planner.pick_place_head, grounding.PixelGroundingHead)
    domain = get_domain("paint-block")
    with domain.make_env() as env:
        observation = env.reset(domain.sample_tasks("unseen", 1, 0)[0])
        subgoal = env.next_subgoal()
    first, text, mask = planner.conditioning(observation[None], [subgoal])
    logits = planner.grounding_logits(observation[None], first, text, mask)
    refit = planner.pick_place_head.logits(grounding.frame_pixels(observation[None]), text, mask)
    if planner.model.cfg.map_labels == "bilinear":   # a model trained on maps of points reads the refit's as such
        refit = grounding.point_logits(refit)
    assert torch.equal(logits[:, :2], refit)
    assert torch.equal(logits[:, 2:], planner.model.ema.grounding.logits(first, text, mask)[:, 2:])
    assert grounding_refit.load_released("kitchen-tasks", planner.tokens.lm) is None


def test_the_calibrated_paint_block_release_is_the_wider_head(monkeypatch):
    """The released calibrated head matches its config (two dilated layers: `context`), so the planner loads it."""
    monkeypatch.setenv("HIP_LITE_SCENE", "calibrated")
    assert grounding_refit.refit_config("paint-block", "full")["context"] == 2
    head = grounding_refit.load_released("paint-block", language.load_released())
    dilations = [m.dilation for m in head.keys if isinstance(m, torch.nn.Conv2d) and m.dilation != (1, 1)]
    assert dilations == [(2, 2), (4, 4)]


@pytest.mark.slow
def test_the_refit_runs_at_ci_scale(tmp_path, capsys):
    cfg = grounding_refit.refit_config("paint-block", "ci")
    # a fresh cache for the fitted head only: its oracle datasets are the shared ci ones
    result = grounding_refit.train_refit(cfg, language.load_released(), cache=ArtifactCache(tmp_path))
    assert result.done and result.log.steps_done == cfg["steps"]
    assert result.log.smoothed()[-1] < result.log.smoothed()[0]            # the cross-entropy fell
    assert "validation cells found (exact) by the refit head: pick" in capsys.readouterr().out
