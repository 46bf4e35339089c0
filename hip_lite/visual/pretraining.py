"""The video model pretrained on the pretraining corpus: our stand-in for the paper's Ego4D pretraining.

The paper pretrains its video model on Ego4D's captioned clips of people at work, then finetunes it on the
domain's videos, and finds it plans better (and its videos score a lower FVD) at 100, 75 and 50 % of the
in-domain data, the more so the less data there is. We cannot download Ego4D; the corpus (`envs.corpus`) is
captioned PyBullet clips of other objects, scenes and arm motions than the domains'. What is pretrained, and
how it differs from the paper:
- Only the noise model eps_phi. Every video model here reads its domain's released autoencoder, frozen (the
  trajectory classifier g_psi and the pick / place head read its latents, so the planner around a finetuned model
  stays the one HiP uses); the corpus clips are encoded with it.
- Without text: the captions' words ("sweeps", "falls", ...) are not the goal language's, which is all our LM
  knows, so every corpus clip reads the null text (p_uncond = 1). Pretraining teaches how an arm and objects move
  on from a first frame; finetuning teaches what the subgoals' words mean.
- Without grounding maps (the corpus has no pick and place labels): the pretrained model is ungrounded, and a
  finetuned run grows its grounding head out of it (`video_diffusion.grow`), as every released model grew out of
  its ungrounded run.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from hip_lite.core.cache import ArtifactCache
from hip_lite.core.scales import get_scale
from hip_lite.core.text import TEXT_TOKENS, TextEncoder
from hip_lite.core.training import TrainResult, train_resumable
from hip_lite.core.weights import fingerprint
from hip_lite.envs.corpus import CORPUS_CLIPS, load_corpus
from hip_lite.visual.noise_model import CODE_VERSION, DiffusionConfig, VideoDiffusion, diffusion_config, identity
from hip_lite.visual.video_autoencoder import TriplaneAutoencoder, encode_clips
from hip_lite.visual.video_diffusion import EMAModel

WEIGHTS = "video_pretrained-{env}"   # per domain: it reads the domain's autoencoder


@dataclass(frozen=True)
class PretrainConfig:
    env: str
    corpus_clips: int = CORPUS_CLIPS["full"]
    steps: int = 8000
    network: str = "full"     # the scale of the domain's video model whose network is pretrained
    seed: int = 0


def pretrain_config(env: str, scale: str) -> PretrainConfig:
    """`full` (the whole corpus) or `ci` (the ci corpus and the ci network, as many steps as it trains)."""
    full = PretrainConfig(env=env)
    if get_scale(scale).name == "full":
        return full
    return replace(full, corpus_clips=CORPUS_CLIPS["ci"], steps=diffusion_config(env, scale).steps, network="ci")


def network_config(cfg: PretrainConfig) -> DiffusionConfig:
    """The noise model pretrained: the domain's (at `cfg.network`), without grounding, always reading the null text."""
    domain = diffusion_config(cfg.env, cfg.network)
    return replace(domain, train_tasks=0, steps=cfg.steps, seed=cfg.seed, grounding_heads=0, p_uncond=1.0,
                   map_labels="own", extra_tasks=0, recovery_tasks=0)


def corpus_latents(autoencoder: TriplaneAutoencoder, n_clips: int, seed: int = 0, workers: int = 1,
                   cache: ArtifactCache | None = None) -> dict:
    """The first `n_clips` corpus clips in `autoencoder`'s latents (`encode_clips`), cached per autoencoder."""
    cache = cache or ArtifactCache()
    config = {"corpus_clips": n_clips, "seed": seed, "autoencoder": fingerprint(autoencoder)}
    return cache.get_or_build("corpus_latents", config, CODE_VERSION, lambda: encode_clips(
        autoencoder, load_corpus(n_clips, seed=seed, workers=workers, cache=cache).frames, "corpus clips"))


def _identity(cfg: PretrainConfig, autoencoder: TriplaneAutoencoder, lm: TextEncoder) -> dict:
    """The network's identity (less its domain data: it reads none), the corpus's size and the step budget (a fixed
    one: its learning rate decays to it)."""
    net = identity(network_config(cfg), autoencoder, lm)
    return {**{k: v for k, v in net.items() if k != "train_tasks"}, "corpus_clips": cfg.corpus_clips, "steps": cfg.steps}


def build(cfg: PretrainConfig, autoencoder: TriplaneAutoencoder, lm: TextEncoder) -> VideoDiffusion:
    torch.manual_seed(cfg.seed)
    return VideoDiffusion(network_config(cfg), autoencoder.cfg.latent_channels, lm.cfg.dim)


def train_pretraining(cfg: PretrainConfig, autoencoder: TriplaneAutoencoder, lm: TextEncoder,
                      minutes: float | None = None, workers: int = 1, cache: ArtifactCache | None = None) -> TrainResult:
    """Pretrain (or resume, or load) eps_phi on the corpus's latents, conditioned on each clip's first frame alone."""
    net_cfg, model = network_config(cfg), build(cfg, autoencoder, lm)

    def make_loss(net):
        d = corpus_latents(autoencoder, cfg.corpus_clips, cfg.seed, workers, cache)
        net.latent_mean.copy_(d["mean"])
        net.latent_std.copy_(d["std"])
        z, first = ((d[k] - d["mean"]) / d["std"] for k in ("z", "first"))
        text = torch.zeros(net_cfg.batch_size, TEXT_TOKENS, lm.cfg.dim)    # replaced by the null text (p_uncond 1)
        mask = torch.zeros(net_cfg.batch_size, TEXT_TOKENS, dtype=torch.bool)

        def loss_fn(net, rng):
            idx = torch.from_numpy(rng.integers(0, len(z), net_cfg.batch_size))
            return net.loss(z[idx], first[idx], text, mask, rng)
        return loss_fn

    key = _identity(cfg, autoencoder, lm)
    return train_resumable("video_pretrained", key, CODE_VERSION, model, make_loss, cfg.steps, net_cfg.lr, 0.0,
                           cfg.seed, minutes, cache, after_step=lambda net: net.update_ema(),
                           warm_start=MODEL.warm_start(key, cfg.env))


MODEL = EMAModel("video-pretrained", WEIGHTS, config=pretrain_config, build=build,
                 identity=lambda cfg, model, autoencoder, lm: _identity(cfg, autoencoder, lm), train=train_pretraining,
                 full_precision=("latent_mean", "latent_std"))


def ema_state(model: VideoDiffusion) -> dict:
    """What a finetuned run starts from (`DiffusionConfig.start` "init"): the EMA network, as a release ships it."""
    return MODEL.stored_state(model)
