"""Notebook 06's tables: Table 1's baselines beside HiP, on the same data budget.

The paper insists that every method of Table 1 learns from the same data (its appendix: 110k datapoints for
Gato and SayCan against HiP's 100k videos and 10k trajectories). Ours learn from the same oracle clips of the
same train tasks; `training_budget` reads what each released model was trained on from its record, so the
table is what the shipped weights saw, not what a config says they would.
"""
from __future__ import annotations

from hip_lite.baselines import action_diffuser, gato, saycan, trajectory_transformer, transformer_bc
from hip_lite.core.weights import WeightsError, weights_info

# Table 1's baselines by planner (and `train`) name: the four oracle-subgoal policies, and SayCan; UniPi
# (baselines/unipi.py) joins them once a trained model is released
BASELINES = {m.MODEL.name: m.MODEL for m in (transformer_bc, gato, trajectory_transformer, action_diffuser, saycan)}
ONLY_ON = {"saycan": saycan.DOMAINS}   # the paper runs SayCan where its pick-and-place primitive exists


# what HiP's levels are trained on, by the weights name of the model that learns it
HIP_MODELS = {"video_diffusion-{env}": "HiP: video model (D_video)",
              "inverse_dynamics-{env}-resnet": "HiP: inverse dynamics (D_inv)",
              "subgoal_classifier-{env}": "HiP: f_phi (D_classify)"}


def runs_on(name: str, env: str) -> bool:
    """Whether baseline `name` is run on domain `env` (as in the paper)."""
    return env in ONLY_ON.get(name, (env,))


def training_budget(weights: str) -> dict | None:
    """What released model `weights` learnt from, from its record: its train tasks, its optimiser steps and
    batch, the examples it drew (steps x batch) and its minutes of training; None if it is not released."""
    try:
        info = weights_info(weights)
    except WeightsError:
        return None
    config, curve = info["config"], info.get("training_curve") or {}
    steps = curve["steps"][-1] + 1 if curve.get("steps") else config.get("steps")
    batch = config.get("batch_size")
    seconds = info.get("training_seconds", (curve.get("seconds") or [None])[-1])   # a record without it: its curve's
    return {"train_tasks": config.get("train_tasks"), "steps": steps, "batch_size": batch,
            "examples_drawn": steps * batch if steps and batch else None,
            "training_minutes": None if seconds is None else round(seconds / 60, 1)}


def budget_rows(env: str) -> list[dict]:
    """`training_budget` of HiP's three learnt levels and of each baseline on `env` (budget None: not released)."""
    named = [(label, pattern.format(env=env)) for pattern, label in HIP_MODELS.items()]
    named += [(name, model.weights_name(env)) for name, model in BASELINES.items() if runs_on(name, env)]
    return [{"model": label, "weights": weights, "budget": training_budget(weights)} for label, weights in named]


def budget_lines(rows: list[dict]) -> list[str]:
    """`budget_rows` as a fixed-width table."""
    lines = [f"{'model':<34}{'train tasks':>12}{'steps':>8}{'batch':>7}{'examples drawn':>16}{'train min':>10}"]
    for r in rows:
        b = r["budget"]
        lines.append(f"{r['model']:<34}" + (f"{b['train_tasks']:>12,}{b['steps']:>8,}{b['batch_size']:>7}"
                                            f"{b['examples_drawn']:>16,}{b['training_minutes']:>10.0f}"
                                            if b else f"{'not released yet':>53}"))
    return lines
