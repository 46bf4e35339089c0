"""One process of tests/test_distributed.py's runs: a small regression trained by `train_resumable`.

Run under `torchrun --nproc_per_node 2` (each process draws its own batches) or alone with
`--reference` (each step's loss is the mean over the batches both ranks would draw: what data-parallel
training should reproduce). Writes each rank's final weights to OUT/rank<r>.pt; `--stop-at K` makes
the last rank send itself SIGTERM after step K, as a kill would, so a rerun has to resume.
"""
import argparse
import os
import signal
import sys
from pathlib import Path

import numpy as np
import torch
from torch import nn

from hip_lite.core import distributed
from hip_lite.core.cache import ArtifactCache
from hip_lite.core.training import TrainingInterrupted, train_resumable

STEPS, SEED, BATCH = 40, 0, 16


def regression_loss(net: nn.Module, rng: np.random.Generator) -> torch.Tensor:
    data = np.random.default_rng(123)
    x = torch.from_numpy(data.normal(size=(256, 8)).astype(np.float32))
    y = torch.sin(x @ torch.from_numpy(data.normal(size=(8, 1)).astype(np.float32)))
    idx = torch.from_numpy(rng.integers(0, len(x), BATCH))
    return nn.functional.mse_loss(net(x[idx]), y[idx])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("out", type=Path)
    parser.add_argument("--reference", action="store_true")
    parser.add_argument("--stop-at", type=int, default=None)
    args = parser.parse_args(argv)
    torch.manual_seed(SEED)
    net = nn.Sequential(nn.Linear(8, 32), nn.Tanh(), nn.Linear(32, 1))
    steps = [0]   # optimiser steps this process has taken

    def make_loss(_):
        if not args.reference:
            return regression_loss

        def both_ranks(model, rng):   # rng is step k's of rank 0; rank 1 draws with [seed, k, 1]
            return 0.5 * (regression_loss(model, rng) + regression_loss(model, np.random.default_rng([SEED, steps[0], 1])))
        return both_ranks

    last = distributed.rank() == distributed.world_size() - 1

    def after_step(_):
        steps[0] += 1
        if args.stop_at is not None and last and steps[0] == args.stop_at:
            os.kill(os.getpid(), signal.SIGTERM)

    try:
        result = train_resumable("ddp-test", {"test": 1}, "1", net, make_loss, STEPS, lr=3e-3, seed=SEED,
                                 cache=ArtifactCache(args.out / "cache"), after_step=after_step)
    except TrainingInterrupted as stopped:
        print(f"rank {distributed.rank()}: {stopped}", flush=True)
        return 3
    torch.save({"state": result.model.state_dict(), "losses": result.log.losses},
               args.out / f"rank{distributed.rank()}.pt")
    return 0


if __name__ == "__main__":
    sys.exit(main())
