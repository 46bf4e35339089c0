"""Training the video model: eps_phi on the latents of D_video, resumable, grown from an ungrounded run.

The network and its conditioning are `noise_model`; its EMA snapshots along the way, `snapshots`. A
grounded run (the default) with nothing of its own to continue starts from the ungrounded model of the same
config, in the cache or released (`grow`): that is how the released models were made. Its step budget is
not its identity and its learning rate is constant after warm-up, so a later run with a larger budget
continues a finished one, and a --minutes stop is as releasable as a finished run.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.scales import get_scale
from hip_lite.core.scene import scene_tag
from hip_lite.core.text import GOAL_TOKENS, TEXT_TOKENS, SubgoalTokens, TextEncoder
from hip_lite.core.training import TrainLog, TrainResult, legacy_release, train_resumable
from hip_lite.core.weights import WeightsError, fingerprint, load_if_released
from hip_lite.envs import EXTRA_SEED
from hip_lite.visual.grounding import bilinear_targets, dataset_cells, dataset_points, pretrain
from hip_lite.visual.noise_model import (CODE_VERSION, STARTS, DiffusionConfig, VideoDiffusion,
                                         diffusion_config, fewer_tasks, identity, net_from_ema)
from hip_lite.visual.recovery_clips import RECOVERY_SEED, load_clips
from hip_lite.visual.snapshots import release_snapshots, save_snapshot
from hip_lite.visual.video_autoencoder import TriplaneAutoencoder, encode_video_dataset, latent_stats

HEAD_PRETRAIN_STEPS = 800      # the grounding head fitted alone before a grown model's joint training


def training_tensors(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: TextEncoder, workers: int = 1,
                     cache: ArtifactCache | None = None) -> dict:
    """D_video as the noise model trains on it: standardised latents `z` and first frames `first`, the
    subgoals' word states `tokens` and `mask`, the grounding labels `cells` (None without a grounding
    head), and the standardisation `mean` and `std`; of `train_tasks` seen tasks, `extra_tasks` more and the recovery
    clips of `recovery_tasks` more (`recovery_clips`)."""
    sets = [(cfg.train_tasks, cfg.seed, False)] + ([(cfg.extra_tasks, EXTRA_SEED, False)] if cfg.extra_tasks else []) \
        + ([(cfg.recovery_tasks, RECOVERY_SEED, True)] if cfg.recovery_tasks else [])
    parts = [_set_tensors(cfg, autoencoder, lm, n, seed, workers, cache, recovery) for n, seed, recovery in sets]
    joined = {k: None if parts[0][k] is None else torch.cat([part[k] for part in parts])
              for k in parts[0] if k not in ("mean", "std")}
    stats = parts[0] if len(parts) == 1 else latent_stats(joined["z"])
    mean, std = stats["mean"], stats["std"]
    standardise = lambda z: (z - mean) / std
    return {**joined, "mean": mean, "std": std, "z": standardise(joined["z"]), "first": standardise(joined["first"])}


def _set_tensors(cfg: DiffusionConfig, autoencoder, lm, n_tasks: int, seed: int, workers: int, cache,
                 recovery: bool = False) -> dict:
    """One dataset's latents, word states and grounding labels, not yet standardised: the oracle's clips of
    `n_tasks` tasks, or their recovery clips."""
    data = encode_video_dataset(autoencoder, cfg.env, n_tasks, seed, workers, cache, recovery)
    if cfg.condition == "goal":   # UniPi's video model: each clip's whole goal, not its subgoal
        goals = load_clips(cfg.env, n_tasks, seed, recovery, workers, cache).goals
        tokens, mask = text_tokens(cfg, lm)(list(goals))
    else:
        tokens, mask = text_tokens(cfg, lm)(data["subgoals"])
    cells = dataset_cells(cfg.env, n_tasks, seed, cache=cache, recovery=recovery) if cfg.grounding_heads else None
    maps = None
    if cfg.map_labels == "bilinear":
        maps = (bilinear_targets(dataset_points(cfg.env, n_tasks, seed, cache=cache, recovery=recovery)) + 1e-9).log()
    return dict(z=data["z"], first=data["first"], mean=data["mean"], std=data["std"], tokens=tokens, mask=mask,
                cells=cells, maps=maps)


def text_tokens(cfg: DiffusionConfig, lm: TextEncoder) -> SubgoalTokens:
    """The word states a video model of `cfg` reads: its subgoal's, or (UniPi) its goal's, which are longer."""
    return SubgoalTokens(lm, GOAL_TOKENS if cfg.condition == "goal" else TEXT_TOKENS)


def train_diffusion(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: TextEncoder,
                    minutes: float | None = None, workers: int = 1, cache: ArtifactCache | None = None,
                    spec: "VideoModel | None" = None, init_state: dict | None = None) -> TrainResult:
    """Train (or resume / load) eps_phi on the latents of D_video; `spec` names its release (HiP's video
    model by default; UniPi's has its own). A run of `cfg.start` "init" starts from `init_state` (an EMA state,
    grounded or not: `grow`), whose fingerprint its identity records; one of "scratch" from random weights."""
    if cfg.start not in STARTS:
        raise ValueError(f"unknown start {cfg.start!r}; valid starts: {', '.join(STARTS)}")
    if (cfg.start == "init") != (init_state is not None):
        raise ValueError("a video model run starts from init_state exactly when its config's start is 'init'")
    spec = spec or MODEL
    model = untrained(cfg, autoencoder, lm)
    cache = cache or ArtifactCache()
    loaded = {}

    def training_data() -> dict:
        if not loaded:        # loaded once, and only if there is training left to do
            loaded.update(training_tensors(cfg, autoencoder, lm, workers, cache))
        return loaded

    def make_loss(net):
        d = training_data()
        net.latent_mean.copy_(d["mean"])
        net.latent_std.copy_(d["std"])
        z, first, tokens, mask, cells, maps = d["z"], d["first"], d["tokens"], d["mask"], d["cells"], d["maps"]
        pick = lambda labels, idx: None if labels is None else labels[idx]

        def loss_fn(net, rng):
            idx = torch.from_numpy(rng.integers(0, len(z), cfg.batch_size))
            return net.loss(z[idx], first[idx], tokens[idx], mask[idx], rng, pick(cells, idx), pick(maps, idx))
        return loss_fn

    key = identity(cfg, autoencoder, lm)
    if init_state is not None:
        key["init_weights"] = fingerprint(init_state)

    def after_step(net: VideoDiffusion) -> None:
        net.update_ema()
        if int(net.ema_updates) % cfg.snapshot_every == 0:
            save_snapshot(cache, key, int(net.ema_updates), spec.stored_state(net))

    def from_release() -> tuple[dict, TrainLog] | None:
        """Continue from the released weights when they are this very model (same identity); else a
        grounded model grows out of the same model without grounding (`_grown_from_ungrounded`)."""
        if cfg.start == "scratch":   # random weights; a grounding head fitted alone first, as from any other start
            _fit_head(cfg, model, training_data)
            return model.state_dict(), TrainLog()
        if cfg.start == "init":
            return _from_init(init_state, cfg, model, training_data)
        state = load_if_released(spec.weights_name(cfg.env), key)   # corrupt ones raise
        if state is None:
            return _from_fewer_tasks(cfg, autoencoder, lm, spec, cache) or \
                _grown_from_ungrounded(cfg, autoencoder, lm, model, cache, training_data) or \
                _from_own_maps(cfg, autoencoder, lm, spec) or _from_legacy_scene(cfg)
        # only the EMA ships: the raw network restarts from it, which costs little this late in training
        save_snapshot(cache, key, int(state["ema_updates"]), state)
        return {**state, **net_from_ema(state)}, TrainLog.from_curve(spec.released_info(cfg.env)["training_curve"])

    return train_resumable("video_diffusion", key, CODE_VERSION, model, make_loss, cfg.steps, cfg.lr, 0.0,
                           cfg.seed, minutes, cache, after_step=after_step, extendable=True, warm_start=from_release)


def _from_fewer_tasks(cfg: DiffusionConfig, autoencoder, lm, spec, cache: ArtifactCache) -> tuple[dict, TrainLog] | None:
    """A model on D_video grown by recovery clips continues the one without them, and one grown by `extra_tasks`
    the one of the size before (`fewer_tasks`), with its log: its run in the cache (finished, or in progress: the
    furthest along), else its release, else the one before that. The data's standardisation is reset from the
    grown data (`make_loss`): the same kind of scenes, so it moves little."""
    if not (cfg.recovery_tasks or cfg.extra_tasks):
        return None
    fewer = fewer_tasks(cfg)
    parent = identity(fewer, autoencoder, lm)
    runs = [run for name in ("video_diffusion", "video_diffusion.checkpoint")
            if (run := cache.load(name, parent, CODE_VERSION)) is not None]
    if runs:
        run = max(runs, key=lambda r: r["log"].steps_done)
        return run["model"], run["log"]
    if (state := load_if_released(spec.weights_name(cfg.env), parent)) is None:
        return _from_fewer_tasks(fewer, autoencoder, lm, spec, cache)
    return {**state, **net_from_ema(state)}, TrainLog.from_curve(spec.released_info(cfg.env)["training_curve"])


def _from_own_maps(cfg: DiffusionConfig, autoencoder, lm, spec) -> tuple[dict, TrainLog] | None:
    """A model that reads the demonstrations' maps in training (`map_labels`) continues from the released
    one that read its own head's, with its log: the same network, given more precise maps."""
    if cfg.map_labels == "own":
        return None
    state = load_if_released(spec.weights_name(cfg.env), identity(replace(cfg, map_labels="own"), autoencoder, lm))
    if state is None:
        return None
    return {**state, **net_from_ema(state)}, TrainLog.from_curve(spec.released_info(cfg.env)["training_curve"])


def _from_legacy_scene(cfg: DiffusionConfig) -> tuple[dict, TrainLog] | None:
    """A calibrated-scene model's first start (hip_lite.core.scene): the legacy scene's released model of
    the same config, with an empty log. Its latents came from another autoencoder, but arm, objects and text
    look alike in both scenes; the data's standardisation is reset from the new latents (`make_loss`)."""
    if scene_tag({"env": cfg.env}) is None or cfg.condition != "subgoal":   # HiP's legacy model reads subgoals
        return None
    if (state := legacy_release(MODEL.weights_name(cfg.env), cfg.train_tasks)) is None:
        return None
    state["ema_updates"] = torch.zeros((), dtype=torch.long)   # steps count from this start
    return {**state, **net_from_ema(state)}, TrainLog()


def _ungrounded_state(cfg: DiffusionConfig, autoencoder, lm, cache: ArtifactCache) -> tuple[dict, TrainLog] | None:
    """The EMA state and log of this model without grounding: a run in the cache, else released weights."""
    parent = identity(replace(cfg, grounding_heads=0), autoencoder, lm)
    for name in ("video_diffusion", "video_diffusion.checkpoint"):    # a finished run, or one in progress
        if (run := cache.load(name, parent, CODE_VERSION)) is not None:
            return {k: v for k, v in run["model"].items() if not k.startswith("net.")}, run["log"]
    if (state := load_if_released(MODEL.weights_name(cfg.env), parent)) is None:
        return None
    return state, TrainLog.from_curve(MODEL.released_info(cfg.env)["training_curve"])


def _grown_from_ungrounded(cfg, autoencoder, lm, model: VideoDiffusion, cache, training_data) -> tuple[dict, TrainLog] | None:
    """A grounded model's start from a trained ungrounded one (`grow`), its grounding head first fitted
    alone to the labels (`grounding.pretrain`, ~1 min: after 1,000 joint steps from an unfitted head it
    found the pick cell, or a neighbour, in 0.66 of unseen paint-block clips, from a fitted one in 0.89),
    with the ungrounded run's log. This is how the released grounded models were made: an ungrounded
    run, then grounded steps. Only where that run has used less than the step budget."""
    found = _ungrounded_state(cfg, autoencoder, lm, cache) if cfg.grounding_heads else None
    if found is None or found[1].steps_done >= cfg.steps:   # no budget left for grounded steps: start afresh
        return None
    return _grown_state(found[0], cfg, model, training_data), found[1]


def _from_init(init_state: dict, cfg: DiffusionConfig, model: VideoDiffusion, training_data) -> tuple[dict, TrainLog]:
    """A run's start from given EMA weights (e.g. pretrained on the corpus without text or grounding): grown to
    `model` where it has a grounding head, its steps counted from zero."""
    state = _grown_state(init_state, cfg, model, training_data)
    state["ema_updates"] = torch.zeros((), dtype=torch.long)
    return state, TrainLog()


def _grown_state(ema_state: dict, cfg: DiffusionConfig, model: VideoDiffusion, training_data) -> dict:
    """`model`'s state grown from `ema_state` (`grow`), a grounding head it lacked first fitted alone."""
    model.load_state_dict(grow(ema_state, model))
    if not any(k.startswith("ema.grounding.") for k in ema_state):
        _fit_head(cfg, model, training_data)
    return model.state_dict()


def _fit_head(cfg: DiffusionConfig, model: VideoDiffusion, training_data) -> None:
    """Fit `model`'s grounding head (if it has one) alone to D_video's labels (`grounding.pretrain`), EMA copy too."""
    if model.net.grounding is None:
        return
    d = training_data()   # no more head steps than the run has joint ones (a ci run's 40 would be outweighed)
    pretrain(model.net.grounding, d["first"], d["tokens"], d["mask"], d["cells"], min(HEAD_PRETRAIN_STEPS, cfg.steps),
             seed=cfg.seed)
    model.ema.grounding.load_state_dict(model.net.grounding.state_dict())


def grow(ungrounded_ema: dict, model: VideoDiffusion) -> dict:
    """A state for the grounded `model` from an ungrounded model's EMA state: every shared weight copied,
    the grounding head as `model` initialised it, the input convolution's new channels at zero. The grown
    model so predicts exactly what the ungrounded one did and learns to use the maps from there."""
    state = dict(model.state_dict())
    for key, value in ungrounded_ema.items():
        if key == "ema.inp.weight":
            extra = state[key].shape[1] - value.shape[1]
            value = torch.cat([value, torch.zeros(value.shape[0], extra, *value.shape[2:])], 1)
        state[key] = value
    return {**state, **net_from_ema(state)}


def untrained(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: TextEncoder) -> VideoDiffusion:
    """The network exactly as `train_diffusion` initialises it (for before/after comparisons)."""
    torch.manual_seed(cfg.seed)
    return VideoDiffusion(cfg, autoencoder.cfg.latent_channels, lm.cfg.dim)


@torch.no_grad()
def denoising_loss(model: VideoDiffusion, autoencoder: TriplaneAutoencoder, lm: TextEncoder, env: str,
                   train_tasks: int, seed: int = 0, draws: int = 4, limit: int = 256) -> float:
    """The training loss over D_video's first `limit` latents (all of a ci dataset) with fixed noise
    (`draws` noise draws each): a low-variance number to compare a model before and after training
    (minibatch losses are noisy); the limit keeps it to seconds on a full-scale dataset."""
    data = encode_video_dataset(autoencoder, env, train_tasks, seed)
    z, first = [((data[key] - data["mean"]) / data["std"])[:limit] for key in ("z", "first")]
    tokens, mask = SubgoalTokens(lm)(data["subgoals"][:limit])
    rng = np.random.default_rng([seed, 99])
    return float(np.mean([model.diffusion_loss(z, first, tokens, mask, rng).item() for _ in range(draws)]))


@dataclass(frozen=True)
class EMAModel(TrainedModel):
    """A noise model of which only the EMA network ships (it is what samples; the raw one stays in the training
    cache and restarts from the EMA)."""

    def stored_state(self, model: VideoDiffusion) -> dict:
        return {k: v for k, v in model.state_dict().items() if not k.startswith("net.")}

    def restored_state(self, state: dict) -> dict:
        return {**state, **net_from_ema(state)}


@dataclass(frozen=True)
class VideoModel(EMAModel):
    """HiP's video model: its EMA network ships with the run's snapshots so far (`snapshots.release_snapshots`)."""

    def release(self, env, cfg, result, autoencoder, lm):
        path = super().release(env, cfg, result, autoencoder, lm)
        release_snapshots(self, cfg, autoencoder, lm)
        return path


MODEL = VideoModel("video-diffusion", "video_diffusion-{env}", config=diffusion_config,
                    build=lambda cfg, autoencoder, lm: VideoDiffusion(cfg, autoencoder.cfg.latent_channels, lm.cfg.dim),
                    identity=lambda cfg, model, autoencoder, lm: identity(cfg, autoencoder, lm), train=train_diffusion,
                    full_precision=("latent_mean", "latent_std"), releases_stopped_runs=True)


def load_released(env: str, autoencoder: TriplaneAutoencoder, lm: TextEncoder) -> VideoDiffusion:
    """The released full-scale video model of `env`, reading `autoencoder`'s latents and `lm`'s words."""
    return MODEL.load_released(env, autoencoder, lm)


def released_steps(env: str) -> int:
    """How many steps the released model of `env` has trained (its budget may be larger: its domain settings)."""
    return TrainLog.from_curve(MODEL.released_info(env)["training_curve"]).steps_done


def require_released(env: str, scale: str = "full") -> None:
    """At full scale, raise unless the released model of `env` has trained its full step budget: a
    full-scale notebook evaluates finished models and must not start hours of training (or report a
    part-trained one). Below full scale a notebook trains its own small model: nothing to check."""
    if get_scale(scale).name != "full":
        return
    done, budget = released_steps(env), diffusion_config(env, "full").steps
    if done < budget:
        raise WeightsError(f"the released video model of {env} has trained {done:,} of its {budget:,} steps; "
                           f"train it on first: {MODEL.retrain_command(env)}")
