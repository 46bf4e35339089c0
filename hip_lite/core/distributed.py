"""Data-parallel training under `torchrun` (torch.distributed): N processes, one writer.

`torchrun --nproc_per_node N -m hip_lite train MODEL ...` starts N copies of the same command; torchrun
sets RANK / WORLD_SIZE in each. Every process builds the same model from the same seed and draws its own
batch at each step (rank 0 the batch a single process draws, so a run of one is unchanged);
DistributedDataParallel averages the gradients, so the N processes take identical optimiser steps on a
batch N times larger. Rank 0 alone writes: the dataset it generates first, checkpoints, the finished
model, a release. Outside torchrun everything here is a no-op and training is one process, as always.

The backend is gloo (CPU): our models and their data live on the CPU (no training step moves a tensor
to a GPU yet), and gloo is what DistributedDataParallel uses for CPU tensors.
"""
from __future__ import annotations

import atexit
import os
import warnings
from datetime import timedelta
from typing import Callable, TypeVar

import numpy as np
import torch
from torch import distributed as dist
from torch import nn

T = TypeVar("T")
# generous: rank 0 may generate a dataset for an hour while the others wait at the barrier
SETUP_TIMEOUT = timedelta(hours=6)


def world_size() -> int:
    """Processes training together: torchrun's WORLD_SIZE, 1 outside it."""
    return int(os.environ.get("WORLD_SIZE", "1"))


def rank() -> int:
    """This process's rank (0 outside torchrun)."""
    return int(os.environ.get("RANK", "0"))


def is_writer() -> bool:
    """Whether this process writes the cache, checkpoints and releases (rank 0)."""
    return rank() == 0


def active() -> bool:
    """Whether this process trains with others (and joins their process group on first use)."""
    if world_size() <= 1:
        return False
    if not dist.is_initialized():
        dist.init_process_group("gloo", timeout=SETUP_TIMEOUT)
        atexit.register(dist.destroy_process_group)
    return True


def step_rng(seed: int, step: int) -> np.random.Generator:
    """The batch RNG of `step` on this rank: rank 0's is a single process's, the others' their own."""
    return np.random.default_rng([seed, step] if rank() == 0 else [seed, step, rank()])


def writer_first(build: Callable[[], T]) -> T:
    """`build()` on every rank, rank 0's first: what it generates into the cache (a dataset) the others then
    load instead of generating it concurrently."""
    if not active():
        return build()
    if not is_writer():
        dist.barrier()
    out = build()
    if is_writer():
        dist.barrier()
    return out


class _Loss(nn.Module):
    """The model with its loss as forward(), so that DistributedDataParallel sees the whole step: loss
    functions call a model's own methods (`net.loss`, `net.encoder`), not only its forward."""

    def __init__(self, model: nn.Module, loss_fn: Callable[[nn.Module, np.random.Generator], torch.Tensor]):
        super().__init__()
        self.model, self.loss_fn = model, loss_fn

    def forward(self, rng: np.random.Generator) -> torch.Tensor:
        return self.loss_fn(self.model, rng)


def data_parallel(model: nn.Module, loss_fn: Callable) -> Callable[[nn.Module, np.random.Generator], torch.Tensor]:
    """`loss_fn` itself outside torchrun; under it, the same loss through DistributedDataParallel, whose
    backward leaves every rank the gradient averaged over all ranks' batches."""
    if not active():
        return loss_fn
    # a grad laid out unlike its parameter (after a permute) costs DDP a copy: no harm on the CPU, no warning
    warnings.filterwarnings("ignore", message="Grad strides do not match bucket view strides")
    ddp = nn.parallel.DistributedDataParallel(_Loss(model, loss_fn))   # a parameter no loss reaches is an error here
    return lambda _model, rng: ddp(rng)


def synced(loss: float, *flags: bool) -> tuple[float, tuple[bool, ...]]:
    """The loss averaged over ranks (the curve a single process would log) and, per flag, whether any rank
    raised it (a signal; rank 0's clock for --minutes), so that all ranks stop after the same step."""
    if not active():
        return loss, flags
    both = torch.tensor([loss, *map(float, flags)], dtype=torch.float64)
    dist.all_reduce(both)
    return float(both[0]) / world_size(), tuple(bool(f > 0) for f in both[1:])
