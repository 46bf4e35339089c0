"""Visual planning assembled: v_enc + eps_phi + g_psi + the frozen text encoder -> a video plan.

`VideoPlanner.plan(observations, subgoals)` samples tau_x ~ p_phi(tau_x | w, x_1) with guided DDIM
(diffusion.ddim_sample) and decodes it; `BestOfK` refines by selection (several samples, the one the
grounding head agrees with). How good the plans are, executed in the simulator: `plan_evaluation`.
"""
from __future__ import annotations

import numpy as np
import torch

from hip_lite.core.text import SubgoalTokens, TextEncoder
from hip_lite.visual import diffusion, grounding_refit, trajectory_classifier, video_autoencoder, video_diffusion
from hip_lite.visual.grounding import (COLS, ROWS, PixelGroundingHead, bilinear_cells, frame_pixels, kinematics,
                                       point_logits, suction_tips)
from hip_lite.visual.noise_model import VideoDiffusion
from hip_lite.visual.trajectory_classifier import TrajectoryClassifier
from hip_lite.visual.video_autoencoder import TriplaneAutoencoder, tiled_first_frames


class VideoPlanner:
    """tau_x ~ p_phi(tau_x | w, x_1): guided DDIM over the tri-plane latent (CFG weight omega, g_psi's
    gradient weight omega'), decoded to frames."""

    def __init__(self, autoencoder: TriplaneAutoencoder, model: VideoDiffusion, tokens: SubgoalTokens,
                 classifier: TrajectoryClassifier | None = None, omega: float = 4.0, omega_prime: float = 1.0,
                 steps: int = 25, pick_place_head: PixelGroundingHead | None = None):
        self.autoencoder, self.model, self.tokens, self.classifier = autoencoder, model, tokens, classifier
        self.omega, self.omega_prime, self.steps = omega, omega_prime, steps
        self.pick_place_head = pick_place_head   # where the model's own head's pick / place maps are replaced

    @classmethod
    def released(cls, env: str, lm: TextEncoder, **kwargs) -> "VideoPlanner":
        """The released full-scale models for `env`, reading `lm` (the released LM) as text encoder, with the
        refit pick and place head where one is released (`grounding_refit`)."""
        autoencoder = video_autoencoder.load_released(env)
        model = video_diffusion.load_released(env, autoencoder, lm)
        classifier = trajectory_classifier.load_released(env, autoencoder)
        return cls(autoencoder, model, SubgoalTokens(lm), classifier,
                   pick_place_head=grounding_refit.load_released(env, lm), **kwargs)

    def sample_latents(self, observations: np.ndarray, subgoals: list[str], seed: int = 0,
                       omega: float | None = None, omega_prime: float | None = None,
                       steps: int | None = None, pick_place_logits: torch.Tensor | None = None) -> torch.Tensor:
        """Standardised latents z_0 (B, C, 40, 16) for first frames (B,H,W,3) and subgoal texts;
        `pick_place_logits` (B, 2, 192) given: the pick and place maps of those scores instead of the
        planner's (a probe of how well the video model follows its maps: `plan_evaluation.oracle_map_logits`)."""
        omega = self.omega if omega is None else omega
        omega_prime = self.omega_prime if omega_prime is None else omega_prime
        first, text, mask = self.conditioning(observations, subgoals)
        log_prob = None if self.classifier is None else self.classifier.log_prob
        logits = self.grounding_logits(observations, first, text, mask)
        if pick_place_logits is not None:
            logits = torch.cat([pick_place_logits, logits[:, pick_place_logits.shape[1]:]], 1)
        denoise = self.model.denoiser(first, text, mask, logits)
        return diffusion.ddim_sample(denoise, tuple(first.shape), steps or self.steps,
                                     omega, log_prob, omega_prime, torch.Generator().manual_seed(seed))

    @torch.no_grad()
    def grounding_logits(self, observations: np.ndarray, first, text, mask) -> torch.Tensor | None:
        """(B, heads, 192) cell scores of the maps the noise model reads: its own head's, with the pick and
        place heads' replaced by `pick_place_head`'s where there is one; None for a model without maps. A
        model trained on the maps of the demonstrations' points (`map_labels` "bilinear") reads the refit
        head's maps as such a map of the point each names (`grounding.point_logits`)."""
        if self.model.ema.grounding is None:
            return None
        own = self.model.ema.grounding.logits(first, text, mask)
        if self.pick_place_head is None:
            return own
        refit = self.pick_place_head.logits(frame_pixels(observations), text, mask)
        if self.model.cfg.map_labels == "bilinear":
            refit = point_logits(refit)
        return torch.cat([refit, own[:, refit.shape[1]:]], 1)

    @torch.no_grad()
    def grounding_maps(self, observations: np.ndarray, subgoals: list[str]) -> torch.Tensor:
        """(B, heads, 12, 16) where the grounding heads look for each subgoal's pick (head 0) and place
        (head 1) in the observation (grounding.py); softmax over the cells."""
        first, text, mask = self.conditioning(observations, subgoals)
        logits = self.grounding_logits(observations, first, text, mask)
        return logits.softmax(-1).view(len(first), -1, ROWS, COLS)

    def conditioning(self, observations: np.ndarray, subgoals: list[str]):
        """What the noise model is conditioned on: the standardised first-frame canvas, word states, mask."""
        first = self.model.standardise(self.autoencoder.encode_numpy(tiled_first_frames(observations[:, None])))
        return (first, *self.tokens(list(subgoals)))

    def plan(self, observations: np.ndarray, subgoals: list[str], seed: int = 0, **kwargs) -> np.ndarray:
        """uint8 video plans (B,T,H,W,3); frame 0 is the real observation the plan starts from."""
        z = self.sample_latents(observations, subgoals, seed, **kwargs)
        videos = self.autoencoder.decode_numpy(self.model.unstandardise(z))
        videos[:, 0] = observations
        return videos


class BestOfK:
    """Visual plan refinement by selection: sample `candidates` plans per subgoal, keep the one whose
    pick and place, as the inverse dynamics reads them, the grounding head finds most likely.

    The paper's appendix E.3 refines the same way (30 samples, the one whose actions are most likely
    under a latent inverse model, as good as g_psi's gradient); our score asks instead whether the arm
    goes where the planner's grounding maps (`VideoPlanner.grounding_maps`) say the named block and its
    target are. The sampler draws the arm only roughly where its maps point (notebook 03), so among
    several samples one usually lands closer. Same `plan` interface as `VideoPlanner`; costs
    `candidates` times the sampling.
    """

    def __init__(self, planner: VideoPlanner, inverse_dynamics, env_name: str, candidates: int = 8):
        if planner.model.ema.grounding is None:
            raise ValueError("selection needs a video model with a grounding head")
        self.planner, self.inverse_dynamics, self.candidates = planner, inverse_dynamics, candidates
        self.env_name = env_name

    def plan(self, observations: np.ndarray, subgoals: list[str], seed: int = 0, **kwargs) -> np.ndarray:
        draws, scores = self.draw(observations, subgoals, seed, **kwargs)
        return draws[np.arange(len(draws)), scores.argmax(1)]

    def draw(self, observations: np.ndarray, subgoals: list[str], seed: int = 0, **kwargs) -> tuple[np.ndarray, np.ndarray]:
        """All `candidates` plans per subgoal (B, K, T, H, W, 3) and their `scores` (B, K)."""
        B, K = len(observations), self.candidates
        draws = self.planner.plan(np.repeat(observations, K, 0), [w for w in subgoals for _ in range(K)],
                                  seed=seed, **kwargs)
        draws = draws.reshape(B, K, *draws.shape[1:])
        return draws, self.scores(draws, self.planner.grounding_maps(observations, subgoals).numpy())

    def scores(self, draws: np.ndarray, maps: np.ndarray) -> np.ndarray:
        """(B, K) log-likelihood of each draw's pick and place under the pick and place maps; -inf for a
        draw that never switches the suction on."""
        scores = np.full(draws.shape[:2], -np.inf)
        with kinematics(self.env_name) as env:
            for b, k in np.ndindex(*scores.shape):
                tips = suction_tips(env, self.inverse_dynamics.predict_states(draws[b, k]))
                if tips is not None:
                    pixels = np.array([env.camera.project(tip) for tip in tips])
                    scores[b, k] = map_log_likelihood(maps[b, :len(pixels)], pixels)
        return scores


def map_log_likelihood(maps: np.ndarray, pixels: np.ndarray) -> float:
    """Sum over targets of log map[target] at a (column, row) pixel, interpolated bilinearly between cell
    centres: how well a pick and place position (2, 2) agree with the grounding head's maps (2, 12, 16)."""
    total = 0.0
    for cell_map, (col, row) in zip(maps, pixels):
        value = sum(weight * cell_map.flat[cell] for cell, weight in bilinear_cells(col, row))
        total += float(np.log(value + 1e-12))
    return total
