"""One release mechanism for every trained model: `TrainedModel`.

A model's module declares what is its own in one place: its `train` name and weights name, its config
preset, its network, the identity its cache entries and release are keyed by, and its training run. From
that it gets the rest: the retrain command, the warm start from its released weights, the release guard,
the release itself (fp16, checksum, provenance, loss curve: `core.weights`) and a verified load. The
`python -m hip_lite train` registry (`hip_lite.models`) lists every model with the frozen models it reads.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from torch import nn

from hip_lite.core.scales import get_scale
from hip_lite.core.scene import command_prefix
from hip_lite.core.training import TrainResult, released_run
from hip_lite.core.weights import is_released, load_weights, save_weights, weights_info

ANY_ENV = "paint-block"   # `train` needs an --env; a model that serves every domain (the LM) takes any


def loss_record(result: TrainResult) -> dict:
    """What a release records beside the weights: the thinned loss curve, the training time and the run's
    own extras (`TrainResult.record`)."""
    return {"training_curve": result.log.curve(), "training_seconds": round(result.log.seconds[-1], 1),
            **result.record}


def time_record(result: TrainResult) -> dict:
    """The training time alone (the LM's first release predates loss curves, and so its record)."""
    return {"training_seconds": round(result.log.seconds[-1], 1)}


@dataclass(frozen=True)
class TrainedModel:
    """A model that `python -m hip_lite train NAME` trains and hip_lite/weights/ ships."""
    name: str                                   # `train NAME`
    weights: str                                # its name in hip_lite/weights/; "{env}" stands for the domain
    config: Callable[[str | None, str], Any]    # (env, scale) -> the config preset
    build: Callable[..., nn.Module]             # (config, *inputs) -> the network before training
    identity: Callable[..., dict]               # (config, model, *inputs) -> what its run and release are keyed by
    train: Callable[..., TrainResult]           # (config, *inputs, minutes=, workers=) -> a resumable run
    full_precision: tuple[str, ...] = ()        # tensors released in fp32 (normalisation statistics)
    record: Callable[[TrainResult], dict] = loss_record
    releases_stopped_runs: bool = False         # a --minutes stop is as releasable as a finished run

    def weights_name(self, env: str | None = None) -> str:
        """The released weights' name for `env` (the same for every domain where there is no "{env}")."""
        return self.weights.format(env=env)

    def retrain_command(self, env: str | None = None) -> str:
        """The command that trains and releases these weights, named in every error about them."""
        per_domain = "{env}" in self.weights
        env = env if per_domain else ANY_ENV
        scene = command_prefix(env) if per_domain else ""   # its scene's own model
        return f"{scene}python -m hip_lite train {self.name} --env {env} --scale full --release"

    def warm_start(self, identity: dict, env: str | None = None) -> Callable:
        """`training.train_resumable`'s warm start: these released weights, if trained as `identity`."""
        return released_run(self.weights_name(env), identity)

    def releasable(self, result: TrainResult, scale: str) -> bool:
        """The release guard: a full-scale run trained here (not the released weights taken as they are),
        finished, or stopped by --minutes where that is as good (`releases_stopped_runs`)."""
        return (get_scale(scale).name == "full" and not result.from_release
                and (result.done or self.releases_stopped_runs))

    def stored_state(self, model: nn.Module) -> dict:
        """What ships of a trained model (all of its state unless a model says otherwise)."""
        return model.state_dict()

    def restored_state(self, state: dict) -> dict:
        """The model's state from what shipped (`stored_state`'s inverse)."""
        return state

    def save(self, name: str, state: dict, identity: dict, env: str | None, **fields) -> Path:
        """Write `state` as released weights `name` (fp16 but `full_precision`), keyed by `identity`."""
        return save_weights(name, state, identity, retrain_command=self.retrain_command(env),
                            full_precision=self.full_precision, **fields)

    def release(self, env: str | None, cfg, result: TrainResult, *inputs) -> Path:
        """Release a trained full-scale run to hip_lite/weights/, with `record`'s fields beside it."""
        return self.save(self.weights_name(env), self.stored_state(result.model),
                         self.identity(cfg, result.model, *inputs), env, **self.record(result))

    def load_released(self, env: str | None = None, *inputs) -> nn.Module:
        """The released full-scale model for `env`, verified: its checksum, and its config against the
        full preset (a mismatch names the retrain command)."""
        cfg = self.config(env, "full")
        model = self.build(cfg, *inputs)
        state = load_weights(self.weights_name(env), self.identity(cfg, model, *inputs), self.retrain_command(env))
        model.load_state_dict(self.restored_state(state))
        return model.eval()

    def load_for(self, scale: str, env: str | None = None, *inputs) -> nn.Module:
        """What a planner evaluated at `scale` reads: the released model; below `full` scale, while none is
        released, that scale's own run instead (trained into the artifact cache on first use: about a minute
        at `ci`), said on stderr. Released weights of another config, or damaged ones, raise as in
        `load_released`: only their absence falls back."""
        if get_scale(scale).name == "full" or is_released(self.weights_name(env)):
            return self.load_released(env, *inputs)
        where = f" for {env}" if "{env}" in self.weights else ""
        print(f"{self.name}: no released weights{where}; using its {scale} run (train and release the "
              f"full-scale model with: {self.retrain_command(env)})", file=sys.stderr)
        return self.train(self.config(env, scale), *inputs).model.eval()

    def released_info(self, env: str | None = None) -> dict:
        """The released weights' record: config, commit, sha256, loss curve, training time."""
        return weights_info(self.weights_name(env), self.retrain_command(env))
