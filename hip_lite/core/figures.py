"""One helper to save figures and result tables with a provenance record beside them.

`full` scale writes the committed `figures/`; any other scale writes `runs/<scale>/figures/`
(git-ignored), so running the tests never overwrites committed results.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from hip_lite import REPO_ROOT
from hip_lite.core.cache import atomic_write_bytes
from hip_lite.core.provenance import provenance
from hip_lite.core.scene import active_scene

RUNS_ENV_VAR = "HIP_LITE_RUNS"
_STARTED = time.time()  # wall time is measured from the first import of hip_lite.core.figures


def runs_dir(scale: str) -> Path:
    """Where executed notebooks and ci-scale outputs go: `$HIP_LITE_RUNS/<scale>` or `runs/<scale>`."""
    return Path(os.environ.get(RUNS_ENV_VAR, REPO_ROOT / "runs")) / scale


def figures_dir(scale: str) -> Path:
    """`figures/` for full scale, else `runs/<scale>/figures/`."""
    return REPO_ROOT / "figures" if scale == "full" else runs_dir(scale) / "figures"


def _record(scale: str, seeds, tasks, fields: dict) -> dict:
    """The provenance of a figure or result, with the scene paint-block and object-arrange were built in."""
    return provenance(scale=scale, seeds=seeds, tasks=tasks, wall_time_s=round(time.time() - _STARTED, 1),
                      **{"scene": active_scene(), **fields})


def _write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, default=str) + "\n").encode())


def save_figure(fig, name: str, scale: str, *, seeds, tasks, paper_figure: bool = False, **fields) -> Path:
    """Save `fig` as PNG (and PDF when it regenerates a paper figure) plus `<name>.json` provenance.

    `seeds` and `tasks` (per split; None where they do not apply) are required so no record lacks
    them; `fields` add what else produced it (env, notebook, ...). Returns the PNG path.
    """
    out = figures_dir(scale)
    out.mkdir(parents=True, exist_ok=True)
    png = out / f"{name}.png"
    fig.savefig(png, dpi=120, bbox_inches="tight")
    if paper_figure:
        fig.savefig(out / f"{name}.pdf", bbox_inches="tight")
    _write_json(out / f"{name}.json", _record(scale, seeds, tasks, {"figure": png.name, **fields}))
    return png


def save_result(data: dict, name: str, scale: str, *, seeds, tasks, **fields) -> Path:
    """Save a results table (JSON-serialisable dict) as `<name>.result.json` with provenance inline."""
    out = figures_dir(scale)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.result.json"
    _write_json(path, {"provenance": _record(scale, seeds, tasks, fields), "data": data})
    return path


def load_result(name: str, scale: str = "full") -> dict | None:
    """The `data` of a saved result table, or None when it has not been produced yet."""
    return _load_part(name, scale, "data")


def load_provenance(name: str, scale: str = "full") -> dict | None:
    """The provenance record of a saved result table, or None when it has not been produced yet."""
    return _load_part(name, scale, "provenance")


def _load_part(name: str, scale: str, part: str) -> dict | None:
    path = figures_dir(scale) / f"{name}.result.json"
    return json.loads(path.read_text())[part] if path.exists() else None
