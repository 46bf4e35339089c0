"""Video distance: how close each plan is to the oracle's own trajectory, in a frozen encoder's features.

The paper scores its video models with FVD, a Frechet distance between the feature distributions of
generated and real videos (I3D features; I3D cannot be downloaded here). A distribution distance does
not see conditioning: real videos handed to the wrong subgoals score as well as the right ones, and on
the few dozen videos a notebook can afford it ranked an unconditional model above the conditional one.
Every plan here has a ground truth, the oracle's trajectory from the same start for the same subgoal,
so the distance is paired instead:

    video distance = mean over cases of d(plan_i, oracle_i) / mean over cases of d(oracle_j, oracle_i),

with d the per-frame squared distance of the frames' features, averaged over the frames after the first
(the first is the observation, shared), and j another case (the next one). 0: every frame reads like
the oracle's; 1: no closer than another subgoal's trajectory, i.e. chance. Both sums run over the same
cases, so the value does not depend on how many there are (only its noise does): ci and full compare.

The features (`frame_encoder`) are the mean patch tokens of the released MAE-pretrained ViT (frozen;
`action.pretraining`): learnt from the pretraining corpus alone, they know no domain's labels and never saw a
generated video, as I3D knows nothing of a benchmark's labels. `tests/test_visual_planning.py` checks that they
rank the known cases: the released model above an early snapshot above an untrained one (whose noise lands beyond
chance), shuffled and still frames worse than the released plans. Results committed before used the released
inverse-dynamics ResNet's image encoder, trained on the domain's robot states (`video_measure` tells them apart).
What the number cannot tell: whether the plan is executable (plan success says that).
"""
from __future__ import annotations

import numpy as np
import torch

from hip_lite.action import pretraining

FEATURES = "mae_vit patch tokens"   # what a committed result's video distance was measured in (`video_measure`)


def frame_encoder() -> torch.nn.Module:
    """The video distance's frame features: the released MAE's ViT, its patch tokens averaged (`PatchFeatures`)."""
    return pretraining.PatchFeatures(pretraining.load_released().encoder).eval()


@torch.no_grad()
def frame_features(encoder: torch.nn.Module, videos: np.ndarray, batch: int = 512) -> torch.Tensor:
    """uint8 (N,T,H,W,3) -> (N, T, F) per-frame features (float64)."""
    encoder.eval()
    N, T = videos.shape[:2]
    frames = videos.reshape(N * T, *videos.shape[2:])
    feats = torch.cat([encoder(torch.from_numpy(np.ascontiguousarray(frames[i:i + batch])))
                       for i in range(0, len(frames), batch)])
    return feats.reshape(N, T, -1).double()


def _paired(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per case: mean over the frames after the first of the squared feature distance."""
    return ((a[:, 1:] - b[:, 1:]) ** 2).sum(-1).mean(1)


def _next_case(n: int) -> np.ndarray:
    """Each case's "another case": the next one (the last's is the first)."""
    return np.roll(np.arange(n), -1)


def another_case(videos: np.ndarray) -> np.ndarray:
    """Reference point: each case given the next case's real video (plausible motion, wrong subgoal and
    scene): the chance level, 1 by construction."""
    return videos[_next_case(len(videos))]


def video_distance(encoder: torch.nn.Module, real: np.ndarray, generated: np.ndarray) -> float:
    """The video distance (module docstring) of `generated` to `real`, both uint8 (N,T,H,W,3), row i the
    same case; N >= 2 (the chance level needs another case)."""
    if len(real) < 2 or generated.shape != real.shape:
        raise ValueError(f"video_distance needs the same N >= 2 cases in both sets, got {len(real)} real and "
                         f"{len(generated)} generated videos of shapes {real.shape[1:]} / {generated.shape[1:]}")
    f_real = frame_features(encoder, real)
    chance = _paired(f_real[_next_case(len(real))], f_real).mean()   # `another_case`'s, from the features
    return float(_paired(frame_features(encoder, generated), f_real).mean() / chance.clamp_min(1e-12))


def shuffled_frames(videos: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Reference point: the real videos with their frames in random order (right content, no coherent motion)."""
    return np.stack([v[rng.permutation(len(v))] for v in videos])


def still_frames(videos: np.ndarray) -> np.ndarray:
    """Reference point: each video's first frame held for its whole length (right scene, no motion);
    a model that outputs static or broken videos lands here or beyond."""
    return np.repeat(videos[:, :1], videos.shape[1], axis=1)


def video_measure(committed: dict) -> tuple[str, str, str]:
    """(key of the plans' video score, key of the shuffled-frames reference, label) in a committed notebook-03
    result: the video distance (`video_metrics`), in the MAE features or, committed before them, in p_psi's
    (the two are not comparable), or for results committed before either the FVD-proxy they recorded (a Frechet
    distance)."""
    if "shuffled_video_distance" in committed:
        if committed.get("video_features") == FEATURES:
            return "video_distance", "shuffled_video_distance", "video distance"
        return "video_distance", "shuffled_video_distance", "video distance (earlier: p_psi features)"
    return "fvd_proxy", "shuffled_fvd_proxy", "FVD-proxy (earlier measure)"
