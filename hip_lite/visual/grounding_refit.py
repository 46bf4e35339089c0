"""The pick and place maps, refit alone on more demonstrations after the video model trained.

Why. Trained beside the noise model on its 1,000 tasks' clips (36,000 steps), the video model's
grounding head memorises them: it finds the pick and place cell of 1.00 of those clips, and of 0.57-0.74
of any other tasks' (seen and unseen alike: it over-fits, it does not fail to generalise). A plan whose
maps point at the wrong cell rarely works. Labels cost only the oracle's demonstrations, which we can
generate at will.

What. A `PixelGroundingHead` (the same text query, keys from the first frame's pixels rather than its
latent) fitted alone (`grounding.fit_early_stopped`) on the first frames of the video model's 1,000
training tasks and its domain's `refit_tasks` more seen tasks (`envs.SETTINGS`) (another seed), keeping the weights that find the most
cells of 100 other seen tasks; unseen tasks are never looked at. The noise model is unchanged: it reads
this head's pick and place maps where it read its own head's (`VideoPlanner.grounding_logits`), and its
own head still gives the free maps. `VideoPlanner.released` uses the released one where there is one;
kitchen-tasks' own head already finds 0.98 of unseen pick cells and stays.

Cells or points. A cell is 4 x 4 pixels and a plan one or two pixels off fails, so a map that names the
right cell is not enough: given maps of the oracle's own pick and place cells, the released video model
plans no better than with the head's (0.62 of notebook 03's unseen calibrated paint-block subgoals against
0.63); given the same points spread over the four cells around each (`grounding.bilinear_targets`), 0.83.
The noise model reads where inside a cell its maps point. So the refit head is fitted to those soft labels
(`targets: "bilinear"`) and kept by the pixel distance of its maps' points (`grounding.map_points`); the
first releases, fitted to cells, keep their config until they are refit.

Wider keys. Where a block goes "in the brown box", the place is the box's middle, and the calibrated box is
~30 pixels long: keys that see 17 pixels cannot find its middle (2.4 px median error, against 0.6 for the
other places). The calibrated head has two dilated layers more (`context: 2`; 65 pixels).
"""
from __future__ import annotations

import time

import torch

from hip_lite.core.cache import ArtifactCache, source_hash
from hip_lite.core.release import TrainedModel
from hip_lite.core.scales import get_scale
from hip_lite.core.text import SubgoalTokens, TextEncoder
from hip_lite.core.training import TrainLog, TrainResult
from hip_lite.core.weights import WeightsError, fingerprint
from hip_lite.envs import EXTRA_SEED, domain_settings, extra_seen_tasks
from hip_lite.envs.datasets import load_dataset
from hip_lite.core.scene import calibrated
from hip_lite.visual.grounding import (PixelGroundingHead, bilinear_targets, cells_of_points, dataset_points,
                                       fit_early_stopped, frame_pixels, validation_scores)
from hip_lite.visual.noise_model import diffusion_config

VALIDATION_SEED = 5   # the video model trained on seed 0's tasks, the refit on those and `EXTRA_SEED`'s


def refit_config(env: str, scale: str) -> dict:
    """Which clips the refit reads (`(tasks, seed, split)` per set), how long it fits, and its labels
    (`targets`, where not the first releases' cells: `labels`)."""
    full = get_scale(scale).name == "full"
    train_tasks = diffusion_config(env, scale).train_tasks
    extra = extra_seen_tasks(env) if full else 16
    cfg = {"env": env, "train": [(train_tasks, 0, "seen"), (extra, EXTRA_SEED, "seen")],
           "validation": (100 if full else 8, VALIDATION_SEED, "seen"), "steps": 4000 if full else 50,
           "lr": 1e-3, "batch": 64 if full else 32, "check_every": 250 if full else 25, "seed": 0}
    # the legacy scene's released heads were fitted to cells and stay so until they are refit
    return {**cfg, "targets": "bilinear", "context": 2} if calibrated(env) else cfg


def labels(cfg: dict, points: torch.Tensor) -> torch.Tensor:
    """What the head is fitted to, from the clips' pick and place pixels: their cells ("cell", the first
    releases) or those pixels spread over the four cells around each ("bilinear": where inside its cell a
    point is; the video model, given such maps of the oracle's pick and place, plans 0.83 of notebook 03's
    unseen paint-block subgoals against 0.62 given their cells)."""
    if cfg.get("targets", "cell") == "bilinear":
        return bilinear_targets(points)
    return torch.from_numpy(cells_of_points(points.numpy()))


def build_head(cfg: dict, lm: TextEncoder) -> PixelGroundingHead:
    """The head `cfg` fits: wider keys (`context` dilated layers) where it says so."""
    return PixelGroundingHead(lm.cfg.dim, context=cfg.get("context", 0))


def head_inputs(lm: TextEncoder, env: str, sets: list[tuple]) -> tuple[torch.Tensor, ...]:
    """(first frames as pixels, word states, mask, pick / place pixels) of every clip of the oracle
    datasets `sets`."""
    tokens, parts = SubgoalTokens(lm), []
    for tasks, seed, split in sets:
        data = load_dataset(env, tasks, seed, split=split)
        parts.append((frame_pixels(data.frames[:, 0]), *tokens(list(data.subgoals)),
                      dataset_points(env, tasks, seed, split)))
        del data
    return tuple(torch.cat(column) for column in zip(*parts))


def refit(lm: TextEncoder, cfg: dict, cache: ArtifactCache | None = None) -> dict:
    """{"state": the fitted head's weights, "curve": its validation scores per check, "after": at the kept
    weights, "log": the training loss, "clips", "seconds"}; cached. Bilinear labels are validated by the
    pixel distance of the maps' points, cells by the cells found (`grounding.fit_early_stopped`)."""
    cache = cache or ArtifactCache()

    def build() -> dict:
        began = time.time()
        first, text, mask, points = head_inputs(lm, cfg["env"], cfg["train"])
        val = list(head_inputs(lm, cfg["env"], [cfg["validation"]]))
        if cfg.get("targets", "cell") == "cell":
            val[3] = labels(cfg, val[3])
        torch.manual_seed(cfg["seed"])
        head, log = build_head(cfg, lm), TrainLog()
        curve = fit_early_stopped(head, (first, text, mask, labels(cfg, points)), tuple(val), cfg["steps"],
                                  cfg["lr"], cfg["batch"], cfg["check_every"], cfg["seed"], log)
        return {"state": head.state_dict(), "curve": curve, "after": validation_scores(head, *val), "log": log,
                "clips": len(first), "seconds": round(time.time() - began, 1)}
    return cache.get_or_build("grounding_refit", _identity(cfg, None, lm),
                              source_hash("visual/grounding.py", "visual/grounding_refit.py"), build)


def _identity(cfg: dict, head: PixelGroundingHead | None, lm: TextEncoder) -> dict:
    return {**cfg, "text_encoder": fingerprint(lm)}


def train_refit(cfg: dict, lm: TextEncoder, minutes: float | None = None, workers: int = 1,
                cache: ArtifactCache | None = None) -> TrainResult:
    """`refit` as a training run (it takes minutes at full scale: no --minutes stop, no dataset workers),
    saying how many validation cells the kept head finds."""
    result = refit(lm, cfg, cache)
    found = result["after"]
    distance = "" if "pick_px" not in found else \
        f"; median distance pick {found['pick_px']:.2f} / place {found['place_px']:.2f} px"
    print(f"validation cells found (exact) by the refit head: pick {found['pick_exact']:.3f}, "
          f"place {found['place_exact']:.3f}{distance} ({result['clips']:,} training clips, {result['seconds']:.0f} s)")
    head = build_head(cfg, lm)
    head.load_state_dict(result["state"])
    record = {"training_seconds": result["seconds"], "validation_curve": result["curve"],
              "validation_after": result["after"], "clips": result["clips"]}
    return TrainResult(head, result["log"], True, record=record)


MODEL = TrainedModel("grounding-refit", "grounding_refit-{env}", config=refit_config,
                     build=build_head, identity=_identity, train=train_refit)


def load_released(env: str, lm: TextEncoder) -> PixelGroundingHead | None:
    """The released head of `env`, or None where its planner keeps the video model's own (`refit_tasks`)."""
    if domain_settings(env).refit_tasks is None:
        return None
    return MODEL.load_released(env, lm).requires_grad_(False)


def released_validation(env: str) -> dict | None:
    """The released head's validation record (curve, accuracy kept, clips), or None where there is none."""
    try:
        info = MODEL.released_info(env)
    except WeightsError:
        return None
    return {k: info[k] for k in ("validation_curve", "validation_after", "clips", "training_seconds")}
