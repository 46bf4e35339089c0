"""What `python -m hip_lite train MODEL` can train, by name."""
from __future__ import annotations

import contextlib

from hip_lite.scales import get_scale
from hip_lite.training import TrainResult, without_releases


def _inverse_dynamics(encoder: str):
    def train(env: str, scale: str, minutes: float | None, workers: int, release: bool) -> TrainResult:
        from hip_lite import inverse_dynamics as inv

        result = inv.train_inverse_dynamics(inv.inverse_dynamics_config(env, encoder, scale), minutes, workers)
        if release and result.done and not result.from_release and get_scale(scale).name == "full":
            inv.release(result)
        return result
    return train


def _language_model(env: str, scale: str, minutes: float | None, workers: int, release: bool) -> TrainResult:
    from hip_lite import language

    result = language.train_language_model(language.language_model_config(scale), minutes)
    if release and result.done and not result.from_release and get_scale(scale).name == "full":
        language.release(result)
    return result


def _subgoal_classifier(env: str, scale: str, minutes: float | None, workers: int, release: bool) -> TrainResult:
    from hip_lite import language, task_planning

    lm = language.load_released() if get_scale(scale).name == "full" else \
        language.train_language_model(language.language_model_config(scale)).model
    result = task_planning.train_classifier(task_planning.classifier_config(env, scale), lm, minutes, workers)
    if release and result.done and not result.from_release and get_scale(scale).name == "full":
        task_planning.release(result, lm)
    return result


def _video_autoencoder(env: str, scale: str, minutes: float | None, workers: int, release: bool) -> TrainResult:
    from hip_lite import video_autoencoder as vae

    result = vae.train_autoencoder(vae.autoencoder_config(env, scale), minutes, workers)
    if release and result.done and not result.from_release and get_scale(scale).name == "full":
        vae.release(result)
    return result


def _frozen_video_inputs(env: str, scale: str):
    """The autoencoder and LM a video model builds on: always the released ones, at every scale, since
    a model trained on a briefly trained autoencoder's latents has nothing to learn from."""
    from hip_lite import language, video_autoencoder as vae

    return vae.load_released(env), language.load_released()


def _video_diffusion(env: str, scale: str, minutes: float | None, workers: int, release: bool) -> TrainResult:
    from hip_lite import video_diffusion as vd

    autoencoder, lm = _frozen_video_inputs(env, scale)
    result = vd.train_diffusion(vd.diffusion_config(env, scale), autoencoder, lm, minutes, workers)
    # its step count is a budget (constant learning rate): a run stopped by --minutes is as releasable
    # as a finished one, and a later run continues from the release
    if release and not result.from_release and get_scale(scale).name == "full":
        vd.release(result, autoencoder, lm)
    return result


def _grounding_refit(env: str, scale: str, minutes: float | None, workers: int, release: bool) -> TrainResult:
    """The pick and place head refit alone after the video model (at ci scale on a few tasks, not released)."""
    from hip_lite import grounding_refit as gr

    _, lm = _frozen_video_inputs(env, scale)
    cfg = gr.refit_config(env, scale)
    result = gr.refit(lm, cfg)
    if release and get_scale(scale).name == "full":
        gr.release(result, lm, cfg)
    found = result["after"]
    print(f"validation cells found (exact) by the refit head: pick {found['pick_exact']:.3f}, "
          f"place {found['place_exact']:.3f} ({result['clips']:,} training clips, {result['seconds']:.0f} s)")
    head = gr.PixelGroundingHead(lm.cfg.dim)
    head.load_state_dict(result["state"])
    return TrainResult(head, result["log"], True)


def _trajectory_classifier(env: str, scale: str, minutes: float | None, workers: int, release: bool) -> TrainResult:
    from hip_lite import trajectory_classifier as tc

    autoencoder, _ = _frozen_video_inputs(env, scale)
    result = tc.train_trajectory_classifier(tc.trajectory_classifier_config(env, scale), autoencoder, minutes, workers)
    if release and result.done and not result.from_release and get_scale(scale).name == "full":
        tc.release(result, autoencoder)
    return result


TRAINABLE = {
    "language-model": _language_model,          # text only; the same LM serves every domain
    "subgoal-classifier": _subgoal_classifier,
    "inverse-dynamics-resnet": _inverse_dynamics("resnet"),
    "inverse-dynamics-vit": _inverse_dynamics("vit"),
    "video-autoencoder": _video_autoencoder,             # train before the two below: they read its latents
    "video-diffusion": _video_diffusion,
    "grounding-refit": _grounding_refit,                 # pick / place maps refit alone on more demonstrations
    "trajectory-classifier": _trajectory_classifier,
}


def train_model(name: str, env: str, scale: str, minutes: float | None = None, workers: int = 1,
                release: bool = False, retrain: bool = False) -> TrainResult:
    """Train model `name` (not from its released weights if `retrain`); raises ValueError listing the trainable models."""
    if name not in TRAINABLE:
        raise ValueError(f"unknown model {name!r}; trainable models: {', '.join(TRAINABLE)}")
    get_scale(scale)
    with without_releases() if retrain else contextlib.nullcontext():
        return TRAINABLE[name](env, scale, minutes, workers, release)
