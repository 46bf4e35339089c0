"""`python -m hip_lite reproduce`: run the notebooks in order with papermill, skipping up-to-date ones."""
from __future__ import annotations

import ast
import hashlib
import json
import os
import re
import time
from pathlib import Path

import nbformat
import papermill
from jupyter_client.manager import AsyncKernelManager

from hip_lite import PACKAGE_DIR, REPO_ROOT
from hip_lite.core.cache import atomic_write_bytes
from hip_lite.core.figures import runs_dir
from hip_lite.core.parallel import progress_enabled
from hip_lite.core.scales import get_scale
from hip_lite.envs import DOMAINS, get_domain

NOTEBOOK_DIR = REPO_ROOT / "notebooks"
# Notebooks that study one domain per run (their `env_name` parameter). At full scale one run takes
# ~40 minutes, so `reproduce` runs them once per domain instead of looping inside the notebook: each
# run stays within the 45-minute budget and writes its own figures/<name>_<env>.* files.
PER_DOMAIN = ("03_visual_planning", "05_hip", "06_baselines", "08_pretraining_inverse_dynamics")


def list_notebooks(only: list[str] | None = None) -> list[Path]:
    """Numbered notebooks in order; `only` keeps those whose name starts with one of the prefixes."""
    books = sorted(NOTEBOOK_DIR.glob("[0-9][0-9]_*.ipynb"))
    if only:
        books = [b for b in books if any(b.name.startswith(prefix) for prefix in only)]
        if not books:
            raise ValueError(f"no notebook matches --only {' '.join(only)}; notebooks: "
                             f"{', '.join(b.stem for b in sorted(NOTEBOOK_DIR.glob('[0-9][0-9]_*.ipynb')))}")
    return books


def notebook_runs(notebook: Path, scale: str, envs: list[str] | None = None) -> list[tuple[str, dict]]:
    """(executed copy's file name, papermill parameters) for each run of `notebook` at `scale`: one run
    with the notebook's defaults, except a PER_DOMAIN notebook at full scale, which runs once for each
    of `envs` (default: every domain)."""
    if scale != "full" or notebook.stem not in PER_DOMAIN:
        return [(notebook.name, {"scale": scale})]
    return [(f"{notebook.stem}-{env}.ipynb", {"scale": scale, "env_name": env}) for env in envs or DOMAINS]


def _fingerprint(notebook: Path, parameters: dict) -> str:
    """Changes when the notebook, any package source or the parameters change."""
    digest = hashlib.sha256(notebook.read_bytes() + json.dumps(parameters, sort_keys=True).encode())
    for src in sorted(PACKAGE_DIR.rglob("*.py")):
        digest.update(src.read_bytes())
    return digest.hexdigest()


def reproduce(scale: str = "ci", only: list[str] | None = None, out: str | Path | None = None,
              force: bool = False, envs: list[str] | None = None) -> list[dict]:
    """Execute the notebooks at `scale`; executed copies go to `out` (default runs/<scale>/notebooks).
    `envs` limits the domains that the per-domain notebooks run for at full scale."""
    get_scale(scale)
    for env in envs or ():
        get_domain(env)
    notebooks = list_notebooks(only)   # before making `out`: a bad --only leaves nothing behind
    # absolute: the kernel runs in notebooks/, and its log lies beside the executed copy
    out = Path(out).resolve() if out else runs_dir(scale) / "notebooks"
    out.mkdir(parents=True, exist_ok=True)
    stamp_path, times_path = out / ".stamps.json", out / ".seconds.json"
    stamps = json.loads(stamp_path.read_text()) if stamp_path.exists() else {}
    seconds = json.loads(times_path.read_text()) if times_path.exists() else {}
    runs = [(notebook, out / name, parameters, _fingerprint(notebook, parameters)) for notebook in notebooks
            for name, parameters in notebook_runs(notebook, scale, envs)]
    report, start = [], time.time()
    for k, (notebook, target, parameters, fingerprint) in enumerate(runs):
        print(f"[{k + 1}/{len(runs)}] ", end="")
        try:
            report.append(_run_once(papermill, notebook, target, parameters, fingerprint, stamps, force, seconds))
        finally:   # also after a failure, which drops that notebook's stamp
            atomic_write_bytes(stamp_path, json.dumps(stamps, indent=1).encode())
            atomic_write_bytes(times_path, json.dumps(seconds, indent=1).encode())
        todo = [run[1].name for run in runs[k + 1:] if force or not _up_to_date(run[1], run[3], stamps)]
        print(_time_left(time.time() - start, todo, seconds))
    return report


def _up_to_date(target: Path, fingerprint: str, stamps: dict) -> bool:
    """Whether the executed copy at `target` is there and was run from this notebook, code and parameters."""
    return target.exists() and stamps.get(target.name) == fingerprint


def _time_left(elapsed: float, todo: list[str], seconds: dict) -> str:
    """Elapsed time, and the time of the runs `todo` estimated from their last runs in this folder."""
    line = f"    elapsed {elapsed / 60:.1f} min"
    if not todo:
        return line
    known = [seconds[n] for n in todo if n in seconds]
    if not known:
        return f"{line}; {len(todo)} to run, not timed here before (README's 'How long it takes' has measured times)"
    guess = sum(known) / 60
    return (f"{line}; {len(todo)} to run, about {guess:.0f} min more by their last runs here"
            + (f" ({len(todo) - len(known)} of them not timed here before)" if len(known) < len(todo) else ""))


def _run_once(papermill, notebook: Path, target: Path, parameters: dict, fingerprint: str, stamps: dict,
              force: bool, seconds: dict) -> dict:
    """Run `notebook` with `parameters` into `target` unless an up-to-date copy is there; record its time
    in `seconds`."""
    label = target.stem
    if not force and _up_to_date(target, fingerprint, stamps):
        print(f"{label}: up to date, skipped")
        return {"notebook": label, "status": "skipped"}
    print(f"{label}: running with {parameters} (a bar counts its cells) ...", flush=True)
    start = time.time()
    try:
        _execute_into(papermill, notebook, target, parameters)
    except Exception:
        stamps.pop(target.name, None)   # a failed run's notebook is at `target`, not up to date
        raise
    took = time.time() - start
    print(f"{label}: done in {took:.0f} s -> {target}")
    stamps[target.name], seconds[target.name] = fingerprint, round(took, 1)
    return {"notebook": label, "status": "ran", "seconds": round(took, 1)}


def changed_parameters(notebook: Path, parameters: dict) -> dict:
    """The parameters that differ from the notebook's own defaults: papermill adds an "injected-parameters"
    cell for any it is given, so a run at the defaults (ci) keeps the notebook as it is written."""
    defaults = {name: p["default"] for name, p in papermill.inspect_notebook(str(notebook)).items()}
    return {k: v for k, v in parameters.items() if k not in defaults or _literal(defaults[k]) != v}


def _literal(source: str):
    try:
        return ast.literal_eval(source)
    except (ValueError, SyntaxError):   # an expression, not a literal: never equal to a given value
        return object()


def _execute_into(papermill, notebook: Path, target: Path, parameters: dict) -> None:
    """Execute `notebook` into `target`, which only an interrupt leaves untouched: papermill writes
    as it goes, so it writes a hidden partial copy that replaces `target` when the run ends."""
    partial = target.with_name(f".{target.stem}.partial.ipynb")
    manager = type("KernelManager", (_KernelLogManager,), {"log_path": target.with_name(f".{target.stem}.kernel.log")})
    try:
        papermill.execute_notebook(str(notebook), str(partial), parameters=changed_parameters(notebook, parameters),
                                   cwd=str(NOTEBOOK_DIR),
                                   kernel_name="python3", progress_bar=progress_enabled(), kernel_manager_class=manager)
    except KeyboardInterrupt:
        partial.unlink(missing_ok=True)   # the previous complete copy, if any, stays, with its stamp
        raise
    finally:
        if partial.exists():   # finished, or failed in a cell (its notebook shows where)
            run = nbformat.read(partial, as_version=4)
            run.metadata.papermill.output_path = str(target)
            prune_widget_state(run)
            nbformat.write(run, partial)
            os.replace(partial, target)


WIDGET_STATE = "application/vnd.jupyter.widget-state+json"
WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"


def prune_widget_state(notebook) -> int:
    """Drop the stored widget models that no output shows, nor any shown widget refers to (progress bars of
    training that ran in an earlier execution, which the kernel kept in its widget state); returns how many.
    Without it a notebook re-executed warm still carries the bars of its first, cold run."""
    state = notebook.metadata.get("widgets", {}).get(WIDGET_STATE, {}).get("state")
    if not state:
        return 0
    shown = [output["data"][WIDGET_VIEW]["model_id"] for cell in notebook.cells for output in cell.get("outputs", [])
             if WIDGET_VIEW in output.get("data", {})]
    kept, todo = set(), [m for m in shown if m in state]
    while todo:                                   # a widget's state names its layout, style and children
        model = todo.pop()
        if model not in kept:
            kept.add(model)
            todo += [m for m in re.findall(r"IPY_MODEL_([0-9a-f]+)", json.dumps(state[model])) if m in state]
    dropped = [m for m in state if m not in kept]
    for model in dropped:
        del state[model]
    return len(dropped)


class _KernelLogManager(AsyncKernelManager):
    """A kernel whose own log (its stderr) goes to `log_path`, not to our terminal: it holds a TCP
    warning on every run, and a traceback when Ctrl-C stops the kernel in mid-cell."""

    log_path: Path

    async def start_kernel(self, **kw):
        with open(self.log_path, "wb") as handle:   # the kernel process keeps its own descriptor
            return await super().start_kernel(stderr=handle, **kw)
