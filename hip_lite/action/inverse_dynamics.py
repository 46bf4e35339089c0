"""Action planning (paper section 2.3, appendix C.3): inverse dynamics p_psi from single frames.

p_psi predicts the 7-d robot state s_t from one 48x64 frame x_t, trained with MSE on D_inv.
Actions follow from consecutive predicted states, as in the paper:
a_t[:6] = s_hat_{t+1}[:6] - s_hat_t[:6] and a_t[6] = s_hat_{t+1}[6].
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch
from torch import nn

from hip_lite.action.encoders import EncoderConfig, load_init, make_encoder
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.release import TrainedModel
from hip_lite.core.scales import get_scale
from hip_lite.core.scene import calibrated
from hip_lite.core.training import TrainResult, train_resumable
from hip_lite.core.weights import fingerprint, load_weights
from hip_lite.envs.datasets import OracleDataset, load_dataset
from hip_lite.envs.robot import N_JOINTS, STATE_DIM, actions_from_states

# The cache key's code version. Bump it when a change alters what training produces; an explicit
# version (not a source hash) keeps hours of checkpointed training valid across unrelated edits.
CODE_VERSION = "inverse-dynamics-3"  # 3: the wrist lights up while the suction is on (2: a reverted oracle dwell)


@dataclass(frozen=True)
class InverseDynamicsConfig:
    env: str = "paint-block"
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    train_tasks: int = 1000      # seen-split tasks whose oracle clips form D_inv
    steps: int = 6000
    batch_size: int = 128
    lr: float = 3e-4
    weight_decay: float = 0.01
    seed: int = 0
    init_from: str | None = None  # released-weights name of a pretrained encoder (`action.pretraining.WEIGHTS`)
    train_clips: int | None = None  # the first this many clips of D_inv (the pretraining study's sizes); None: all


def inverse_dynamics_config(env: str, encoder: str, scale: str) -> InverseDynamicsConfig:
    """The `ci` or `full` preset: full trains ~10 epochs of 1000 tasks' frames; ci a few minutes' worth."""
    base = InverseDynamicsConfig(env=env, encoder=EncoderConfig(kind=encoder))
    if calibrated(env):   # starts from the legacy scene's release (training.legacy_start): half the steps
        base = replace(base, steps=3000)
    if get_scale(scale).name == "full":
        return base
    return replace(base, train_tasks=get_scale(scale).train_tasks, steps=150, batch_size=64)


class InverseDynamics(nn.Module):
    """Encoder + linear head; predicts the state standardised by the training set's mean and std."""

    def __init__(self, cfg: InverseDynamicsConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = make_encoder(cfg.encoder)
        self.head = nn.Linear(cfg.encoder.feature_dim, STATE_DIM)
        self.register_buffer("state_mean", torch.zeros(STATE_DIM))
        self.register_buffer("state_std", torch.ones(STATE_DIM))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 (B,H,W,3) -> standardised state predictions (B,7)."""
        return self.head(self.encoder(images))

    @torch.no_grad()
    def predict_states(self, frames: np.ndarray, batch: int = 256) -> np.ndarray:
        """s_hat_t for each frame (T,H,W,3) -> (T,7) in robot units; suction clipped to [0, 1]."""
        self.eval()
        out = [self(torch.from_numpy(np.ascontiguousarray(frames[i:i + batch])))
               for i in range(0, len(frames), batch)]
        states = (torch.cat(out) * self.state_std + self.state_mean).numpy().astype(np.float64)
        states[:, N_JOINTS] = states[:, N_JOINTS].clip(0.0, 1.0)
        return states

    def predict_actions(self, frames: np.ndarray) -> np.ndarray:
        """The paper's actions from consecutive predicted states; suction thresholded at 0.5."""
        actions = actions_from_states(self.predict_states(frames))
        actions[:, N_JOINTS] = (actions[:, N_JOINTS] > 0.5).astype(float)
        return actions


def train_inverse_dynamics(cfg: InverseDynamicsConfig, minutes: float | None = None, workers: int = 1,
                           cache: ArtifactCache | None = None, init_state: dict | None = None) -> TrainResult:
    """Train (or resume, or load from the cache) p_psi on D_inv of `cfg.train_tasks` seen tasks (`train_clips`
    of their clips where set). Its encoder starts from the pretrained model `cfg.init_from` names: its release,
    or `init_state` (e.g. a ci-scale run of it)."""
    torch.manual_seed(cfg.seed)
    model = InverseDynamics(cfg)
    if cfg.init_from:
        init_state = load_weights(cfg.init_from, None) if init_state is None else init_state
        load_init(model.encoder, {k.removeprefix("encoder."): v for k, v in init_state.items()
                                  if k.startswith("encoder.")})   # an MAE's decoder is left behind
    identity = _identity(cfg, init_state)

    def make_loss(net):
        data = load_dataset(cfg.env, cfg.train_tasks, seed=cfg.seed, workers=workers, cache=cache)
        frames, states = (data if cfg.train_clips is None else data.head(cfg.train_clips)).inverse_dynamics()
        net.state_mean.copy_(torch.from_numpy(states.mean(0)).float())
        net.state_std.copy_(torch.from_numpy(states.std(0) + 1e-3).float())
        frames_t = torch.from_numpy(frames)
        target = (torch.from_numpy(states).float() - net.state_mean) / net.state_std

        def loss_fn(net, rng):
            idx = torch.from_numpy(rng.integers(0, len(frames_t), cfg.batch_size))
            return nn.functional.mse_loss(net(frames_t[idx]), target[idx])
        return loss_fn

    return train_resumable("inverse_dynamics", identity, CODE_VERSION, model, make_loss, cfg.steps,
                           cfg.lr, cfg.weight_decay, cfg.seed, minutes, cache,
                           warm_start=MODELS[cfg.encoder.kind].warm_start(identity, cfg.env))


def _identity(cfg: InverseDynamicsConfig, init_state: dict | None = None) -> dict:
    """What a run and a release are keyed by: the config (`train_clips` only where set: the releases predate
    it), and the weights a pretrained start read (a re-trained encoder is another start)."""
    identity = asdict(cfg)
    if cfg.train_clips is None:
        del identity["train_clips"]
    if cfg.init_from:
        identity["init_weights"] = fingerprint(load_weights(cfg.init_from, None) if init_state is None else init_state)
    return identity


def _declared(encoder: str) -> TrainedModel:
    return TrainedModel(f"inverse-dynamics-{encoder}", f"inverse_dynamics-{{env}}-{encoder}",
                        config=lambda env, scale: inverse_dynamics_config(env, encoder, scale), build=InverseDynamics,
                        identity=lambda cfg, model: _identity(cfg), train=train_inverse_dynamics,
                        full_precision=("state_mean", "state_std"))


MODELS = {encoder: _declared(encoder) for encoder in ("resnet", "vit")}   # p_psi per image encoder


def load_released(env: str, encoder: str) -> InverseDynamics:
    """The released full-scale p_psi for `env` with `encoder` (verified against the full preset)."""
    return MODELS[encoder].load_released(env)


def state_errors(model: InverseDynamics, data: OracleDataset, train_mean: np.ndarray | None = None) -> dict:
    """State and action MSE of p_psi on held-out trajectories, beside predicting the mean state."""
    true = data.states.astype(np.float64)                      # (N, T, 7)
    pred = np.stack([model.predict_states(clip) for clip in data.frames])
    mean = model.state_mean.numpy() if train_mean is None else train_mean
    true_actions = np.stack([actions_from_states(s) for s in true])
    pred_actions = np.stack([actions_from_states(s) for s in pred])
    per_dim = ((pred - true) ** 2).mean(axis=(0, 1))
    return {"state_mse": float(per_dim.mean()), "state_mse_per_dim": per_dim.tolist(),
            "action_mse": float(((pred_actions - true_actions) ** 2).mean()),
            "suction_accuracy": float(((pred[..., N_JOINTS] > 0.5) == (true[..., N_JOINTS] > 0.5)).mean()),
            "mean_state_mse": float(((mean - true) ** 2).mean()),
            "trajectories": len(true)}


def worst_frames(model: InverseDynamics, data: OracleDataset, k: int = 4) -> list[dict]:
    """The k held-out frames whose predicted joint angles are furthest from the truth."""
    frames, states = data.inverse_dynamics()
    pred = model.predict_states(frames)
    err = np.abs(pred[:, :N_JOINTS] - states[:, :N_JOINTS]).max(axis=1)
    return [{"frame": frames[i], "true": states[i], "pred": pred[i], "max_joint_error": float(err[i])}
            for i in np.argsort(-err)[:k]]
