"""Data-parallel training (`hip_lite.core.distributed`): two gloo processes under torchrun, on CPU.

Both ranks draw different batches; with their gradients averaged they must take exactly the steps of
one process whose loss is the mean over both ranks' batches (tests/distributed_worker.py --reference),
and a run killed in the middle must resume to the same weights.
"""
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import distributed_worker

WORKER = Path(__file__).with_name("distributed_worker.py")


def torchrun(out: Path, *extra: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HIP_LITE_PROGRESS": "0",
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[1]), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                           str(WORKER), str(out), *extra], env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    assert distributed_worker.main([str(out), "--reference"]) == 0
    return torch.load(out / "rank0.pt")


def test_two_gloo_processes_match_one_process_and_a_killed_run_resumes(tmp_path, reference):
    killed = torchrun(tmp_path, "--stop-at", "15")
    assert killed.returncode != 0 and "stopped at step 15 of 40" in killed.stdout, killed.stdout + killed.stderr
    assert not (tmp_path / "rank0.pt").exists() and (tmp_path / "cache" / "ddp-test.checkpoint").exists()
    resumed = torchrun(tmp_path)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    ranks = [torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1)]
    for name, want in reference["state"].items():
        assert torch.equal(ranks[0]["state"][name], ranks[1]["state"][name]), name   # one model, not two
        assert torch.allclose(ranks[0]["state"][name], want, atol=1e-6), name
    assert len(ranks[0]["losses"]) == 40
    assert torch.allclose(torch.tensor(ranks[0]["losses"]), torch.tensor(reference["losses"]), atol=1e-6)
