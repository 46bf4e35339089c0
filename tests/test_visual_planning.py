"""Visual planning: tri-plane shapes, the noise schedule, guidance, g_psi's corruption, the video distance."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from conftest import flushes_denormals
from hip_lite.action import inverse_dynamics
from hip_lite.core.scene import calibrated
from hip_lite.core.weights import WeightsError
from hip_lite.envs import SETTINGS, get_domain
from hip_lite.report import results
from hip_lite.task import language
from hip_lite.task.video_likelihood import elbo_choice, elbo_choice_generated
from hip_lite.visual import diffusion, noise_model, video_diffusion
from hip_lite.visual import plan_evaluation as pe
from hip_lite.visual import trajectory_classifier as tc
from hip_lite.visual import video_autoencoder as vae
from hip_lite.visual import video_planner as vp
from hip_lite.visual.guidance import HIP_SETTING
from hip_lite.visual.noise_model import DiffusionConfig, VideoDiffusion
from hip_lite.visual.trajectory_classifier import TrajectoryClassifier, TrajectoryClassifierConfig, swap_neighbours
from hip_lite.visual.video_autoencoder import (AutoencoderConfig, TriplaneAutoencoder, autoencoder_config, foreground_weights,
                                               reconstruction_loss, to_unit)
from hip_lite.visual.snapshots import snapshots
from hip_lite.visual.video_metrics import (FEATURES, another_case, frame_encoder, shuffled_frames, still_frames,
                                          video_distance, video_measure)


@pytest.fixture(scope="module")
def autoencoder():
    torch.manual_seed(0)
    return TriplaneAutoencoder(AutoencoderConfig(width=8)).eval()


def test_triplane_shapes(autoencoder):
    video = torch.randint(0, 256, (2, 16, 48, 64, 3), dtype=torch.uint8)
    z = autoencoder.encode(video)
    C = autoencoder.cfg.latent_channels
    assert tuple(z.shape) == (2, C, 12 + 16 + 12, 16)    # [z^T: 12x16, z^H: T x 16, z^W: 12 x T]
    z_t, z_h, z_w = autoencoder.unpack(z)
    assert (tuple(z_t.shape[2:]), tuple(z_h.shape[2:]), tuple(z_w.shape[2:])) == ((12, 16), (16, 16), (12, 16))
    assert torch.equal(autoencoder.pack([z_t, z_h, z_w]), z)
    assert tuple(autoencoder.decode(z).shape) == (2, 16, 3, 48, 64)
    assert reconstruction_loss(to_unit(video), to_unit(video)).item() == 0.0


def test_motion_foreground_weighs_what_moves_on_a_textured_floor():
    """On a striped floor the table-colour weights cover most pixels; the motion weights cover the moving
    square (and not the stripes), which is why kitchen-tasks' autoencoder uses them."""
    video = torch.zeros(1, 16, 48, 64, 3, dtype=torch.uint8)
    video[..., ::4, :, :] = 200                       # floor stripes: every fourth row, static
    for t in range(16):
        video[0, t, 20:28, 2 + 3 * t:10 + 3 * t] = torch.tensor([0, 255, 0], dtype=torch.uint8)
    x = to_unit(video)
    square = (video[..., 1] == 255)[:, :, None]        # (B, T, 1, H, W), as the weights
    colour, motion = foreground_weights(x, "table-colour"), foreground_weights(x, "motion")
    assert (colour[~square] > 1.5).float().mean() > 0.2          # the stripes count as foreground
    assert (motion[~square] > 1.5).float().mean() < 0.01 and motion[square].min() > 4.9
    assert autoencoder_config("kitchen-tasks", "full").foreground == "motion"
    assert autoencoder_config("paint-block", "full").foreground == "table-colour"
    with pytest.raises(ValueError, match="unknown foreground"):
        foreground_weights(x, "edges")


def test_triplane_needs_equal_widths(autoencoder):
    with pytest.raises(ValueError, match="T == W'"):
        autoencoder.pack([torch.zeros(1, 4, 12, 16), torch.zeros(1, 4, 16, 16), torch.zeros(1, 4, 12, 8)])


def test_triplane_planes_see_their_axes(autoencoder):
    """z^T ignores frame order only up to the temporal mixing; z^H and z^W must change when frames are swapped."""
    video = torch.randint(0, 256, (1, 16, 48, 64, 3), dtype=torch.uint8)
    swapped = video[:, torch.tensor([1, 0] + list(range(2, 16)))]
    _, h1, w1 = autoencoder.unpack(autoencoder.encode(video))
    _, h2, w2 = autoencoder.unpack(autoencoder.encode(swapped))
    assert not torch.allclose(h1[:, :, :2], h2[:, :, :2]) and not torch.allclose(w1[..., :2], w2[..., :2])


def test_noise_schedule_identities():
    k = torch.arange(diffusion.K)
    a = diffusion.alpha_bar(k)
    assert a[0] > 0.999 and a[-1] < 1e-3 and torch.all(a[1:] <= a[:-1])
    z0, noise = torch.randn(8, 4, 40, 16), torch.randn(8, 4, 40, 16)
    ks = torch.randint(0, diffusion.K, (8,))
    z_k = diffusion.q_sample(z0, ks, noise)
    v = diffusion.v_target(z0, ks, noise)
    eps = diffusion.eps_from_v(z_k, ks, v)
    assert torch.allclose(eps, noise, atol=1e-4)
    low = ks < 900   # at the noisiest steps z_0 = (z_k - ...) / sqrt(abar) amplifies float error
    assert torch.allclose(diffusion.z0_from_eps(z_k, ks, eps)[low], z0[low], atol=1e-3)
    w = diffusion.min_snr_weight(k)
    assert torch.all(w > 0) and torch.all(w <= 1)


def test_cfg_combination():
    unc, cond = torch.randn(3, 5), torch.randn(3, 5)
    assert torch.equal(diffusion.cfg_combine(unc, cond, 0.0), unc)
    assert torch.allclose(diffusion.cfg_combine(unc, cond, 1.0), cond)
    assert torch.allclose(diffusion.cfg_combine(unc, cond, 4.0), unc + 4 * (cond - unc))


def _point_mass_denoiser(target: torch.Tensor):
    """The exact eps for data that is always `target`: eps = (z_k - sqrt(abar) target) / sqrt(1 - abar)."""
    def denoise(z_k, k):
        a = diffusion.alpha_bar(k).reshape(-1, *([1] * (z_k.dim() - 1)))
        eps = (z_k - a.sqrt() * target) / (1 - a).sqrt()
        return eps, eps
    return denoise


def test_ddim_recovers_a_point_mass():
    target = torch.full((2, 4, 40, 16), 0.7)
    out = diffusion.ddim_sample(_point_mass_denoiser(target), tuple(target.shape), steps=10,
                                generator=torch.Generator().manual_seed(0))
    assert torch.allclose(out, target, atol=1e-3)


def test_guidance_with_zero_weight_equals_the_unguided_sampler():
    target = torch.zeros(2, 4, 40, 16)
    noise = torch.randn(2, 4, 40, 16, generator=torch.Generator().manual_seed(1))

    def log_prob(z, k):   # a classifier preferring latents near +1
        return -((z - 1.0) ** 2).flatten(1).sum(1)
    common = dict(shape=tuple(target.shape), steps=5, noise=noise)
    plain = diffusion.ddim_sample(_point_mass_denoiser(target), **common)
    zero = diffusion.ddim_sample(_point_mass_denoiser(target), log_prob=log_prob, omega_prime=0.0, **common)
    guided = diffusion.ddim_sample(_point_mass_denoiser(target), log_prob=log_prob, omega_prime=0.05, **common)
    assert torch.equal(plain, zero)
    assert log_prob(guided, None).mean() > log_prob(plain, None).mean()   # the gradient pulls toward +1


def test_ddim_rejects_bad_step_counts():
    with pytest.raises(ValueError, match="DDIM steps"):
        diffusion.ddim_timesteps(0)


def test_noise_model_shapes_and_null_text():
    cfg = DiffusionConfig(width=16, heads=2)
    model = VideoDiffusion(cfg, latent_channels=4, text_dim=32)
    z, first = torch.randn(3, 4, 40, 16), torch.randn(3, 4, 40, 16)
    text, mask = torch.randn(3, 12, 32), torch.ones(3, 12, dtype=torch.bool)
    out = model.net(z, torch.tensor([0, 500, 999]), first, text, mask)
    assert out.shape == z.shape
    null, null_mask = model.net.null_tokens(3)
    assert null_mask.sum(1).tolist() == [1, 1, 1]
    eps_unc, eps_cond = model.denoiser(first, text, mask)(z, torch.tensor([10, 10, 10]))
    assert eps_unc.shape == eps_cond.shape == z.shape
    loss = model.loss(z, first, text, mask, np.random.default_rng(0))
    assert loss.ndim == 0 and torch.isfinite(loss)


def test_the_video_model_flushes_denormal_floats():
    # set on importing visual.noise_model (above): a confident grounding map's denormals slow a CPU 1.5x
    assert flushes_denormals()
    assert (torch.tensor([1e-37]) * 1.0).item() > 0.0


def test_swap_neighbours_is_a_local_permutation():
    video = np.arange(16)[:, None, None, None] * np.ones((16, 2, 2, 3), dtype=np.int64)
    out = swap_neighbours(video, np.random.default_rng(0))
    order = out[:, 0, 0, 0]
    assert sorted(order.tolist()) == list(range(16)) and order.tolist() != list(range(16))
    assert np.abs(order - np.arange(16)).max() <= 5   # frames only move locally


def test_trajectory_classifier_shapes():
    model = TrajectoryClassifier(TrajectoryClassifierConfig(width=8), 4, (12, 16, 12))
    z = torch.randn(5, 4, 40, 16, requires_grad=True)
    k = torch.zeros(5, dtype=torch.long)
    assert model(z, k).shape == (5,)
    grad, = torch.autograd.grad(model.log_prob(z, k).sum(), z)
    assert grad.shape == z.shape and torch.all(model.log_prob(z, k) <= 0)


@pytest.mark.slow
@pytest.mark.parametrize("env", ["object-arrange", "kitchen-tasks"])
def test_video_distance_ranks_the_known_cases(env):
    """Real < its autoencoder round trip < the released model < an early snapshot < an untrained model (on the
    calibrated scene: the early snapshot trained on from the legacy release, so only < untrained), shuffled frames
    worse than real, another case's real video at chance (1), in the corpus-trained MAE features (both domains'
    early snapshots ship with the weights)."""
    lm = language.load_released()
    cases = pe.unseen_subgoal_cases(env, 2)[:8]
    real = np.stack([c.oracle_video for c in cases])
    planner = vp.VideoPlanner.released(env, lm, steps=10)
    encoder = frame_encoder()

    def plans(model):
        swapped = vp.VideoPlanner(planner.autoencoder, model, planner.tokens, planner.classifier, steps=10,
                                  pick_place_head=planner.pick_place_head)
        return pe.plan_cases(swapped, cases)[0]

    untrained = VideoDiffusion(planner.model.cfg, planner.autoencoder.cfg.latent_channels, lm.cfg.dim)
    early = snapshots(planner.model.cfg, planner.autoencoder, lm)[4000]
    roundtrip = planner.autoencoder.decode_numpy(planner.autoencoder.encode_numpy(real))
    distance = {name: video_distance(encoder, real, videos) for name, videos in [
        ("real", real), ("roundtrip", roundtrip), ("released", plans(planner.model)), ("early", plans(early)),
        ("untrained", plans(untrained)), ("shuffled", shuffled_frames(real, np.random.default_rng(0))),
        ("another case", another_case(real)), ("still", still_frames(real))]}
    assert distance["real"] == 0.0 and distance["another case"] == pytest.approx(1.0)
    # a calibrated model's first snapshot is 4,000 steps on from the legacy release, not early in its training
    trained = ["released"] if calibrated(env) else ["released", "early"]
    ranked = [distance[k] for k in ["roundtrip", *trained, "untrained"]]
    assert ranked == sorted(ranked) and distance["early"] < distance["untrained"], distance
    # still and shuffled frames are both further than the released plans; which of the two is further depends on the
    # scene (legacy object-arrange: still; calibrated, whose larger objects move more pixels: shuffled)
    assert distance["untrained"] > 1.0 and min(distance["still"], distance["shuffled"]) > distance["released"], distance
    with pytest.raises(ValueError, match="N >= 2"):
        video_distance(encoder, real[:1], real[:1])


@pytest.mark.slow
def test_grasp_errors_of_the_oracles_own_trajectories():
    """The oracle's videos as plans pick and place where the oracle does (to the inverse dynamics'
    precision) at a block's height; another case's trajectory misses; a still video never uses the suction."""
    cases = pe.unseen_subgoal_cases("paint-block", 2)
    model = inverse_dynamics.load_released("paint-block", "resnet")
    oracle = pe.grasp_errors("paint-block", cases, np.stack([c.oracle_video for c in cases]), model)
    assert oracle["suction_used"] == 1.0 and oracle["pick_cm"] < 1.0 and oracle["place_cm"] < 1.0
    # a block's top is 4 cm above the table, a little higher in a bowl; the plan is the oracle here
    assert 3.5 < oracle["oracle_pick_height_cm"] < 6.5
    assert abs(oracle["pick_height_cm"] - oracle["oracle_pick_height_cm"]) < 0.5
    assert oracle["shuffled"]["pick_cm"] > 5.0
    still = np.stack([np.repeat(c.observation[None], len(c.oracle_video), 0) for c in cases])
    frozen = pe.grasp_errors("paint-block", cases, still, model)
    assert frozen["suction_used"] == 0.0 and np.isnan(frozen["pick_cm"]) and np.isnan(frozen["pick_height_cm"])


@pytest.mark.slow
def test_follow_plans_outcomes():
    """The oracle's own videos achieve every subgoal; a still video holds nothing; p_psi following the
    video of another case from this start holds the wrong object or nothing (never succeeds by chance here)."""
    cases = pe.unseen_subgoal_cases("paint-block", 2)
    model = inverse_dynamics.load_released("paint-block", "resnet")
    truths = np.stack([c.oracle_video for c in cases])
    assert pe.outcome_fractions(pe.follow_plans("paint-block", cases, truths, model))["done"] == 1.0
    still = np.stack([np.repeat(c.observation[None], len(c.oracle_video), 0) for c in cases])
    assert set(pe.follow_plans("paint-block", cases, still, model)) == {"no grasp"}
    swapped = pe.follow_plans("paint-block", cases, truths[::-1], model)
    assert "done" not in set(swapped) and set(swapped) <= set(pe.OUTCOMES)


def test_map_log_likelihood_peaks_at_the_cell_centre():

    maps = np.zeros((2, 12, 16))
    maps[0, 3, 5] = maps[1, 10, 0] = 1.0
    centre = lambda row, col: np.array([col * 4 + 2.0, row * 4 + 2.0])      # (column, row) pixel of a cell centre
    assert vp.map_log_likelihood(maps, np.stack([centre(3, 5), centre(10, 0)])) == pytest.approx(0.0, abs=1e-9)
    halfway = vp.map_log_likelihood(maps[:1], (centre(3, 5) + centre(3, 6))[None] / 2)
    assert halfway == pytest.approx(np.log(0.5), abs=1e-6)            # bilinear between two cell centres
    assert vp.map_log_likelihood(maps[:1], centre(9, 12)[None]) < -20


@pytest.mark.slow
def test_best_of_one_is_the_plain_sampler_and_scores_need_suction():

    planner = vp.VideoPlanner.released("paint-block", language.load_released())
    idm = inverse_dynamics.load_released("paint-block", "resnet")
    cases = pe.unseen_subgoal_cases("paint-block", 1)[:2]
    obs, subgoals = np.stack([c.observation for c in cases]), [c.subgoal for c in cases]
    plain = planner.plan(obs, subgoals, seed=3, steps=5)
    assert np.array_equal(vp.BestOfK(planner, idm, "paint-block", 1).plan(obs, subgoals, seed=3, steps=5), plain)
    maps = planner.grounding_maps(obs, subgoals).numpy()
    still = np.stack([np.repeat(c.observation[None], len(c.oracle_video), 0) for c in cases])[:, None]
    truth = np.stack([c.oracle_video for c in cases])[:, None]
    selector = vp.BestOfK(planner, idm, "paint-block", 2)
    scores = selector.scores(np.concatenate([still, truth], 1), maps)
    assert np.isneginf(scores[:, 0]).all() and np.isfinite(scores[:, 1]).all()


@pytest.mark.slow
def test_selection_study_bounds_and_chosen_plans():
    """Among k candidates, the chosen plan succeeds no more often than "any of k", which never falls as k
    grows; with one candidate all three agree; the chosen plans are `BestOfK.plan`'s (same seeds)."""
    planner = vp.VideoPlanner.released("paint-block", language.load_released())
    idm = inverse_dynamics.load_released("paint-block", "resnet")
    cases = pe.unseen_subgoal_cases("paint-block", 1)[:2]
    selector = vp.BestOfK(planner, idm, "paint-block", 2)
    study = pe.selection_study(selector, "paint-block", cases, idm, batch=1, seed=5, steps=5)
    assert sorted(study["by_k"]) == [1, 2] and study["done"].shape == (2, 2)
    one, two = study["by_k"][1], study["by_k"][2]
    assert one["selected"] == one["any"] == one["single"]
    assert two["selected"] <= two["any"] and two["single"] <= two["any"] and one["any"] <= two["any"]
    chosen = pe.plan_cases(selector, cases, batch=1, seed=5, steps=5)[0]
    assert np.array_equal(study["plans"], chosen)


@pytest.mark.slow
def test_elbo_choice_does_not_depend_on_the_candidates_order():
    """All candidates of a video share the same noise draws, so the winner is a property of the texts."""
    planner = vp.VideoPlanner.released("paint-block", language.load_released())
    cases = pe.unseen_subgoal_cases("paint-block", 1)[:2]
    videos = np.stack([c.oracle_video for c in cases])
    domain = get_domain("paint-block")
    candidates = [domain.candidate_subgoals(domain.goal_text(c.task)) for c in cases]
    chosen = elbo_choice(planner, videos, candidates, draws=4)
    flipped = elbo_choice(planner, videos, [c[::-1] for c in candidates], draws=4)
    assert [c[i] for c, i in zip(candidates, chosen)] == [c[::-1][i] for c, i in zip(candidates, flipped)]
    same = elbo_choice(planner, videos[:1], [[candidates[0][0]] * 3], draws=4)
    assert same.tolist() == [0]   # equal texts tie; the first wins
    observations = np.stack([c.observation for c in cases])
    generated = elbo_choice_generated(planner, observations, candidates, draws=2, seed=3, steps=4)
    assert all(0 <= i < len(c) for c, i in zip(candidates, generated))
    assert np.array_equal(generated, elbo_choice_generated(planner, observations, candidates, draws=2, seed=3, steps=4))


def test_a_full_scale_notebook_refuses_a_part_trained_video_model(monkeypatch):
    """Notebook 03 at full scale evaluates finished models: one released below its step budget is a clear
    error naming the command that trains it on, not hours of training inside the notebook."""
    done = video_diffusion.released_steps("object-arrange")
    budget = lambda steps: replace(SETTINGS["object-arrange"], diffusion={"steps": steps})
    monkeypatch.setitem(SETTINGS, "object-arrange", budget(done))
    video_diffusion.require_released("object-arrange")
    monkeypatch.setitem(SETTINGS, "object-arrange", budget(done + 1000))
    with pytest.raises(WeightsError, match="train video-diffusion --env object-arrange"):
        video_diffusion.require_released("object-arrange")


def test_a_curve_keeps_the_committed_points_below_its_first_step_marked_with_their_commit():

    committed = [{"step": 2000, "measured_at": "aaa"}, {"step": 4000}, {"step": 6000}]
    curve = [{"step": 6000, "plan_success": 0.5}, {"step": 8000}]
    joined = results.with_earlier_points(curve, committed, "bbb")
    assert [p["step"] for p in joined] == [2000, 4000, 6000, 8000]
    assert [p.get("measured_at") for p in joined] == ["aaa", "bbb", None, None]   # this run's own points unmarked
    assert joined[2]["plan_success"] == 0.5                                        # a step measured again is this run's
    assert results.with_earlier_points(curve, None, None) == curve


def test_a_result_committed_before_the_video_distance_shows_its_fvd_proxy_by_name():
    now = {"shuffled_video_distance": 0.9, "video_features": FEATURES}
    assert video_measure(now) == ("video_distance", "shuffled_video_distance", "video distance")
    assert video_measure({"shuffled_video_distance": 0.9})[2] == "video distance (earlier: p_psi features)"
    assert video_measure({"shuffled_fvd_proxy": 14.0}) == ("fvd_proxy", "shuffled_fvd_proxy", "FVD-proxy (earlier measure)")


def test_earlier_curve_points_measured_in_other_features_keep_all_but_their_video_distance(monkeypatch):
    earlier = {"training_curve": [{"step": 2000, "plan_success": 0.1, "video_distance": 0.7}]}
    monkeypatch.setattr(results, "load_provenance", lambda name, scale="full": {"commit": "aaa"})
    curve = [{"step": 4000, "plan_success": 0.5, "video_distance": 0.3}]
    for features, kept in ((None, None), (FEATURES, 0.7)):
        monkeypatch.setattr(results, "load_result", lambda name, scale="full": {**earlier, "video_features": features})
        joined = results.with_committed_history(curve, "visual_planning_x")
        assert joined[0]["plan_success"] == 0.1 and joined[0].get("video_distance") == kept and joined[1] == curve[0]


def test_committed_summary_reads_each_domains_result_and_skips_missing_ones(monkeypatch):

    hip = {"plan_success": 0.5, "video_distance": 0.1, "final_frame_error": 4.0}
    result = {"cases": 100, "settings": {HIP_SETTING: hip}, "shuffled_video_distance": 0.9, "video_features": FEATURES,
              "still_final_frame_error": 4.1, "seconds_per_subgoal": {"10": 0.3, "25": 0.6},
              "paper_seconds_per_subgoal": 7.32, "training_curve": [{"step": 30000}, {"step": 32000}]}
    monkeypatch.setattr(results, "load_result", lambda name, scale="full":
                        result if name == "visual_planning_object-arrange" and scale == "full" else None)
    rows = results.visual_planning_summary(["paint-block", "object-arrange"])
    assert [r["env"] for r in rows] == ["object-arrange"]
    assert rows[0]["model_steps"] == 32000 and rows[0]["seconds_per_subgoal"] == 0.6
    assert rows[0]["best_of_8"] is None and rows[0]["plan_success"] == 0.5
    assert (rows[0]["video_measure"], rows[0]["video_score"], rows[0]["shuffled_video_score"]) == ("video distance", 0.1, 0.9)


@pytest.mark.slow
def test_a_machine_without_the_training_cache_takes_the_released_autoencoder_and_g_psi(tmp_path, monkeypatch):
    """Full-scale notebooks call the train functions; on a fresh machine (empty cache) these must return the
    released models, not train them again (the object-arrange autoencoder took 104 minutes)."""
    monkeypatch.setenv("HIP_LITE_CACHE", str(tmp_path / "cache"))
    run = vae.train_autoencoder(vae.autoencoder_config("object-arrange", "full"))
    assert run.done and run.from_release and run.log.steps_done == vae.autoencoder_config("object-arrange", "full").steps
    autoencoder = vae.load_released("object-arrange")
    g = tc.train_trajectory_classifier(tc.trajectory_classifier_config("object-arrange", "full"), autoencoder)
    assert g.done and g.from_release
    assert all(torch.equal(a, b) for a, b in zip(run.model.state_dict().values(), autoencoder.state_dict().values()))


def test_a_grown_d_video_joins_both_sets_and_standardises_them_together(monkeypatch):
    cfg = replace(DiffusionConfig(env="object-arrange", train_tasks=2, grounding_heads=0), extra_tasks=3, recovery_tasks=4)
    z = {2: torch.zeros(4, 2, 3, 3), 3: torch.full((4, 2, 3, 3), 5.0), 4: torch.full((2, 2, 3, 3), 5.0)}
    sources = {2: (cfg.seed, False), 3: (video_diffusion.EXTRA_SEED, False), 4: (video_diffusion.RECOVERY_SEED, True)}

    def one_set(cfg, autoencoder, lm, n_tasks, seed, workers, cache, recovery=False):
        assert (seed, recovery) == sources[n_tasks]
        return dict(z=z[n_tasks], first=z[n_tasks][:, :1], mean=z[n_tasks].mean(), std=torch.ones(()),
                    tokens=torch.ones(len(z[n_tasks]), 1), mask=torch.ones(len(z[n_tasks]), 1), cells=None, maps=None)
    monkeypatch.setattr(video_diffusion, "_set_tensors", one_set)
    d = video_diffusion.training_tensors(cfg, None, None)
    assert len(d["z"]) == len(d["tokens"]) == 10 and d["cells"] is None
    assert d["mean"].flatten().tolist() == [3.0, 3.0]                        # 6 of the 10 clips at 5
    assert abs(float(d["z"].mean())) < 1e-6 and abs(float(d["z"].std()) - 1.0) < 0.05


def test_grown_d_video_latents_encode_only_the_clips_past_a_cached_smaller_set(autoencoder, monkeypatch, tmp_path):
    from types import SimpleNamespace
    from hip_lite.core.cache import ArtifactCache
    rng = np.random.default_rng(0)
    videos = rng.integers(0, 255, (7, autoencoder.cfg.T, 48, 64, 3), dtype=np.uint8)
    sizes = {1000: 3, 2000: 5, 3000: 7}        # clips of the first 1,000 / 2,000 / 3,000 tasks: a prefix each
    monkeypatch.setattr(vae, "load_clips", lambda env, n, *a, **k: SimpleNamespace(
        video=lambda: (videos[:sizes[n]], [f"w{i}" for i in range(sizes[n])])))
    encoded = []
    real = vae.encode_clips
    monkeypatch.setattr(vae, "encode_clips", lambda ae, v, what="": encoded.append(len(v)) or real(ae, v, what))
    cache = ArtifactCache(tmp_path)
    small = vae.encode_video_dataset(autoencoder, "paint-block", 1000, seed=1, cache=cache)
    grown = vae.encode_video_dataset(autoencoder, "paint-block", 3000, seed=1, cache=cache)
    assert encoded == [3, 4] and grown["subgoals"] == [f"w{i}" for i in range(7)]
    whole = real(autoencoder, videos)
    assert torch.allclose(grown["z"], whole["z"], atol=1e-5) and torch.allclose(grown["first"], whole["first"], atol=1e-5)
    assert torch.allclose(grown["std"], whole["std"], atol=1e-5) and torch.equal(grown["z"][:3], small["z"])
    vae.encode_video_dataset(autoencoder, "paint-block", 3000, seed=1, cache=cache, recovery=True)
    assert encoded[-1] == 7                    # recovery clips are not sharded: encoded whole


def _save_run(cache, name: str, identity: dict, steps: int, weight: float | None = None) -> None:
    """A video-model run of `steps` steps in `cache` under `identity`, its one weight `steps` unless given."""
    from hip_lite.core.training import TrainLog
    cache.save(name, identity, video_diffusion.CODE_VERSION, {"model": {"w": torch.full((1,), float(
        steps if weight is None else weight))}, "log": TrainLog([steps - 1], [0.0], [1.0])})


def test_each_step_of_d_videos_growth_trains_on_from_the_step_before(monkeypatch, tmp_path):
    from hip_lite.core.cache import ArtifactCache
    monkeypatch.setattr(noise_model, "GROWN_TASKS", {"object-arrange": (5, 9)})
    cfg = DiffusionConfig(env="object-arrange", extra_tasks=9)
    assert [noise_model.fewer_tasks(replace(cfg, extra_tasks=n)).extra_tasks for n in (9, 7, 5)] == [5, 5, 0]
    assert noise_model.fewer_tasks(replace(cfg, recovery_tasks=3)) == cfg
    monkeypatch.setattr(video_diffusion, "identity", lambda cfg, autoencoder, lm: {"extra": cfg.extra_tasks})
    cache = ArtifactCache(tmp_path)
    for extra, steps in ((0, 100), (5, 200)):
        _save_run(cache, "video_diffusion", {"extra": extra}, steps)
    assert video_diffusion._from_fewer_tasks(cfg, None, None, video_diffusion.MODEL, cache)[1].steps_done == 200
    cache.remove("video_diffusion", {"extra": 5}, video_diffusion.CODE_VERSION)   # no run of the step before: its own
    assert video_diffusion._from_fewer_tasks(cfg, None, None, video_diffusion.MODEL, cache)[1].steps_done == 100


def test_a_grown_d_video_continues_the_furthest_run_without_it(monkeypatch, tmp_path):
    from hip_lite.core.cache import ArtifactCache
    monkeypatch.setattr(video_diffusion, "identity", lambda cfg, autoencoder, lm: {"extra": cfg.extra_tasks})
    cache, cfg = ArtifactCache(tmp_path), DiffusionConfig(env="object-arrange", extra_tasks=5)
    assert video_diffusion._from_fewer_tasks(replace(cfg, extra_tasks=0), None, None, video_diffusion.MODEL, cache) is None
    for name, steps in (("video_diffusion", 100), ("video_diffusion.checkpoint", 300)):
        _save_run(cache, name, {"extra": 0}, steps)
    _save_run(cache, "video_diffusion.checkpoint", {"extra": 5}, 1000, weight=0.0)   # not its parent
    state, log = video_diffusion._from_fewer_tasks(cfg, None, None, video_diffusion.MODEL, cache)
    assert log.steps_done == 300 and float(state["w"]) == 300.0
    monkeypatch.setattr(video_diffusion, "identity",        # recovery clips on grown data: the grown model, else
                        lambda cfg, autoencoder, lm: {"extra": cfg.extra_tasks, "recovery": cfg.recovery_tasks})
    with_recovery = replace(cfg, recovery_tasks=7)          # the model before it (the grown one has no run here)
    for name, steps in (("video_diffusion", 100), ("video_diffusion.checkpoint", 300)):
        _save_run(cache, name, {"extra": 0, "recovery": 0}, steps)
    assert video_diffusion._from_fewer_tasks(with_recovery, None, None, video_diffusion.MODEL, cache)[1].steps_done == 300
    _save_run(cache, "video_diffusion", {"extra": 5, "recovery": 0}, 400, weight=0.0)
    assert video_diffusion._from_fewer_tasks(with_recovery, None, None, video_diffusion.MODEL, cache)[1].steps_done == 400
