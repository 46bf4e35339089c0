"""Which scene geometry paint-block and object-arrange are built with: "legacy" or "calibrated".

The legacy scene asks more precision of a 48 x 64 video plan than it can carry: a plan one pixel off
often fails (measured in notebook 00). The calibrated scene makes every object 1.25 times larger (the
goal tolerances with them, in proportion) and mounts the suction cup on a compliant plunger that
engages a surface up to 2.5 cm below it, as a bellows cup or a spring-loaded level compensator does.

Every model of a domain must be retrained on the calibrated scene, which takes hours; until they are
all released it is opt-in (`HIP_LITE_SCENE=calibrated`) and kept apart from the legacy one: its cache
keys carry the scene's name, and so do its released weights (`<name>@calibrated`). Kitchen-tasks has
one scene only.
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Any, Iterator

SCENE_ENV_VAR = "HIP_LITE_SCENE"
SCENES = ("legacy", "calibrated")
CALIBRATED_DOMAINS = ("paint-block", "object-arrange")


def active_scene() -> str:
    """`$HIP_LITE_SCENE` (default "legacy"); raises ValueError naming the valid scenes."""
    scene = os.environ.get(SCENE_ENV_VAR, "legacy")
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r} in ${SCENE_ENV_VAR}; valid scenes: {', '.join(SCENES)}")
    return scene


def calibrated(env: str) -> bool:
    """Whether domain `env` is built with the calibrated scene in this process."""
    return env in CALIBRATED_DOMAINS and active_scene() == "calibrated"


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
