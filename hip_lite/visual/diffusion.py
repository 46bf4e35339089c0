"""Denoising diffusion, the maths only (no networks): noise schedule, training target, guided DDIM.

The recipe is the one DESIGN.md section 8 measured to converge on a CPU: a cosine schedule
(Nichol & Dhariwal 2021), v-prediction (Salimans & Ho 2022) and min-SNR loss weighting
(Hang et al. 2023). The sampler is DDIM (eta = 0) with a configurable number of steps, classifier-free
guidance and the gradient of a classifier, exactly as Algorithm 1 of the paper writes them:

    eps_hat = eps(z_k, k) + omega (eps(z_k, w, k) - eps(z_k, k)) - omega' grad_{z_k} log g(1 | z_k)
"""
from __future__ import annotations

import math
from typing import Callable

import torch

K = 1000   # diffusion steps of the training process; DDIM visits a subset of them


def alpha_bar(k: torch.Tensor) -> torch.Tensor:
    """Cosine schedule: the fraction of signal variance left after k of K noising steps."""
    s = 0.008
    f = torch.cos((k.float() / K + s) / (1 + s) * math.pi / 2) ** 2
    return (f / math.cos(s / (1 + s) * math.pi / 2) ** 2).clamp(1e-5, 1.0)


def timestep_embedding(k: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal features (B, dim) of the diffusion step k (B,), as a network reads it."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half) / half)
    angles = k.float()[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=1)


def _expand(a: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return a.reshape(-1, *([1] * (like.dim() - 1)))


def q_sample(z0: torch.Tensor, k: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """The forward process: z_k = sqrt(abar_k) z_0 + sqrt(1 - abar_k) eps."""
    a = _expand(alpha_bar(k), z0)
    return a.sqrt() * z0 + (1 - a).sqrt() * noise


def v_target(z0: torch.Tensor, k: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """What the network predicts: v = sqrt(abar) eps - sqrt(1 - abar) z_0."""
    a = _expand(alpha_bar(k), z0)
    return a.sqrt() * noise - (1 - a).sqrt() * z0


def eps_from_v(z_k: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    a = _expand(alpha_bar(k), z_k)
    return a.sqrt() * v + (1 - a).sqrt() * z_k


def z0_from_eps(z_k: torch.Tensor, k: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    a = _expand(alpha_bar(k), z_k)
    return (z_k - (1 - a).sqrt() * eps) / a.sqrt()


def min_snr_weight(k: torch.Tensor, gamma: float = 5.0) -> torch.Tensor:
    """min-SNR-gamma weights for a v-prediction loss: min(SNR, gamma) / (SNR + 1)."""
    a = alpha_bar(k)
    snr = a / (1 - a)
    return snr.clamp(max=gamma) / (snr + 1)


def cfg_combine(eps_uncond: torch.Tensor, eps_cond: torch.Tensor, omega: float) -> torch.Tensor:
    """Classifier-free guidance: eps_unc + omega (eps_cond - eps_unc); omega = 1 is the plain conditional."""
    return eps_uncond + omega * (eps_cond - eps_uncond)


def ddim_timesteps(steps: int) -> list[int]:
    """`steps` training steps, evenly spaced from K-1 down to 0."""
    if not 1 <= steps <= K:
        raise ValueError(f"DDIM steps must be in 1..{K}, got {steps}")
    return [round(x) for x in torch.linspace(K - 1, 0, steps).tolist()]


# eps(z_k, k) -> (eps_uncond, eps_cond); log g(1 | z_k, k) -> (B,)
Denoiser = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
LogProb = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def guided_eps(denoise: Denoiser, z_k: torch.Tensor, k: torch.Tensor, omega: float,
               log_prob: LogProb | None = None, omega_prime: float = 0.0) -> torch.Tensor:
    """eps_hat of Algorithm 1; the classifier term is skipped entirely when omega' = 0."""
    with torch.no_grad():
        eps = cfg_combine(*denoise(z_k, k), omega)
    if log_prob is None or omega_prime == 0.0:
        return eps
    with torch.enable_grad():
        z = z_k.detach().requires_grad_(True)
        grad, = torch.autograd.grad(log_prob(z, k).sum(), z)
    return eps - omega_prime * grad


@torch.no_grad()
def ddim_sample(denoise: Denoiser, shape: tuple[int, ...], steps: int, omega: float = 4.0,
                log_prob: LogProb | None = None, omega_prime: float = 0.0,
                generator: torch.Generator | None = None, noise: torch.Tensor | None = None,
                clip: float = 5.0) -> torch.Tensor:
    """Deterministic DDIM from pure noise to z_0 in `steps` denoising steps.

    Each step's z_0 estimate is clipped to +-`clip` (the latents are standardised, so real ones lie
    well inside); at the noisiest steps the estimate divides by sqrt(abar) ~ 0.003 and can overshoot.
    """
    z = torch.randn(shape, generator=generator) if noise is None else noise.clone()
    ks = ddim_timesteps(steps)
    for i, k_now in enumerate(ks):
        k = torch.full((shape[0],), k_now, dtype=torch.long)
        eps = guided_eps(denoise, z, k, omega, log_prob, omega_prime)
        z0 = z0_from_eps(z, k, eps).clamp(-clip, clip)
        if i + 1 == len(ks):
            return z0
        a_now = _expand(alpha_bar(k), z)
        eps = (z - a_now.sqrt() * z0) / (1 - a_now).sqrt()   # the noise consistent with the clipped z_0
        a_next = _expand(alpha_bar(torch.full((shape[0],), ks[i + 1])), z)
        z = a_next.sqrt() * z0 + (1 - a_next).sqrt() * eps
    return z
