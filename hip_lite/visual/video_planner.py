"""Visual planning assembled: v_enc + eps_phi + g_psi + the frozen text encoder -> a video plan.

`VideoPlanner.plan(observations, subgoals)` samples tau_x ~ p_phi(tau_x | w, x_1) with guided DDIM
(diffusion.ddim_sample) and decodes it; `BestOfK` refines by selection (several samples, the one the
grounding head agrees with; `selection_study` executes every draw to show how far that can go);
`evaluate_plans` measures plans on unseen-task subgoals in the simulator: FVD-proxy and final-frame
error against the oracle's trajectory from the same start, whether the inverse dynamics, following the
plan, actually achieves the subgoal, and where it picks and places compared with the oracle.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch

from hip_lite.visual import diffusion
from hip_lite.envs.datasets import load_dataset
from hip_lite.envs import get_domain
from hip_lite.visual.grounding import (COLS, PIXELS_PER_CELL, ROWS, PixelGroundingHead, cells_found, dataset_cells,
                                frame_pixels, suction_tips)
from hip_lite.envs.oracle import oracle_states
from hip_lite.envs.robot import actions_from_states
from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.visual.trajectory_classifier import TrajectoryClassifier
from hip_lite.visual.video_autoencoder import TriplaneAutoencoder, tiled_first_frames
from hip_lite.visual.video_diffusion import SubgoalTokens, VideoDiffusion


class VideoPlanner:
    def __init__(self, autoencoder: TriplaneAutoencoder, model: VideoDiffusion, tokens: SubgoalTokens,
                 classifier: TrajectoryClassifier | None = None, omega: float = 4.0, omega_prime: float = 1.0,
                 steps: int = 25, pick_place_head: PixelGroundingHead | None = None):
        self.autoencoder, self.model, self.tokens, self.classifier = autoencoder, model, tokens, classifier
        self.omega, self.omega_prime, self.steps = omega, omega_prime, steps
        self.pick_place_head = pick_place_head   # where the model's own head's pick / place maps are replaced

    @classmethod
    def released(cls, env: str, **kwargs) -> "VideoPlanner":
        """The released full-scale models for `env`, with the refit pick and place head where one is
        released (`grounding_refit`)."""
        from hip_lite.visual import grounding_refit
        from hip_lite.task import language
        from hip_lite.visual import trajectory_classifier
        from hip_lite.visual import video_autoencoder
        from hip_lite.visual import video_diffusion

        lm = language.load_released()
        autoencoder = video_autoencoder.load_released(env)
        model = video_diffusion.load_released(env, autoencoder, lm)
        classifier = trajectory_classifier.load_released(env, autoencoder)
        return cls(autoencoder, model, SubgoalTokens(lm), classifier,
                   pick_place_head=grounding_refit.load_released(env, lm), **kwargs)

    def sample_latents(self, observations: np.ndarray, subgoals: list[str], seed: int = 0,
                       omega: float | None = None, omega_prime: float | None = None,
                       steps: int | None = None) -> torch.Tensor:
        """Standardised latents z_0 (B, C, 40, 16) for first frames (B,H,W,3) and subgoal texts."""
        omega = self.omega if omega is None else omega
        omega_prime = self.omega_prime if omega_prime is None else omega_prime
        first, text, mask = self.conditioning(observations, subgoals)
        log_prob = None if self.classifier is None else self.classifier.log_prob
        denoise = self.model.denoiser(first, text, mask, self.grounding_logits(observations, first, text, mask))
        return diffusion.ddim_sample(denoise, tuple(first.shape), steps or self.steps,
                                     omega, log_prob, omega_prime, torch.Generator().manual_seed(seed))

    @torch.no_grad()
    def grounding_logits(self, observations: np.ndarray, first, text, mask) -> torch.Tensor | None:
        """(B, heads, 192) cell scores of the maps the noise model reads: its own head's, with the pick and
        place heads' replaced by `pick_place_head`'s where there is one; None for a model without maps."""
        if self.model.ema.grounding is None:
            return None
        own = self.model.ema.grounding.logits(first, text, mask)
        if self.pick_place_head is None:
            return own
        refit = self.pick_place_head.logits(frame_pixels(observations), text, mask)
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
        x = float(np.clip(col / PIXELS_PER_CELL - 0.5, 0, COLS - 1))      # cell coordinates, centres at integers
        y = float(np.clip(row / PIXELS_PER_CELL - 0.5, 0, ROWS - 1))
        x0, y0 = min(int(x), COLS - 2), min(int(y), ROWS - 2)
        fx, fy = x - x0, y - y0
        value = ((1 - fy) * ((1 - fx) * cell_map[y0, x0] + fx * cell_map[y0, x0 + 1])
                 + fy * ((1 - fx) * cell_map[y0 + 1, x0] + fx * cell_map[y0 + 1, x0 + 1]))
        total += float(np.log(value + 1e-12))
    return total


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


# --- evaluation on unseen subgoals ------------------------------------------------------------------------
@dataclass
class SubgoalCase:
    """One subgoal of an unseen task, started from the state the oracle's plan reaches."""
    task: object
    step: int                    # index of the subgoal in the oracle's plan
    subgoal: str
    observation: np.ndarray      # x_1 (H,W,3)
    oracle_video: np.ndarray     # the oracle's rendered trajectory from there (T,H,W,3)


def unseen_subgoal_cases(env_name: str, n_tasks: int, seed: int = 0, split: str = "unseen",
                         T: int = FRAMES_PER_SUBGOAL) -> list[SubgoalCase]:
    """Every subgoal of `n_tasks` tasks with its start observation and the oracle's trajectory."""
    domain = get_domain(env_name)
    cases = []
    with domain.make_env() as env:
        for task in domain.sample_tasks(split, n_tasks, seed):
            obs, step = env.reset(task), 0
            while (subgoal := env.next_subgoal()) is not None:
                video = np.stack([obs] + env.execute(actions_from_states(oracle_states(env, subgoal, T))))
                cases.append(SubgoalCase(task, step, subgoal, obs, video))
                obs, step = video[-1], step + 1
    return cases


# What executing a plan did, best outcome first: the subgoal achieved; the oracle's object held but the
# subgoal not achieved (dropped short, or carried to the wrong place); some other object held; nothing held.
OUTCOMES = ("done", "misplaced", "wrong object", "no grasp")


def follow_plans(env_name: str, cases: list[SubgoalCase], plans: np.ndarray, inverse_dynamics,
                 T: int = FRAMES_PER_SUBGOAL) -> np.ndarray:
    """What p_psi's actions from each plan, executed from the case's start state, did: one of `OUTCOMES`
    per plan (plan success is the fraction "done").

    Each task is replayed with the oracle up to the case's subgoal (the simulator is deterministic), the
    plan's actions are tried from a snapshot and undone, and the oracle then carries the subgoal out, which
    also shows which object the subgoal is about.
    """
    domain = get_domain(env_name)
    outcomes = np.empty(len(cases), dtype=object)
    by_task: dict[int, list[int]] = {}
    for i, case in enumerate(cases):
        by_task.setdefault(id(case.task), []).append(i)
    with domain.make_env() as env:
        for indices in by_task.values():
            env.reset(cases[indices[0]].task)
            step = 0
            for i in sorted(indices, key=lambda i: cases[i].step):
                for _ in range(cases[i].step - step):      # advance with the oracle
                    env.execute(actions_from_states(oracle_states(env, env.next_subgoal(), T)), render=False)
                snap = env.snapshot()
                held = _first_held(env, inverse_dynamics.predict_actions(plans[i]))
                done = env.subgoal_done(cases[i].subgoal)
                env.restore(snap)
                wanted = _first_held(env, actions_from_states(oracle_states(env, env.next_subgoal(), T)))
                step = cases[i].step + 1
                outcomes[i] = ("done" if done else "no grasp" if held is None
                               else "misplaced" if held == wanted else "wrong object")
    return outcomes


def outcome_fractions(outcomes: np.ndarray) -> dict:
    """{outcome: fraction of plans} over `OUTCOMES`."""
    return {name: float(np.mean(outcomes == name)) for name in OUTCOMES}


def _first_held(env, actions: np.ndarray):
    """Execute `actions`; the first (body, link) the suction held, or None."""
    held = None
    for action in actions:
        env.step(action, render=False)
        held = held or env.robot.grasped()
    return held


@contextmanager
def kinematics(env_name: str):
    """An environment for forward kinematics and the camera (`suction_tips`, `camera.project`): only the
    robot matters, so any task's scene will do."""
    domain = get_domain(env_name)
    with domain.make_env() as env:
        env.reset(domain.sample_tasks("seen", 1, 0)[0])
        yield env


def grounding_accuracy(planner: VideoPlanner, env_name: str, n_tasks: int, seed: int = 0,
                       split: str = "unseen") -> dict:
    """How often the planner's grounding maps (`grounding_logits`) find the demonstration's pick and place
    cell (or a neighbour: `near`) in the first frames of `n_tasks` tasks' oracle clips (grounding.cells_found)."""
    data = load_dataset(env_name, n_tasks, seed, split=split)
    first, text, mask = planner.conditioning(data.frames[:, 0], data.subgoals)
    logits = planner.grounding_logits(data.frames[:, 0], first, text, mask)
    return {**cells_found(logits, dataset_cells(env_name, n_tasks, seed, split)), "clips": len(data)}


def grasp_errors(env_name: str, cases: list[SubgoalCase], plans: np.ndarray, inverse_dynamics,
                 seed: int = 0) -> dict:
    """Where each plan picks and places, against the oracle's trajectory from the same start.

    A graded view of what plan success (0 or 1) hides: both videos are read by the same inverse
    dynamics, and the tip position (forward kinematics) where the suction switches on and off is
    compared, in cm on the table. `shuffled` scores the oracle trajectory of another case as the plan:
    the error of a plan that moves plausibly but ignores the scene and the subgoal. `pick_height_cm`:
    the median tip height above the table where the suction switches on, plans and oracle (the cup grips
    only within `robot.SUCTION_RANGE` of a surface, so an arm that stops short of the block holds nothing).
    """
    with kinematics(env_name) as env:
        ours = [suction_tips(env, inverse_dynamics.predict_states(plan)) for plan in plans]
        oracle = [suction_tips(env, inverse_dynamics.predict_states(c.oracle_video)) for c in cases]
    heights = {name: _median_pick_height(tips) for name, tips in (("pick_height_cm", ours), ("oracle_pick_height_cm", oracle))}
    ours, oracle = ([None if t is None else t[:, :2] for t in tips] for tips in (ours, oracle))   # on the table
    order = np.random.default_rng(seed).permutation(len(cases))
    others = [None] * len(cases)
    for i, j in zip(order, np.roll(order, 1)):      # a cyclic shift: no case is paired with itself
        others[i] = oracle[j]
    return {**_median_errors(ours, oracle), **heights, "suction_used": float(np.mean([o is not None for o in ours])),
            "shuffled": _median_errors(others, oracle), "cases": len(cases)}


def _median_pick_height(tips: list) -> float:
    """Median height (cm) of the pick tips (`suction_tips`) of the trajectories that used the suction."""
    heights = [100 * t[0, 2] for t in tips if t is not None]
    return float(np.median(heights)) if heights else float("nan")


def _median_errors(points: list, targets: list) -> dict:
    """Median pick and place distance (cm) over the pairs where both trajectories used the suction."""
    pairs = [100 * np.linalg.norm(a - b, axis=1) for a, b in zip(points, targets) if a is not None and b is not None]
    pick, place = np.median(np.stack(pairs), axis=0) if pairs else (float("nan"), float("nan"))
    return {"pick_cm": float(pick), "place_cm": float(place)}


def plan_cases(planner: VideoPlanner | BestOfK, cases: list[SubgoalCase], batch: int = 16, seed: int = 0,
               **kwargs) -> tuple[np.ndarray, float]:
    """Plans for every case and the sampling time per plan (s)."""
    (plans,), seconds = _over_cases(planner.plan, cases, batch, seed, **kwargs)
    return plans, seconds


def _over_cases(sample, cases: list[SubgoalCase], batch: int, seed: int, **kwargs) -> tuple[list, float]:
    """`sample(observations, subgoals, seed)` over the cases in batches (batch i seeded seed + i): each of
    its outputs concatenated over the batches, and the time per case (s)."""
    began, outputs = time.perf_counter(), []
    for i in range(0, len(cases), batch):
        chunk = cases[i:i + batch]
        out = sample(np.stack([c.observation for c in chunk]), [c.subgoal for c in chunk], seed=seed + i, **kwargs)
        outputs.append(out if isinstance(out, tuple) else (out,))
    return [np.concatenate(parts) for parts in zip(*outputs)], (time.perf_counter() - began) / len(cases)


def final_frame_error(plans: np.ndarray, truths: np.ndarray) -> float:
    """Mean absolute pixel error (0-255) between each plan's last frame and the oracle's."""
    return float(np.abs(plans[:, -1].astype(np.float32) - truths[:, -1].astype(np.float32)).mean())


def evaluate_plans(planner: VideoPlanner | BestOfK, env_name: str, cases: list[SubgoalCase], inverse_dynamics,
                   fvd_encoder, seed: int = 0, **guidance) -> dict:
    """FVD-proxy and final-frame error against the oracle's trajectories, plan success through p_psi and
    what the failures did (`follow_plans`' outcomes), pick and place errors (`grasp_errors`) and sampling
    time per plan, for one planner and guidance setting (omega, omega_prime, steps)."""
    plans, seconds = plan_cases(planner, cases, seed=seed, **guidance)
    return plan_metrics(plans, seconds, env_name, cases, inverse_dynamics, fvd_encoder, seed)


def plan_metrics(plans: np.ndarray, seconds: float, env_name: str, cases: list[SubgoalCase], inverse_dynamics,
                 fvd_encoder, seed: int = 0) -> dict:
    """`evaluate_plans`' measures of plans already sampled (in `seconds` per plan)."""
    from hip_lite.visual.video_metrics import fvd_proxy

    truths = np.stack([c.oracle_video for c in cases])
    grasp = grasp_errors(env_name, cases, plans, inverse_dynamics, seed)
    per_plan = follow_plans(env_name, cases, plans, inverse_dynamics)
    outcomes = outcome_fractions(per_plan)
    return {"fvd_proxy": fvd_proxy(fvd_encoder, truths, plans), "final_frame_error": final_frame_error(plans, truths),
            "plan_success": outcomes["done"], "outcomes": outcomes, "outcome_per_plan": [str(o) for o in per_plan],
            "pick_height_cm": grasp["pick_height_cm"], "oracle_pick_height_cm": grasp["oracle_pick_height_cm"],
            "pick_error_cm": grasp["pick_cm"], "place_error_cm": grasp["place_cm"],
            "shuffled_pick_error_cm": grasp["shuffled"]["pick_cm"], "shuffled_place_error_cm": grasp["shuffled"]["place_cm"],
            "suction_used": grasp["suction_used"], "seconds_per_plan": seconds, "cases": len(cases), "plans": plans}


def selection_study(selector: BestOfK, env_name: str, cases: list[SubgoalCase], inverse_dynamics,
                    batch: int = 16, seed: int = 0, **guidance) -> dict:
    """Refinement by selection taken apart: every candidate plan of `selector` executed (`follow_plans`).

    For the first k = 1, 2, 4, ... candidates: how often the plan the score picks succeeds ("selected"),
    how often at least one of them would ("any": a perfect score's result, the ceiling of selection), and
    a single draw's success ("single"). The gap between "selected" and "any" is the score's; the gap
    between "any" and 1 is the sampler's. Also the chosen plans and the sampling time per subgoal, for
    `plan_metrics`."""
    (draws, scores), seconds = _over_cases(selector.draw, cases, batch, seed, **guidance)
    done = np.stack([follow_plans(env_name, cases, draws[:, k], inverse_dynamics) == "done"
                     for k in range(draws.shape[1])], 1)                          # (N, K)
    by_k = {}
    for k in 2 ** np.arange(int(np.log2(draws.shape[1])) + 1):
        picked = scores[:, :k].argmax(1)
        by_k[int(k)] = {"selected": float(done[np.arange(len(cases)), picked].mean()),
                        "any": float(done[:, :k].any(1).mean()), "single": float(done[:, :k].mean())}
    return {"by_k": by_k, "plans": draws[np.arange(len(cases)), scores.argmax(1)], "seconds_per_plan": seconds,
            "done": done, "scores": scores}


# --- the committed full-scale results, across domains -----------------------------------------------------
HIP_SETTING = "omega=4, omega'=1 (HiP)"          # notebook 03's names of its guidance settings
BEST_OF_8_SETTING = "omega=4, omega'=1, best of 8"


def with_earlier_points(curve: list[dict], committed: list[dict] | None, commit: str | None) -> list[dict]:
    """`curve` preceded by the points of a committed curve below its first step, each marked with the
    commit that measured it (a point already marked keeps its mark). A machine whose cache lacks a
    model's early snapshots (only every fourth ships, and paint-block's only from 32,000 steps) so
    keeps the whole training history in the result it commits."""
    if not curve or not committed:
        return curve
    first = min(p["step"] for p in curve)
    return [{"measured_at": commit, **p} for p in committed if p["step"] < first] + curve


def committed_summary(env_names, steps: int = 25) -> list[dict]:
    """Notebook 03's headline numbers at full scale, one row per domain with a committed result
    (`figures/visual_planning_<env>.result.json`): plan success (one draw, and best of 8), FVD-proxy
    beside shuffled real trajectories, final-frame error beside a still video, sampling time with
    `steps` DDIM steps (the planner's default) against the paper's 7.32 s on a GPU."""
    from hip_lite.core.figures import load_result

    rows = []
    for env in env_names:
        result = load_result(f"visual_planning_{env}", "full")
        if result is None:
            continue
        hip = result["settings"][HIP_SETTING]
        rows.append({"env": env, "cases": result["cases"], "model_steps": result["training_curve"][-1]["step"],
                     "plan_success": hip["plan_success"],
                     "best_of_8": result["settings"].get(BEST_OF_8_SETTING, {}).get("plan_success"),
                     "fvd_proxy": hip["fvd_proxy"], "shuffled_fvd_proxy": result["shuffled_fvd_proxy"],
                     "final_frame_error": hip["final_frame_error"],
                     "still_final_frame_error": result["still_final_frame_error"],
                     "seconds_per_subgoal": result["seconds_per_subgoal"][str(steps)],
                     "paper_seconds_per_subgoal": result["paper_seconds_per_subgoal"]})
    return rows
