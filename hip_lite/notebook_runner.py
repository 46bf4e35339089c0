"""`python -m hip_lite reproduce`: run the notebooks in order with papermill, skipping up-to-date ones."""
from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

from hip_lite import PACKAGE_DIR, REPO_ROOT
from hip_lite.figures import runs_dir
from hip_lite.scales import get_scale

NOTEBOOK_DIR = REPO_ROOT / "notebooks"


def list_notebooks(only: list[str] | None = None) -> list[Path]:
    """Numbered notebooks in order; `only` keeps those whose name starts with one of the prefixes."""
    books = sorted(NOTEBOOK_DIR.glob("[0-9][0-9]_*.ipynb"))
    if only:
        books = [b for b in books if any(b.name.startswith(prefix) for prefix in only)]
        if not books:
            raise ValueError(f"no notebook matches --only {' '.join(only)}; notebooks: "
                             f"{', '.join(b.stem for b in sorted(NOTEBOOK_DIR.glob('[0-9][0-9]_*.ipynb')))}")
    return books


def _fingerprint(notebook: Path, scale: str) -> str:
    """Changes when the notebook, any package source or the scale changes."""
    digest = hashlib.sha256(notebook.read_bytes() + scale.encode())
    for src in sorted(PACKAGE_DIR.rglob("*.py")):
        digest.update(src.read_bytes())
    return digest.hexdigest()


def reproduce(scale: str = "ci", only: list[str] | None = None, out: str | Path | None = None,
              force: bool = False) -> list[dict]:
    """Execute the notebooks at `scale`; executed copies go to `out` (default runs/<scale>/notebooks)."""
    import papermill

    get_scale(scale)
    out = Path(out) if out else runs_dir(scale) / "notebooks"
    out.mkdir(parents=True, exist_ok=True)
    stamp_path = out / ".stamps.json"
    stamps = json.loads(stamp_path.read_text()) if stamp_path.exists() else {}
    report = []
    for notebook in list_notebooks(only):
        target = out / notebook.name
        fingerprint = _fingerprint(notebook, scale)
        if not force and target.exists() and stamps.get(notebook.name) == fingerprint:
            print(f"{notebook.stem}: up to date, skipped")
            report.append({"notebook": notebook.stem, "status": "skipped"})
            continue
        print(f"{notebook.stem}: running at scale {scale} ...", flush=True)
        start = time.time()
        papermill.execute_notebook(str(notebook), str(target), parameters={"scale": scale},
                                   cwd=str(NOTEBOOK_DIR), kernel_name="python3", progress_bar=False)
        seconds = time.time() - start
        print(f"{notebook.stem}: done in {seconds:.0f} s -> {target}")
        stamps[notebook.name] = fingerprint
        stamp_path.write_text(json.dumps(stamps, indent=1))
        report.append({"notebook": notebook.stem, "status": "ran", "seconds": round(seconds, 1)})
    return report
