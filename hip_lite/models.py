"""Every model `python -m hip_lite train MODEL` can train, with the frozen models each one reads.

A model declares itself once, in its own module (`core.release.TrainedModel`: config, network, identity,
training run); its entry here adds the inputs it trains on. Each entry imports its model's level only
when that model trains (lazy): importing the video model switches torch to flushing denormal floats
(`visual.noise_model`), which the other models never trained with.
"""
from __future__ import annotations

import contextlib

from hip_lite.core import distributed
from hip_lite.core.release import TrainedModel
from hip_lite.core.scales import get_scale
from hip_lite.core.training import TrainResult, without_releases


def _language_model(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    from hip_lite.task import language   # lazy: this level only (above)

    return language.MODEL, ()        # text only; the same LM serves every domain


def _subgoal_classifier(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    """f_phi reads the LM of its own scale (at full scale the released one)."""
    from hip_lite.task import language, subgoal_classifier   # lazy: this level only (above)

    lm = language.load_released() if get_scale(scale).name == "full" else \
        language.train_language_model(language.language_model_config(scale)).model
    return subgoal_classifier.MODEL, (lm,)


def _inverse_dynamics(encoder: str):
    def entry(env: str, scale: str) -> tuple[TrainedModel, tuple]:
        from hip_lite.action import inverse_dynamics   # lazy: this level only (above)

        return inverse_dynamics.MODELS[encoder], ()
    return entry


def _mae_vit(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    """The inverse dynamics' ViT pretrained by masked autoencoding on the corpus: one for every domain."""
    from hip_lite.action import pretraining   # lazy: this level only (above)

    return pretraining.MODEL, ()


def _video_autoencoder(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    from hip_lite.visual import video_autoencoder   # lazy: this level only (above)

    return video_autoencoder.MODEL, ()


def _released_autoencoder(env: str):
    """The autoencoder the video models build on: the released one at every scale, since a model trained
    on a briefly trained autoencoder's latents has nothing to learn from."""
    from hip_lite.visual import video_autoencoder   # lazy: this level only (above)

    return video_autoencoder.load_released(env)


def _released_lm():
    """The text encoder the video models read: the released LM at every scale, for the same reason."""
    from hip_lite.task import language   # lazy: this level only (above)

    return language.load_released()


def _video_diffusion(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    from hip_lite.visual import video_diffusion   # lazy: this level only (above)

    return video_diffusion.MODEL, (_released_autoencoder(env), _released_lm())


def _video_pretrained(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    """The Ego4D stand-in: the noise model pretrained on the corpus, in the domain's autoencoder's latents."""
    from hip_lite.visual import pretraining   # lazy: the video model

    return pretraining.MODEL, (_released_autoencoder(env), _released_lm())


def _unipi(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    """UniPi's video model (Table 1): HiP's, reading the goal instead of the subgoal."""
    from hip_lite.baselines import unipi   # lazy: the video model

    return unipi.MODEL, (_released_autoencoder(env), _released_lm())


def _grounding_refit(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    """The pick and place head refit alone after the video model (at ci scale on a few tasks, not released)."""
    from hip_lite.visual import grounding_refit   # lazy: this level only (above)

    return grounding_refit.MODEL, (_released_lm(),)


def _trajectory_classifier(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    from hip_lite.visual import trajectory_classifier   # lazy: this level only (above)

    return trajectory_classifier.MODEL, (_released_autoencoder(env),)


def _transformer_bc(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    """Table 1's Transformer BC reads w through the same frozen text encoder as the video models."""
    from hip_lite.baselines import transformer_bc   # lazy: this baseline only (above)

    return transformer_bc.MODEL, (_released_lm(),)


def _gato(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    """Table 1's Gato reads w through the same frozen text encoder as the video models."""
    from hip_lite.baselines import gato   # lazy: this baseline only (above)

    return gato.MODEL, (_released_lm(),)


def _trajectory_transformer(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    """Table 1's Trajectory Transformer reads w through the same frozen text encoder as the video models."""
    from hip_lite.baselines import trajectory_transformer   # lazy: this baseline only (above)

    return trajectory_transformer.MODEL, (_released_lm(),)


def _action_diffuser(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    """Table 1's Action Diffuser reads w through the same frozen text encoder as the video models."""
    from hip_lite.baselines import action_diffuser   # lazy: this baseline only (above)

    return action_diffuser.MODEL, (_released_lm(),)


def _saycan(env: str, scale: str) -> tuple[TrainedModel, tuple]:
    """Table 1's SayCan skill reads w through the same frozen text encoder as the video models."""
    from hip_lite.baselines import saycan   # lazy: this baseline only (above)

    return saycan.MODEL, (_released_lm(),)


TRAINABLE = {
    "language-model": _language_model,
    "subgoal-classifier": _subgoal_classifier,
    "inverse-dynamics-resnet": _inverse_dynamics("resnet"),
    "inverse-dynamics-vit": _inverse_dynamics("vit"),
    "mae-vit": _mae_vit,                                 # the VC-1 stand-in: a ViT pretrained on the corpus
    "video-autoencoder": _video_autoencoder,             # train before the three below: they read its latents
    "video-diffusion": _video_diffusion,
    "video-pretrained": _video_pretrained,               # the Ego4D stand-in: the noise model pretrained on the corpus
    "grounding-refit": _grounding_refit,                 # pick / place maps refit alone on more demonstrations
    "trajectory-classifier": _trajectory_classifier,
    "transformer-bc": _transformer_bc,                   # Table 1's baselines (hip_lite/baselines/)
    "gato": _gato,
    "trajectory-transformer": _trajectory_transformer,
    "action-diffuser": _action_diffuser,
    "saycan": _saycan,
    "unipi": _unipi,
}


def train_model(name: str, env: str, scale: str, minutes: float | None = None, workers: int = 1,
                release: bool = False, retrain: bool = False) -> TrainResult:
    """Train model `name` resumably (not from its released weights if `retrain`) and, with `release`,
    release it where `TrainedModel.releasable`; raises ValueError listing the trainable models."""
    if name not in TRAINABLE:
        raise ValueError(f"unknown model {name!r}; trainable models: {', '.join(TRAINABLE)}")
    get_scale(scale)
    model, inputs = TRAINABLE[name](env, scale)
    cfg = model.config(env, scale)
    with without_releases() if retrain else contextlib.nullcontext():
        result = model.train(cfg, *inputs, minutes=minutes, workers=workers)
    if release and distributed.is_writer() and model.releasable(result, scale):   # under torchrun rank 0 alone
        model.release(env, cfg, result, *inputs)
    return result
