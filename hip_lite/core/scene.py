"""Which scene paint-block and object-arrange are built with: "legacy", "compliant" or "calibrated".

The legacy scene asks more precision of a 48 x 64 video plan than it can carry: a plan one pixel off
often fails (`pixel_tolerance`, notebook 00). Two changes, measured one at a time:
- "compliant": the suction cup rides on a compliant plunger (a bellows cup or a spring-loaded level
  compensator) and engages a surface up to 2.5 cm under its face. The oracle's executions, and so every
  dataset and model, are those of the legacy scene: only what an imprecise plan achieves changes.
- "calibrated": the compliant cup, and every object 1.25 times larger (the goal tolerances with it, in
  proportion); the workspace and the camera stay. Every model of the two domains is retrained on it.

The calibrated scene is the default, since hip's models on it are released and trained to their budgets; the
others are opt-in (`HIP_LITE_SCENE=legacy`, `HIP_LITE_SCENE=compliant`), the legacy one with its own releases.
Whatever is trained on the calibrated scene is kept apart: its cache keys carry the scene's name, and so do its
released weights (`<name>@calibrated`). Kitchen-tasks has one scene only.
"""
from __future__ import annotations

import os
import subprocess
import sys
from contextlib import contextmanager
from typing import Any, Iterator

SCENE_ENV_VAR = "HIP_LITE_SCENE"
SCENES = ("legacy", "compliant", "calibrated")
DEFAULT_SCENE = "calibrated"
CALIBRATED_DOMAINS = ("paint-block", "object-arrange")
OBJECT_SCALE = {"legacy": 1.0, "compliant": 1.0, "calibrated": 1.25}
SUCTION_STROKE = {"legacy": 0.0, "compliant": 0.025, "calibrated": 0.025}   # m


def active_scene() -> str:
    """`$HIP_LITE_SCENE` (default `DEFAULT_SCENE`); raises ValueError naming the valid scenes."""
    scene = os.environ.get(SCENE_ENV_VAR, DEFAULT_SCENE)
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r} in ${SCENE_ENV_VAR}; valid scenes: {', '.join(SCENES)}")
    return scene


def scene_of(env: str) -> str:
    """The scene domain `env` is built with in this process."""
    return active_scene() if env in CALIBRATED_DOMAINS else "legacy"


def calibrated(env: str) -> bool:
    """Whether domain `env` is built with the calibrated scene (and needs its own models) in this process."""
    return scene_of(env) == "calibrated"


def command_prefix(env: str) -> str:
    """What a shell command that trains or reads `env`'s models in this process's scene sets first: nothing on the
    default scene (or for kitchen-tasks), else `HIP_LITE_SCENE=<scene> ` (the compliant cup reads legacy models)."""
    models = "calibrated" if calibrated(env) else "legacy"
    return f"{SCENE_ENV_VAR}={models} " if env in CALIBRATED_DOMAINS and models != DEFAULT_SCENE else ""


def object_scale(env: str) -> float:
    """How much larger than the legacy scene's the domain's objects are."""
    return OBJECT_SCALE[scene_of(env)]


def suction_stroke(env: str) -> float:
    """How far (m) under its face the suction cup engages a surface (0: only what touches it)."""
    return SUCTION_STROKE[scene_of(env)]


def scene_tag(config: Any) -> str | None:
    """"calibrated" for an artifact config (a dict with an `env`) of a calibrated domain, else None."""
    env = config.get("env") if isinstance(config, dict) else None
    return "calibrated" if isinstance(env, str) and calibrated(env) else None


def tagged_config(config: Any) -> Any:
    """The config with `scene` added where the scene is not the legacy one (legacy keys stay as they were)."""
    tag = scene_tag(config)
    return {**config, "scene": tag} if tag else config


def tagged_weights_name(name: str) -> str:
    """Released weights of a calibrated domain are `<name>@calibrated`, beside the legacy `<name>`."""
    if active_scene() == "calibrated" and any(env in name for env in CALIBRATED_DOMAINS):
        return f"{name}@calibrated"
    return name


@contextmanager
def legacy_scene() -> Iterator[None]:
    """Within: the legacy scene's names and keys (to read a legacy release as a calibrated model's start)."""
    saved = os.environ.get(SCENE_ENV_VAR)
    os.environ[SCENE_ENV_VAR] = "legacy"
    try:
        yield
    finally:
        if saved is None:
            del os.environ[SCENE_ENV_VAR]
        else:
            os.environ[SCENE_ENV_VAR] = saved


def run_in_scene(scene: str, module: str, argv: list[str]) -> int:
    """Run `python -m module argv` in a process built with `scene` (the scene is read at import); its exit code."""
    return subprocess.call([sys.executable, "-m", module, *argv], env={**os.environ, SCENE_ENV_VAR: scene})
