"""Who produced a result: git commit, device, time. Attached to figures and released weights."""
import datetime as _dt
import subprocess

from hip_lite import REPO_ROOT
from hip_lite.core.devices import describe_device

CODE_PATHS = ("hip_lite", ":!hip_lite/weights", "notebooks/*.ipynb", "pyproject.toml", "environment.txt")


def git_commit() -> str:
    """The current commit (with '+dirty' when the work tree has changes), or 'unknown' outside git."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True,
                             text=True, check=True).stdout.strip()
        # only the code counts: a run that rewrites figures/ must not mark its own results dirty
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS],
                               cwd=REPO_ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("+dirty" if dirty else "")


def provenance(**fields) -> dict:
    """A provenance record: the given fields plus commit, device and a UTC timestamp."""
    record = dict(fields)
    record.setdefault("commit", git_commit())
    record.setdefault("device", describe_device())
    record.setdefault("created_utc", _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    return record
