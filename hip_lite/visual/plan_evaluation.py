"""How good video plans are, measured on unseen-task subgoals in the simulator (notebook 03).

The video distance and final-frame error against the oracle's trajectory from the same start; whether the inverse
dynamics, following the plan, achieves the subgoal and what it did otherwise (`OUTCOMES`); where it picks
and places beside the oracle; refinement by selection taken apart (`selection_study`); and the plan
quality of the video model's training snapshots (`snapshot_curve`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from hip_lite.core.scales import FRAMES_PER_SUBGOAL
from hip_lite.envs import get_domain
from hip_lite.envs.datasets import load_dataset
from hip_lite.envs.oracle import oracle_states
from hip_lite.envs.robot import actions_from_states
from hip_lite.visual import video_diffusion
from hip_lite.visual.grounding import (bilinear_targets, cells_found, cells_of_points, dataset_cells, kinematics,
                                       suction_tips)
from hip_lite.visual.noise_model import diffusion_config
from hip_lite.visual.snapshots import snapshots
from hip_lite.visual.video_metrics import video_distance
from hip_lite.visual.video_planner import BestOfK, VideoPlanner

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


def drawn_cases(env_name: str, n_tasks: int, n_cases: int, seed: int = 0) -> list[SubgoalCase]:
    """`n_cases` of the subgoals of `n_tasks` unseen tasks (`unseen_subgoal_cases`) in a random order fixed by
    `seed`: notebook 03's, the ladder's and the video pretraining study's test cases."""
    cases = unseen_subgoal_cases(env_name, n_tasks, seed=seed)
    return [cases[i] for i in np.random.default_rng([seed, 1]).permutation(len(cases))[:n_cases]]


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


def subject_of(env_name: str, subgoal: str) -> str:
    """What a subgoal moves or works: the object (object-arrange), the block's colour (paint-block) or the
    subtask (kitchen-tasks)."""
    parsed = get_domain(env_name).parse_subgoal(subgoal)
    return parsed if isinstance(parsed, str) else parsed[0]


def success_by_subject(env_name: str, subgoals: list[str], outcomes) -> dict[str, list[int]]:
    """{what a subgoal moves (`subject_of`): [plans done, plans]}, most plans first: which objects a domain's
    plans fail on (object-arrange's tallest objects, for one)."""
    counts: dict[str, list[int]] = {}
    for subgoal, outcome in zip(subgoals, outcomes):
        done_plans = counts.setdefault(subject_of(env_name, subgoal), [0, 0])
        done_plans[0] += outcome == "done"
        done_plans[1] += 1
    return dict(sorted(counts.items(), key=lambda kv: (-kv[1][1], kv[0])))


# object-arrange's objects by height (cm, in the scene a result was measured in): flat, middling, tall, tallest
HEIGHT_EDGES_CM = (4.0, 5.5, 6.5)


def success_by_height(by_object: dict[str, list[int]], scene: str | None = None) -> dict[str, list[int]]:
    """Object-arrange's `success_by_subject` summed over objects of similar height in `scene` (default: this
    process's): {"<4.0 cm": [done, plans], "4.0-5.5 cm": ..., ">=6.5 cm": [done, plans]}."""
    from hip_lite.core.scene import OBJECT_SCALE
    from hip_lite.envs.object_catalogue import SCALE, half_extents    # object-arrange's alone
    rescale = 1.0 if scene is None else OBJECT_SCALE[scene] / SCALE   # this process builds its objects at SCALE
    edges = (0.0, *HEIGHT_EDGES_CM, np.inf)
    names = [f"<{edges[1]} cm", *(f"{lo}-{hi} cm" for lo, hi in zip(edges[1:-2], edges[2:-1])), f">={edges[-2]} cm"]
    bins = {name: [0, 0] for name in names}
    for obj, (done, plans) in by_object.items():
        name = names[int(np.searchsorted(edges, 200 * rescale * half_extents(obj)[2], side="right")) - 1]
        bins[name][0] += done
        bins[name][1] += plans
    return bins


def _first_held(env, actions: np.ndarray):
    """Execute `actions`; the first (body, link) the suction held, or None."""
    held = None
    for action in actions:
        env.step(action, render=False)
        held = held or env.robot.grasped()
    return held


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


def oracle_map_logits(env_name: str, cases: list[SubgoalCase], inverse_dynamics, bilinear: bool = True) -> torch.Tensor:
    """(N, 2, 192) pick and place scores that point at where the oracle's own trajectory picks and places
    (read by the inverse dynamics, as `grasp_errors` reads it): spread over the four cells around each point
    (`bilinear`) or all on its cell. Given to the planner in place of its head's (`VideoPlanner.sample_latents`),
    they show how much of plan success the maps' precision limits; a probe with what only the simulator
    knows, never a planner."""
    with kinematics(env_name) as env:
        tips = [suction_tips(env, inverse_dynamics.predict_states(c.oracle_video)) for c in cases]
        points = torch.tensor(np.array([np.full((2, 2), np.nan) if t is None else [env.camera.project(p) for p in t]
                                        for t in tips]), dtype=torch.float32)
    if bilinear:
        weights = bilinear_targets(points)
    else:
        cells = torch.from_numpy(cells_of_points(points.numpy()))
        weights = torch.nn.functional.one_hot(cells.clamp_min(0), 192).float() * (cells >= 0)[..., None]
    return (weights + 1e-9).log()


def plans_given_maps(planner: VideoPlanner, cases: list[SubgoalCase], logits: torch.Tensor, batch: int = 16,
                     seed: int = 0) -> np.ndarray:
    """`plan_cases`' plans (same batches and seeds) with the pick and place maps of `logits` (N, 2, 192)."""
    return np.concatenate([planner.plan(np.stack([c.observation for c in cases[i:i + batch]]),
                                        [c.subgoal for c in cases[i:i + batch]], seed=seed + i,
                                        pick_place_logits=logits[i:i + batch])
                           for i in range(0, len(cases), batch)])


def final_frame_error(plans: np.ndarray, truths: np.ndarray) -> float:
    """Mean absolute pixel error (0-255) between each plan's last frame and the oracle's."""
    return float(np.abs(plans[:, -1].astype(np.float32) - truths[:, -1].astype(np.float32)).mean())


def evaluate_plans(planner: VideoPlanner | BestOfK, env_name: str, cases: list[SubgoalCase], inverse_dynamics,
                   feature_encoder, seed: int = 0, **guidance) -> dict:
    """The video distance (in `feature_encoder`'s features) and final-frame error against the oracle's
    trajectories, plan success through p_psi and what the failures did (`follow_plans`' outcomes), pick and
    place errors (`grasp_errors`) and sampling time per plan, for one planner and guidance setting (omega,
    omega_prime, steps)."""
    plans, seconds = plan_cases(planner, cases, seed=seed, **guidance)
    return plan_metrics(plans, seconds, env_name, cases, inverse_dynamics, feature_encoder, seed)


def plan_metrics(plans: np.ndarray, seconds: float, env_name: str, cases: list[SubgoalCase], inverse_dynamics,
                 feature_encoder, seed: int = 0) -> dict:
    """`evaluate_plans`' measures of plans already sampled (in `seconds` per plan)."""
    truths = np.stack([c.oracle_video for c in cases])
    grasp = grasp_errors(env_name, cases, plans, inverse_dynamics, seed)
    per_plan = follow_plans(env_name, cases, plans, inverse_dynamics)
    outcomes = outcome_fractions(per_plan)
    return {"video_distance": video_distance(feature_encoder, truths, plans),
            "final_frame_error": final_frame_error(plans, truths),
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


def snapshot_curve(planner: VideoPlanner, env_name: str, cases: list[SubgoalCase], inverse_dynamics, feature_encoder,
                   seed: int = 0, every: int = 2000) -> list[dict]:
    """Plan quality against training time: `evaluate_plans` for the full-scale video model's training
    snapshots (`snapshots.snapshots`) at every `every` steps and the last, each planning as `planner` does
    (its text encoder, g_psi and pick and place head), with the CPU minutes its release's run took to get there."""
    released = video_diffusion.MODEL.released_info(env_name)["training_curve"]
    curve_seconds = dict(zip(released["steps"], released["seconds"]))
    found = snapshots(diffusion_config(env_name, "full"), planner.autoencoder, planner.tokens.lm)
    curve = []
    for step, snapshot in found.items():
        if step % every and step != max(found):     # every other snapshot keeps the run within 45 minutes
            continue
        snap_planner = VideoPlanner(planner.autoencoder, snapshot, planner.tokens, planner.classifier,
                                    pick_place_head=planner.pick_place_head)   # as the released planner
        m = evaluate_plans(snap_planner, env_name, cases, inverse_dynamics, feature_encoder, seed=seed)
        seconds = min(curve_seconds.items(), key=lambda kv: abs(kv[0] - step))[1]
        curve.append({"step": step, "cpu_minutes": seconds / 60, "grounded": snapshot.ema.grounding is not None,
                      "plan_success": m["plan_success"],
                      "final_frame_error": m["final_frame_error"], "video_distance": m["video_distance"],
                      "pick_error_cm": m["pick_error_cm"], "place_error_cm": m["place_error_cm"],
                      "outcomes": m["outcomes"]})
    return curve
