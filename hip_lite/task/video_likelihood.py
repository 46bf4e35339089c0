"""Task planning by video likelihood (paper appendix E.1): the candidate subgoal whose video the video model
finds most likely, the comparator that f_phi's density ratio is set against.

Two versions, by which video each candidate is scored on:
- `elbo_choice_generated`, the paper's: for each candidate, a video the model generates from the
  observation for that candidate, scored under it. This is what HiP could compute when it chooses.
- `elbo_choice` (the true trajectory): every candidate scored on the row's true future trajectory,
  which HiP does not have when it chooses: an upper bound on what likelihood can tell, not a planner.
The likelihood's variational bound is estimated by the model's own training loss, the weighted
denoising error, at `draws` (noise level, noise) pairs that all candidates of a row share, so their
difference is not noise; the lowest error wins.
"""
from __future__ import annotations

import numpy as np
import torch

from hip_lite.visual import diffusion
from hip_lite.visual.video_autoencoder import tiled_first_frames
from hip_lite.visual.video_planner import VideoPlanner


@torch.no_grad()
def video_latents(planner: VideoPlanner, videos: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """The standardised latents of videos (N,T,H,W,3) and of their tiled first frames, as the model reads them."""
    model, ae = planner.model, planner.autoencoder
    return model.standardise(ae.encode_numpy(videos)), model.standardise(ae.encode_numpy(tiled_first_frames(videos)))


@torch.no_grad()
def denoising_errors(planner: VideoPlanner, videos: np.ndarray, subgoals: list[str], draws: int,
                     rng: np.random.Generator, latents: tuple[torch.Tensor, torch.Tensor] | None = None) -> np.ndarray:
    """Each video (n,T,H,W,3) scored under its own subgoal: the mean weighted denoising error over the
    same `draws` (k, noise) pairs for all n (the negative ELBO up to constants). `latents`: the videos'
    `video_latents`, when already known."""
    n = len(videos)
    z0, first = video_latents(planner, videos) if latents is None else latents
    z0, first = z0.repeat_interleave(draws, 0), first.repeat_interleave(draws, 0)
    k = torch.from_numpy(rng.integers(0, diffusion.K, draws)).repeat(n)
    noise = torch.from_numpy(rng.standard_normal((draws, *z0.shape[1:])).astype(np.float32)).repeat(n, 1, 1, 1)
    text, mask = planner.tokens([w for w in subgoals for _ in range(draws)])
    logits = planner.grounding_logits(np.repeat(videos[:, 0], draws, 0), first, text, mask)
    return planner.model.denoising_errors(z0, first, text, text_mask=mask, k=k, noise=noise,
                                          grounding_logits=logits).view(n, draws).mean(1).numpy()


def elbo_choice(planner: VideoPlanner, videos: np.ndarray, candidates: list[list[str]], draws: int = 8,
                seed: int = 0) -> np.ndarray:
    """For each row's true trajectory (N,T,H,W,3), the index of the candidate under which it is most likely
    (the upper bound above)."""
    rng = np.random.default_rng(seed)
    choices = []
    for i, cands in enumerate(candidates):
        # one encoding shared by every candidate: the same latents exactly, so equal texts tie exactly
        latents = tuple(t.expand(len(cands), *t.shape[1:]) for t in video_latents(planner, videos[i:i + 1]))
        errors = denoising_errors(planner, np.repeat(videos[i:i + 1], len(cands), 0), cands, draws, rng, latents)
        choices.append(int(errors.argmin()))
    return np.array(choices)


def elbo_choice_generated(planner: VideoPlanner, observations: np.ndarray, candidates: list[list[str]],
                          draws: int = 8, seed: int = 0, **guidance) -> np.ndarray:
    """For each row's observation (N,H,W,3), the index of the candidate whose generated video (one plan per
    candidate, sampled as HiP samples, `guidance` as in `VideoPlanner.plan`) is most likely under it."""
    rng = np.random.default_rng(seed)
    choices = []
    for i, cands in enumerate(candidates):
        plans = planner.plan(np.repeat(observations[i:i + 1], len(cands), 0), cands, seed=seed + i, **guidance)
        choices.append(int(denoising_errors(planner, plans, cands, draws, rng).argmin()))
    return np.array(choices)
