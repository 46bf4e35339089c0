"""Small measurements reported in the notebooks and code (rendering speed, the video model's cost per T and
per training step)."""
from __future__ import annotations

import time

import numpy as np
import torch
from torch import nn

from hip_lite.envs.base import Domain


def render_fps(domain: Domain, meshes: bool, frames: int = 200, seed: int = 0) -> float:
    """Frames per CPU-second of the 48x64 camera with the arm at random poses. CPU time, not wall time:
    TinyRenderer draws on the calling thread, and other jobs on a loaded machine then do not count (on 2
    cores shared with three trainings, wall-clock rates fell below half)."""
    rng = np.random.default_rng(seed)
    with domain.make_env(meshes=meshes) as env:
        env.reset(domain.sample_tasks("seen", 1, seed)[0])
        poses = rng.uniform(-0.5, 0.5, (frames, 6)) + env.home_joints()
        start = time.process_time()
        for q in poses:
            env.robot.set_joint_angles(q)
            env.observe()
        return frames / (time.process_time() - start)


def triplane_shapes(T: int, channels: int = 4, h: int = 12, w: int = 16) -> dict[str, tuple]:
    """PVDM's tri-plane latent of a T-frame clip: z^T (C,H',W'), z^H (C,T,W'), z^W (C,H',T)."""
    return {"z_T": (channels, h, w), "z_H": (channels, T, w), "z_W": (channels, h, T)}


def triplane_step_seconds(T: int, batch: int = 32, width: int = 64, repeats: int = 5) -> float:
    """Seconds per forward+backward of a fixed small conv net over the three latent planes.

    A stand-in for one denoiser training step (the real denoiser comes with the visual-planning
    notebook): its cost grows with the number of latent positions, which grows linearly in T.
    """
    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(4, width, 3, padding=1), nn.SiLU(), nn.Conv2d(width, width, 3, padding=1),
                        nn.SiLU(), nn.Conv2d(width, 4, 3, padding=1))
    planes = [torch.randn(batch, *shape) for shape in triplane_shapes(T).values()]
    def step():
        loss = sum(net(z).square().mean() for z in planes)
        loss.backward()
    step()  # warm-up
    start = time.perf_counter()
    for _ in range(repeats):
        step()
    return (time.perf_counter() - start) / repeats


def diffusion_step_seconds(env: str, flush_denormal: bool = True, steps: int = 10, seed: int = 0) -> float:
    """Seconds per training step (the full-scale batch) of the released video model of `env` on its own
    training data, with denormal floats flushed to zero (as `video_diffusion` sets on import) or not: a
    trained grounding head's softmax makes them, and a CPU computes them many times slower. Builds
    the training data first if the cache lacks it (minutes)."""
    # lazy: importing the video model flushes denormals for the whole process (`visual.noise_model`),
    # which notebook 00's measurements with this module never had
    from hip_lite.task import language
    from hip_lite.visual import video_autoencoder
    from hip_lite.visual import video_diffusion as vd

    autoencoder, lm = video_autoencoder.load_released(env), language.load_released()
    model = vd.load_released(env, autoencoder, lm).train()
    data = vd.training_tensors(model.cfg, autoencoder, lm)
    optimizer = torch.optim.AdamW(model.net.parameters(), lr=model.cfg.lr)
    rng = np.random.default_rng(seed)

    def step():
        idx = torch.from_numpy(rng.integers(0, len(data["z"]), model.cfg.batch_size))
        cells = None if data["cells"] is None else data["cells"][idx]
        loss = model.loss(data["z"][idx], data["first"][idx], data["tokens"][idx], data["mask"][idx], rng, cells)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    torch.set_flush_denormal(flush_denormal)
    try:
        step()  # warm-up
        start = time.perf_counter()
        for _ in range(steps):
            step()
        return (time.perf_counter() - start) / steps
    finally:
        torch.set_flush_denormal(True)
