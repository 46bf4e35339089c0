"""Small measurements reported in the notebooks (rendering speed, the video model's cost per T)."""
from __future__ import annotations

import time

import numpy as np

from hip_lite.envs.base import Domain


def render_fps(domain: Domain, meshes: bool, frames: int = 200, seed: int = 0) -> float:
    """Frames per second of the 48x64 camera with the arm at random poses."""
    rng = np.random.default_rng(seed)
    with domain.make_env(meshes=meshes) as env:
        env.reset(domain.sample_tasks("seen", 1, seed)[0])
        poses = rng.uniform(-0.5, 0.5, (frames, 6)) + env.home_joints()
        start = time.perf_counter()
        for q in poses:
            env.robot.set_joint_angles(q)
            env.observe()
        return frames / (time.perf_counter() - start)


def triplane_shapes(T: int, channels: int = 4, h: int = 12, w: int = 16) -> dict[str, tuple]:
    """PVDM's tri-plane latent of a T-frame clip: z^T (C,H',W'), z^H (C,T,W'), z^W (C,H',T)."""
    return {"z_T": (channels, h, w), "z_H": (channels, T, w), "z_W": (channels, h, T)}


def triplane_step_seconds(T: int, batch: int = 32, width: int = 64, repeats: int = 5) -> float:
    """Seconds per forward+backward of a fixed small conv net over the three latent planes.

    A stand-in for one denoiser training step (the real denoiser comes with the visual-planning
    notebook): its cost grows with the number of latent positions, which grows linearly in T.
    """
    import torch
    from torch import nn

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
