"""A resumable training loop: checkpoints into the artifact cache, continues where the last run stopped.

Hours of CPU training can so be spread over several runs (`python -m hip_lite train ... --minutes N`;
the minutes count training steps only, not the dataset generation that may precede them).
Batches are drawn from an RNG seeded by (seed, step), so a resumed run sees exactly the batches
an uninterrupted one would have. Under torchrun the same loop trains data-parallel (`core.distributed`).
"""
from __future__ import annotations

import contextlib
import contextvars
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import torch
from tqdm.auto import tqdm

from hip_lite.core import distributed
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.parallel import progress_enabled
from hip_lite.core.scene import legacy_scene, scene_tag
from hip_lite.core.weights import is_released, load_if_released, weights_info

CHECKPOINT_EVERY_S = 120.0
_USE_RELEASES = contextvars.ContextVar("use_releases", default=True)


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped training after a step; a checkpoint of that step was saved first."""

    def __init__(self, name: str, step: int, steps: int, signum: int):
        super().__init__(f"{name} stopped at step {step:,} of {steps:,} and saved a checkpoint there; "
                         f"rerun the same command to continue from it")
        self.step, self.signum = step, signum


@contextlib.contextmanager
def without_releases():
    """Within it, training never starts from released weights (`train --retrain`): from scratch,
    or from this cache's own checkpoint."""
    token = _USE_RELEASES.set(False)
    try:
        yield
    finally:
        _USE_RELEASES.reset(token)


@contextlib.contextmanager
def _deferred_signals():
    """SIGINT / SIGTERM only set a flag, read between steps, so the step in progress completes and is
    checkpointed (a second signal stops at once). Only the main thread can handle signals."""
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def handler(signum, frame):
        if received:
            raise KeyboardInterrupt
        received.append(signum)

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)
                if signal.getsignal(s) is not signal.SIG_IGN}   # e.g. SIGINT in a background job stays ignored
    try:
        yield received
    finally:
        for s, h in previous.items():
            signal.signal(s, signal.SIG_DFL if h is None else h)
READS_OTHER_MODELS = ("autoencoder", "frame_encoder")   # identity keys naming the model whose outputs a model reads


@dataclass
class TrainLog:
    steps: list[int] = field(default_factory=list)
    losses: list[float] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)   # cumulative training wall time
    start_only: bool = False   # a warm start's log that marks initial weights, not a finished run (`legacy_start`)
    seconds_before: float = 0.0   # training time that went into such initial weights, counted in this run's time

    def append(self, step: int, loss: float, seconds: float) -> None:
        self.steps.append(step)
        self.losses.append(loss)
        self.seconds.append(seconds)

    def smoothed(self, window: int = 20) -> np.ndarray:
        """Running mean of the loss, for plots and 'did it fall' checks."""
        losses = np.asarray(self.losses)
        kernel = np.ones(min(window, len(losses))) / min(window, len(losses))
        return np.convolve(losses, kernel, mode="valid")

    @property
    def steps_done(self) -> int:
        """Optimiser steps taken so far (the log of a warm-started run begins with a thinned curve)."""
        return self.steps[-1] + 1 if self.steps else 0

    @classmethod
    def from_curve(cls, curve: dict) -> "TrainLog":
        """The thinned curve of released weights as the start of a log that a warm-started run extends."""
        return cls(list(curve["steps"]), list(curve["loss"]), list(curve.get("seconds", [0.0] * len(curve["steps"]))))

    def curve(self, window: int = 50, points: int = 200) -> dict:
        """A smoothed, thinned loss curve (steps, loss, seconds) small enough for a weights' metadata."""
        every = max(1, len(self.steps) // points)
        smooth = self.smoothed(window)
        offset = len(self.steps) - len(smooth)  # a running mean is shorter by window - 1
        keep = list(range(0, len(smooth), every))
        if keep and keep[-1] != len(smooth) - 1:
            keep.append(len(smooth) - 1)   # always end at the last step (a warm start continues from it)
        return {"steps": [self.steps[offset + i] for i in keep], "loss": [round(float(smooth[i]), 5) for i in keep],
                "seconds": [round(self.seconds[offset + i], 1) for i in keep]}


@dataclass
class TrainResult:
    model: torch.nn.Module
    log: TrainLog
    done: bool       # False when --minutes ran out first; rerun to continue
    from_release: bool = False   # the released weights, taken as they are (nothing was trained)
    record: dict = field(default_factory=dict)   # what else a release of this run records (a refit's validation)


def released_run(weights: str, identity: Any) -> Callable[[], tuple[dict, TrainLog] | None]:
    """A `warm_start` for train_resumable: the released weights `weights`, with their loss curve as
    the log, when they were trained with exactly this `identity`; None otherwise."""
    def warm() -> tuple[dict, TrainLog] | None:
        state = load_if_released(weights, identity)   # a corrupt release raises: it is named, not retrained
        if state is None:
            return legacy_start(weights, identity)
        curve = weights_info(weights).get("training_curve")   # the LM was released before curves were kept
        return state, TrainLog.from_curve(curve) if curve else TrainLog()
    return warm


def legacy_start(weights: str, identity: Any) -> tuple[dict, TrainLog] | None:
    """A calibrated-scene model's first start (hip_lite.core.scene): the legacy scene's release of the same
    model, as initial weights with an empty log (it then trains its whole budget); None elsewhere."""
    if scene_tag(identity) is None or any(k in identity for k in READS_OTHER_MODELS):
        return None   # a model that reads another's outputs would start from weights fitted to the legacy one's
    state = legacy_release(weights, identity.get("train_tasks"))
    return None if state is None else (state, TrainLog(start_only=True))


def legacy_release(weights: str, train_tasks: int | None) -> dict | None:
    """The legacy scene's release `weights` if trained on `train_tasks` tasks (whatever its other settings), None
    where there is none; corrupt ones raise. A smaller run (ci scale) starts afresh, as on the legacy scene."""
    with legacy_scene():
        if not is_released(weights) or weights_info(weights)["config"].get("train_tasks") != train_tasks:
            return None
        return load_if_released(weights, None)


def lr_at(step: int, steps: int, lr: float, warmup: int = 100, decay: bool = True) -> float:
    """Linear warm-up, then cosine decay to 10% of `lr` (or constant, for runs that may be extended)."""
    if step < warmup:
        return lr * (step + 1) / warmup
    if not decay:
        return lr
    progress = (step - warmup) / max(1, steps - warmup)
    return lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0))))


LossFn = Callable[[torch.nn.Module, np.random.Generator], torch.Tensor]


def train_resumable(name: str, config: Any, code_version: str, model: torch.nn.Module,
                    make_loss: Callable[[torch.nn.Module], LossFn],
                    steps: int, lr: float, weight_decay: float = 0.01, seed: int = 0,
                    minutes: float | None = None, cache: ArtifactCache | None = None,
                    after_step: Callable[[torch.nn.Module], None] | None = None,
                    extendable: bool = False,
                    warm_start: Callable[[], tuple[dict, TrainLog] | None] | None = None) -> TrainResult:
    """Train `model` for `steps` AdamW steps of `loss(model, rng)`, resuming from the cache.

    `make_loss(model)` loads the data (and may set data-derived buffers such as normalisation
    statistics, after any checkpoint or warm start has loaded: the buffers always describe this run's
    data); it is only called when there is training left to do, so loading a finished
    model never touches its dataset. `after_step(model)` runs after each optimiser step (an EMA update).

    `extendable`: `steps` is a budget, not part of the model's identity (leave it out of `config`);
    the learning rate stays constant after warm-up, and a later call with more steps continues the
    finished run instead of starting over (the video model trains for hours, over several sessions).
    A `--minutes` stop of an extendable run is saved as finished at the step it reached: with a
    constant learning rate that model is exactly what a smaller budget would have produced.

    `warm_start()`: when the cache holds neither a checkpoint nor a finished run, it may return
    (state_dict, log), e.g. the released weights of the same model (`released_run`: the cache does not
    survive a fresh machine, the weights in the repository do). Released weights of a fixed budget are a
    finished run and are returned as they are, without loading any data; an extendable run continues
    from them up to `steps`, with a fresh optimiser.

    SIGINT / SIGTERM let the step in progress finish, checkpoint it and raise `TrainingInterrupted`. A
    finished run of a fixed budget drops its checkpoint (an extendable one keeps it to continue from).
    """
    cache = cache or ArtifactCache()
    final = cache.load(name, config, code_version)
    if final is not None and (not extendable or final["log"].steps_done >= steps):
        if not extendable:   # a run finished before finished runs dropped their checkpoint
            cache.remove(name + ".checkpoint", config, code_version)
        model.load_state_dict(final["model"])
        return TrainResult(model.eval(), final["log"], True)
    ckpt = cache.load(name + ".checkpoint", config, code_version)
    if not _USE_RELEASES.get():
        warm_start = None
    warm = warm_start() if final is None and ckpt is None and warm_start is not None else None
    if warm is not None and not warm[1].start_only and (not extendable or warm[1].steps_done >= steps):
        model.load_state_dict(warm[0])
        return TrainResult(model.eval(), warm[1], True, from_release=True)
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    start_step, log = 0, TrainLog()
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        start_step, log = ckpt["step"], ckpt["log"]
    elif warm is not None:
        model.load_state_dict(warm[0])
        log = warm[1]
        log.start_only = False   # from here on it logs this run
        start_step = log.steps_done
    # After the start's weights: the buffers make_loss derives from the data (normalisation) replace any a
    # start carried. Training targets are standardised by the data's statistics, so these are the ones the
    # network learns under; a start from another scene's model brought that scene's.
    loss_fn = distributed.writer_first(lambda: make_loss(model))   # rank 0 generates, the others load

    step_loss = distributed.data_parallel(model, loss_fn)   # under torchrun, after every rank holds the same start

    def save_checkpoint(step: int) -> None:
        if not distributed.is_writer():
            return
        cache.save(name + ".checkpoint", config, code_version,
                   {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": step, "log": log})

    began, last_save = time.time(), time.time()
    offset = log.seconds[-1] if log.seconds else log.seconds_before
    model.train()
    bar = tqdm(range(start_step, steps), initial=start_step, total=steps, desc=name,
               disable=not progress_enabled() or not distributed.is_writer(), leave=False)
    step = start_step
    with _deferred_signals() as received:
        for step in bar:
            for group in optimizer.param_groups:
                group["lr"] = lr_at(step, steps, lr, decay=not extendable)
            loss = step_loss(model, distributed.step_rng(seed, step))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimizer.step()
            if after_step is not None:
                after_step(model)
            out_of_time = minutes is not None and time.time() - began > 60 * minutes and step + 1 < steps
            value, (interrupted, out_of_time) = distributed.synced(loss.item(), bool(received),
                                                                   out_of_time and distributed.is_writer())
            log.append(step, value, offset + time.time() - began)
            if step % 20 == 0:
                bar.set_postfix(loss=f"{np.mean(log.losses[-20:]):.4f}")
            if time.time() - last_save > CHECKPOINT_EVERY_S:
                save_checkpoint(step + 1)
                last_save = time.time()
            if interrupted:   # Ctrl-C or SIGTERM (on any rank): keep this step's work, as the periodic checkpoint does
                save_checkpoint(step + 1)
                bar.close()   # clears the bar's line before the caller prints the message
                model.eval()
                raise TrainingInterrupted(name, step + 1, steps, received[0] if received else signal.SIGTERM)
            if out_of_time:   # rank 0's clock decides for all
                save_checkpoint(step + 1)
                model.eval()
                if extendable and distributed.is_writer():
                    cache.save(name, config, code_version, {"model": model.state_dict(), "log": log})
                return TrainResult(model, log, False)
    model.eval()
    if extendable:
        save_checkpoint(steps)   # what a longer run continues from
    if distributed.is_writer():
        cache.save(name, config, code_version, {"model": model.state_dict(), "log": log})
        if not extendable:   # nothing continues from it now: it held the model again, and Adam's two moments
            cache.remove(name + ".checkpoint", config, code_version)
    return TrainResult(model, log, True)
