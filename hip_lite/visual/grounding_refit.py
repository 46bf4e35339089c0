"""The pick and place maps, refit alone on more demonstrations after the video model trained.

Why. Trained beside the noise model on its 1,000 tasks' clips (36,000 steps), the video model's
grounding head memorises them: it finds the pick and place cell of 1.00 of those clips, and of 0.57-0.74
of any other tasks' (seen and unseen alike: it over-fits, it does not fail to generalise). A plan whose
maps point at the wrong cell rarely works. Labels cost only the oracle's demonstrations, which we can
generate at will.

What. A `PixelGroundingHead` (the same text query, keys from the first frame's pixels rather than its
latent) fitted alone (`grounding.fit_early_stopped`) on the first frames of the video model's 1,000
training tasks and `REFIT_TASKS` more seen tasks (another seed), keeping the weights that find the most
cells of 100 other seen tasks; unseen tasks are never looked at. The noise model is unchanged: it reads
this head's pick and place maps where it read its own head's (`VideoPlanner.grounding_logits`), and its
own head still gives the free maps. `VideoPlanner.released` uses the released one where there is one;
kitchen-tasks' own head already finds 0.98 of unseen pick cells and stays.
"""
from __future__ import annotations

import time

import torch

from hip_lite.core.cache import ArtifactCache, source_hash
from hip_lite.envs.datasets import load_dataset
from hip_lite.visual.grounding import PixelGroundingHead, cell_accuracy, dataset_cells, fit_early_stopped, frame_pixels
from hip_lite.task.language import LanguageModel
from hip_lite.core.scales import get_scale
from hip_lite.core.training import TrainLog
from hip_lite.visual.video_diffusion import SubgoalTokens, diffusion_config
from hip_lite.core.weights import WeightsError, fingerprint, load_weights, save_weights, weights_info

REFIT_TASKS = {"paint-block": 3000, "object-arrange": 3000}   # extra seen tasks at full scale
EXTRA_SEED, VALIDATION_SEED = 1, 5   # the video model trained on seed 0's tasks


def refit_config(env: str, scale: str) -> dict:
    """Which clips the refit reads (`(tasks, seed, split)` per set) and how long it fits."""
    full = get_scale(scale).name == "full"
    train_tasks = diffusion_config(env, scale).train_tasks
    extra = REFIT_TASKS.get(env, 3000) if full else 16
    return {"env": env, "train": [(train_tasks, 0, "seen"), (extra, EXTRA_SEED, "seen")],
            "validation": (100 if full else 8, VALIDATION_SEED, "seen"), "steps": 4000 if full else 100,
            "lr": 1e-3, "batch": 64, "check_every": 250 if full else 25, "seed": 0}


def head_inputs(lm: LanguageModel, env: str, sets: list[tuple]) -> tuple[torch.Tensor, ...]:
    """(first frames as pixels, word states, mask, pick / place cells) of every clip of the oracle
    datasets `sets`."""
    tokens, parts = SubgoalTokens(lm), []
    for tasks, seed, split in sets:
        data = load_dataset(env, tasks, seed, split=split)
        parts.append((frame_pixels(data.frames[:, 0]), *tokens(list(data.subgoals)),
                      dataset_cells(env, tasks, seed, split)))
        del data
    return tuple(torch.cat(column) for column in zip(*parts))


def refit(lm: LanguageModel, cfg: dict, cache: ArtifactCache | None = None) -> dict:
    """{"state": the fitted head's weights, "curve": its validation cell accuracy per check, "after": at
    the kept weights, "log": the training loss, "clips", "seconds"}; cached."""
    cache = cache or ArtifactCache()

    def build() -> dict:
        began = time.time()
        train = head_inputs(lm, cfg["env"], cfg["train"])
        val = head_inputs(lm, cfg["env"], [cfg["validation"]])
        torch.manual_seed(cfg["seed"])
        head, log = PixelGroundingHead(lm.cfg.dim), TrainLog()
        curve = fit_early_stopped(head, train, val, cfg["steps"], cfg["lr"], cfg["batch"], cfg["check_every"],
                                  cfg["seed"], log)
        return {"state": head.state_dict(), "curve": curve, "after": cell_accuracy(head, *val), "log": log,
                "clips": len(train[0]), "seconds": round(time.time() - began, 1)}
    return cache.get_or_build("grounding_refit", _identity(cfg, lm), source_hash("visual/grounding.py", "visual/grounding_refit.py"),
                              build)


def _identity(cfg: dict, lm: LanguageModel) -> dict:
    return {**cfg, "text_encoder": fingerprint(lm)}


def weights_name(env: str) -> str:
    return f"grounding_refit-{env}"


def retrain_command(env: str) -> str:
    return f"python -m hip_lite train grounding-refit --env {env} --scale full --release"


def release(result: dict, lm: LanguageModel, cfg: dict) -> None:
    save_weights(weights_name(cfg["env"]), result["state"], _identity(cfg, lm), retrain_command=retrain_command(cfg["env"]),
                 training_curve=result["log"].curve(), training_seconds=result["seconds"],
                 validation_curve=result["curve"], validation_after=result["after"], clips=result["clips"])


def load_released(env: str, lm: LanguageModel) -> PixelGroundingHead | None:
    """The released head of `env`, or None where `env` has none (`REFIT_TASKS`)."""
    if env not in REFIT_TASKS:
        return None
    head = PixelGroundingHead(lm.cfg.dim)
    head.load_state_dict(load_weights(weights_name(env), _identity(refit_config(env, "full"), lm), retrain_command(env)))
    return head.eval().requires_grad_(False)


def released_validation(env: str) -> dict | None:
    """The released head's validation record (curve, accuracy kept, clips), or None where there is none."""
    try:
        info = weights_info(weights_name(env))
    except WeightsError:
        return None
    return {k: info[k] for k in ("validation_curve", "validation_after", "clips", "training_seconds")}
