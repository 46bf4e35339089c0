"""Task planning by video likelihood (paper appendix E.1): the candidate subgoal under which the video model
finds an observed video most likely, the comparator that f_phi's density ratio is set against.
"""
from __future__ import annotations

import numpy as np
import torch

from hip_lite.visual import diffusion
from hip_lite.visual.video_autoencoder import tiled_first_frames
from hip_lite.visual.video_planner import VideoPlanner


@torch.no_grad()
def elbo_choice(planner: VideoPlanner, videos: np.ndarray, candidates: list[list[str]], draws: int = 8,
                seed: int = 0) -> np.ndarray:
    """Task planning by video likelihood (appendix E.1): for each video (N,T,H,W,3), the index of the
    candidate subgoal under which it is most likely, i.e. whose denoising error is lowest. Every
    candidate of a video sees the same `draws` (k, noise) pairs, so their difference is not noise."""
    model, ae = planner.model, planner.autoencoder
    z0 = model.standardise(ae.encode_numpy(videos))
    first = model.standardise(ae.encode_numpy(tiled_first_frames(videos)))
    rng = np.random.default_rng(seed)
    choices = []
    for i, cands in enumerate(candidates):
        n = len(cands) * draws
        k = torch.from_numpy(rng.integers(0, diffusion.K, draws)).repeat(len(cands))
        noise = torch.from_numpy(rng.standard_normal((draws, *z0.shape[1:])).astype(np.float32)).repeat(len(cands), 1, 1, 1)
        text, mask = planner.tokens([c for c in cands for _ in range(draws)])
        firsts = first[i:i + 1].expand(n, -1, -1, -1)
        logits = planner.grounding_logits(np.repeat(videos[i:i + 1, 0], n, 0), firsts, text, mask)
        errors = model.denoising_errors(z0[i:i + 1].expand(n, -1, -1, -1), firsts, text, mask, k, noise, logits)
        choices.append(int(errors.view(len(cands), draws).mean(1).argmin()))
    return np.array(choices)
