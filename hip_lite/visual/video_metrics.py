"""FVD-proxy: a Frechet distance between generated and real videos in a frozen encoder's feature space.

FVD proper uses an I3D network trained on Kinetics, which cannot be downloaded here. The proxy uses
the image encoder of the released inverse-dynamics model (a small ResNet trained on D_inv, frozen):
it was trained to read the arm's pose from a frame, which is what a plan is judged by, and it never
saw a generated video. Each video becomes the mean over time of its per-frame features and the mean
absolute change between consecutive frames' features (order-sensitive: motion, and frames out of
order, show in the second half); both sets are projected on the leading
principal components of the real set, because a few hundred videos cannot estimate a 512-d
covariance. The numbers are comparable only within this project: call it FVD-proxy, never FVD.
"""
from __future__ import annotations

import numpy as np
import torch

PCA_DIMS = 32


@torch.no_grad()
def video_features(encoder: torch.nn.Module, videos: np.ndarray, batch: int = 512) -> np.ndarray:
    """uint8 (N,T,H,W,3) -> (N, 2F): per-frame features' mean and mean |change| over time."""
    encoder.eval()
    N, T = videos.shape[:2]
    frames = videos.reshape(N * T, *videos.shape[2:])
    feats = torch.cat([encoder(torch.from_numpy(np.ascontiguousarray(frames[i:i + batch])))
                       for i in range(0, len(frames), batch)]).reshape(N, T, -1)
    return torch.cat([feats.mean(1), (feats[:, 1:] - feats[:, :-1]).abs().mean(1)], dim=1).double().numpy()


def _sqrtm_psd(m: np.ndarray) -> np.ndarray:
    vals, vecs = np.linalg.eigh((m + m.T) / 2)
    return (vecs * np.sqrt(vals.clip(0))) @ vecs.T


def frechet_distance(a: np.ndarray, b: np.ndarray) -> float:
    """||mu_a - mu_b||^2 + Tr(S_a + S_b - 2 (S_a^1/2 S_b S_a^1/2)^1/2) between Gaussian fits."""
    mu_a, mu_b = a.mean(0), b.mean(0)
    s_a, s_b = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    root_a = _sqrtm_psd(s_a)
    cross = _sqrtm_psd(root_a @ s_b @ root_a)
    return float(((mu_a - mu_b) ** 2).sum() + np.trace(s_a + s_b - 2 * cross))


def fvd_proxy(encoder: torch.nn.Module, real: np.ndarray, generated: np.ndarray, dims: int = PCA_DIMS) -> float:
    """FVD-proxy between two sets of uint8 videos (N,T,H,W,3); PCA fitted on `real`."""
    f_real, f_gen = video_features(encoder, real), video_features(encoder, generated)
    mean = f_real.mean(0)
    _, _, vt = np.linalg.svd(f_real - mean, full_matrices=False)
    basis = vt[:min(dims, len(vt))].T
    return frechet_distance((f_real - mean) @ basis, (f_gen - mean) @ basis)


def shuffled_frames(videos: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Reference point: the real videos with their frames in random order (right content, no coherent motion)."""
    return np.stack([v[rng.permutation(len(v))] for v in videos])


def still_frames(videos: np.ndarray) -> np.ndarray:
    """Reference point: each video's first frame held for its whole length (right scene, no motion);
    a model that outputs static or broken videos lands here or beyond."""
    return np.repeat(videos[:, :1], videos.shape[1], axis=1)
