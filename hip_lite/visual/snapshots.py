"""The video model's EMA snapshots during training: notebook 03's plan quality against training time.

A run keeps one in the training cache every `snapshot_every` steps; a release ships every
RELEASED_SNAPSHOT_EVERY-th (`hip_lite/weights/snapshots/`, fp16, ~3.7 MB each at full scale), so the curve
survives a machine without the cache (a run spread over several machines keeps only the last one's).
"""
from __future__ import annotations

from dataclasses import replace

from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.text import TextEncoder
from hip_lite.core.weights import WeightsError, load_weights
from hip_lite.visual.noise_model import (CODE_VERSION, DiffusionConfig, VideoDiffusion, fewer_tasks, identity,
                                        net_from_ema)
from hip_lite.visual.video_autoencoder import TriplaneAutoencoder

RELEASED_SNAPSHOT_EVERY = 4000  # steps between the snapshots that ship: 8 points for a 32,000-step curve
CACHE_NAME = "video_diffusion.snapshot"


def snapshot_weights_name(env: str, step: int) -> str:
    """The released snapshot of `env`'s video model at `step`, beside its weights `video_diffusion-<env>`."""
    return f"snapshots/video_diffusion-{env}-{step:05d}"


def save_snapshot(cache: ArtifactCache, key: dict, step: int, state: dict) -> None:
    """Keep an EMA state of the run keyed `key` (`noise_model.identity`) at `step` in the training cache."""
    cache.save(CACHE_NAME, {**key, "step": step}, CODE_VERSION, state)


def snapshots(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: TextEncoder,
              cache: ArtifactCache | None = None) -> dict[int, VideoDiffusion]:
    """The EMA snapshots saved so far during training, by step (for the accuracy-vs-time curve): from
    the training cache, else the released ones (`release_snapshots`); for a grounded model, those of the
    ungrounded run it grew from come first (`video_diffusion.grow`)."""
    found = {}
    for config, step, state in _snapshot_states(cfg, autoencoder, lm, cache or ArtifactCache(), released=True):
        model = VideoDiffusion(config, autoencoder.cfg.latent_channels, lm.cfg.dim)
        model.load_state_dict({**state, **net_from_ema(state)})
        found[step] = model.eval()
    return found


def _snapshot_states(cfg: DiffusionConfig, autoencoder, lm, cache: ArtifactCache, released: bool):
    """(config, step, EMA state) of every snapshot found, in training order: a grown model's runs on the smaller
    D_video it was trained on from come first (`noise_model.fewer_tasks`), and an ungrounded run before them."""
    history = [cfg]
    while history[0].extra_tasks or history[0].recovery_tasks:
        history.insert(0, fewer_tasks(history[0]))
    if cfg.grounding_heads:
        history.insert(0, replace(history[0], grounding_heads=0))
    for config in history:
        key = identity(config, autoencoder, lm)
        for step in range(config.snapshot_every, config.steps + 1, config.snapshot_every):
            # a run warm-started from released weights has no cached snapshots before its starting step
            state = cache.load(CACHE_NAME, {**key, "step": step}, CODE_VERSION)
            if state is None and released:
                try:
                    state = load_weights(snapshot_weights_name(cfg.env, step), {**key, "step": step})
                except WeightsError:
                    pass
            if state is not None:
                yield config, step, state


def release_snapshots(model: TrainedModel, cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: TextEncoder,
                      cache: ArtifactCache | None = None, every: int = RELEASED_SNAPSHOT_EVERY) -> list[int]:
    """Release the cached snapshots at every `every` steps as `model`'s (the video model's), those not
    released yet. Returns the steps released."""
    done = []
    for config, step, state in _snapshot_states(cfg, autoencoder, lm, cache or ArtifactCache(), released=False):
        name, key = snapshot_weights_name(cfg.env, step), {**identity(config, autoencoder, lm), "step": step}
        if step % every or _is_released(name, key):
            continue
        model.save(name, state, key, cfg.env)
        done.append(step)
    return done


def _is_released(name: str, key: dict) -> bool:
    try:
        load_weights(name, key)
    except WeightsError:
        return False
    return True
