"""UniPi (Table 1's video planner): a video diffusion model conditioned on the whole goal g, not a subgoal.

UniPi (Du et al., 2023) plans in video without a task level: tau_x ~ p(tau_x | g, x_1), and an inverse
dynamics model turns the video into actions. It is HiP without the LM and f_phi, so ours is built from
HiP's own parts: the same noise model, trained the same way on the same D_video clips, except that each clip
is captioned with its task's goal instead of the subgoal it carries out (`DiffusionConfig.condition =
"goal"`, the goal's first 20 words); the same autoencoder, the same grounding head (trained on the same pick
and place labels: from the goal it must find which block comes next), and HiP's released inverse dynamics.
No g_psi guidance and no refit head: those are HiP's refinements.

Where the paper's UniPi generates the whole task's video at once, ours plans T = 16 frames at a time from the
current frame and replans after executing them, until the task holds or the domain's subgoal budget is spent
(`planners/unipi.py`): the video model would otherwise have to imagine a 4-6 subgoal video in one go, which our
16-frame latent cannot hold.

Its data budget is HiP's video model's: the oracle clips of the same 1,000 train tasks, the domain's step
budget (`envs.SETTINGS`), trained from scratch (`python -m hip_lite train unipi --env ENV --scale full`).
"""
from __future__ import annotations

from dataclasses import replace

from hip_lite.core.cache import ArtifactCache
from hip_lite.core.text import TextEncoder
from hip_lite.core.training import TrainResult
from hip_lite.visual.noise_model import DiffusionConfig, VideoDiffusion, diffusion_config, identity
from hip_lite.visual.video_autoencoder import TriplaneAutoencoder
from hip_lite.visual.video_diffusion import VideoModel, train_diffusion


def unipi_config(env: str, scale: str) -> DiffusionConfig:
    """HiP's video model config at `scale`, reading the goal instead of the subgoal."""
    return replace(diffusion_config(env, scale), condition="goal")


def train_unipi(cfg: DiffusionConfig, autoencoder: TriplaneAutoencoder, lm: TextEncoder, minutes: float | None = None,
                workers: int = 1, cache: ArtifactCache | None = None) -> TrainResult:
    """Train (or resume / load) UniPi's video model: `train_diffusion` on goal-captioned clips."""
    return train_diffusion(cfg, autoencoder, lm, minutes, workers, cache, spec=MODEL)


MODEL = VideoModel("unipi", "unipi-{env}", config=unipi_config,
                    build=lambda cfg, autoencoder, lm: VideoDiffusion(cfg, autoencoder.cfg.latent_channels, lm.cfg.dim),
                    identity=lambda cfg, model, autoencoder, lm: identity(cfg, autoencoder, lm), train=train_unipi,
                    full_precision=("latent_mean", "latent_std"), releases_stopped_runs=True)
