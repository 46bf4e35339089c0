"""Artifact cache: datasets and trained models keyed by (name, config, code version).

Writes are atomic (temp file + rename) and every payload carries a sha256 in a sidecar, so a
corrupt or half-written file is detected on load and rebuilt instead of silently used.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pickle
import tempfile
import time
import warnings
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any, Callable

from hip_lite import PACKAGE_DIR, REPO_ROOT
from hip_lite.core.scene import tagged_config

CACHE_ENV_VAR = "HIP_LITE_CACHE"
# A write in progress renames its temp file seconds after its last byte; one this old was killed mid-write.
STALE_TMP_S = 3600.0
_swept: set[Path] = set()


def default_cache_dir() -> Path:
    """`$HIP_LITE_CACHE` if set, else `runs/cache/` in the repository (git-ignored)."""
    return Path(os.environ.get(CACHE_ENV_VAR, REPO_ROOT / "runs" / "cache"))


def source_hash(*relative_paths: str) -> str:
    """A short hash of package source files (paths relative to hip_lite/, folders recurse).

    Use it as an artifact's code version: only changes to the code that built it invalidate it.
    """
    digest = hashlib.sha256()
    for rel in sorted(relative_paths):
        path = PACKAGE_DIR / rel
        files = sorted(path.rglob("*.py")) if path.is_dir() else [path]
        for file in files:
            digest.update(str(file.relative_to(PACKAGE_DIR)).encode())
            digest.update(file.read_bytes())
    return digest.hexdigest()[:12]


# Modules whose classes sit in cache entries written before the package had folders (a checkpoint's
# TrainLog, an oracle dataset): their old names still load, so no checkpoint is lost to the move.
MOVED_MODULES = {"hip_lite.training": "hip_lite.core.training", "hip_lite.datasets": "hip_lite.envs.datasets"}


class _Unpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        return super().find_class(MOVED_MODULES.get(module, module), name)


def _jsonable(config: Any) -> Any:
    """The config as stored and hashed; a calibrated-scene artifact's carries its scene (hip_lite.core.scene)."""
    return tagged_config(asdict(config) if is_dataclass(config) else config)


def artifact_key(name: str, config: Any, code_version: str) -> str:
    """The cache key: sha256 of the name, the JSON-serialised config and the code version."""
    blob = json.dumps({"name": name, "config": _jsonable(config), "code": code_version},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` so that readers see either the old file or the complete new one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600 files; give them the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class ArtifactCache:
    """A directory of pickled artifacts, one `<name>/<key>.pkl` plus a `.json` sidecar each."""

    def __init__(self, root: str | Path | None = None):
        self.root = Path(root) if root is not None else default_cache_dir()
        if self.root not in _swept:   # once per process: caches are opened often
            _swept.add(self.root)
            self.remove_stale_temp_files()

    def remove_stale_temp_files(self, older_than_s: float = STALE_TMP_S) -> list[Path]:
        """Delete the temp files of killed writes; younger ones may be another run's write in progress."""
        removed = []
        for tmp in self.root.glob("*/*.tmp"):
            with contextlib.suppress(FileNotFoundError):   # a concurrent sweep or rename got there first
                if time.time() - tmp.stat().st_mtime > older_than_s:
                    tmp.unlink()
                    removed.append(tmp)
        return removed

    def path(self, name: str, config: Any, code_version: str) -> Path:
        """Where the artifact for (name, config, code_version) lives."""
        return self.root / name / f"{artifact_key(name, config, code_version)}.pkl"

    def load(self, name: str, config: Any, code_version: str) -> Any | None:
        """The cached artifact, or None when absent, corrupt or partial (then it is removed)."""
        path = self.path(name, config, code_version)
        meta_path = path.with_suffix(".json")
        if not path.exists() or not meta_path.exists():
            return None
        try:
            expected = json.loads(meta_path.read_text())["sha256"]
        except Exception as exc:  # any failure means: rebuild
            return self._discard(path, meta_path, exc)
        try:
            if expected != _sha256(path):
                raise ValueError("checksum mismatch")
            with open(path, "rb") as handle:
                return _Unpickler(handle).load()
        except Exception as exc:
            return self._discard(path, path, exc)

    def _discard(self, path: Path, unreadable: Path, exc: Exception) -> None:
        """Warn, naming the file that failed (payload or sidecar), and remove the entry."""
        warnings.warn(f"cache entry {unreadable} is unreadable ({exc}); rebuilding it", stacklevel=3)
        self._unlink(path)

    @staticmethod
    def _unlink(path: Path) -> None:
        path.unlink(missing_ok=True)
        path.with_suffix(".json").unlink(missing_ok=True)

    def remove(self, name: str, config: Any, code_version: str) -> None:
        """Delete the artifact for (name, config, code_version), if any."""
        self._unlink(self.path(name, config, code_version))

    def save(self, name: str, config: Any, code_version: str, obj: Any) -> Path:
        """Store `obj` atomically; the sidecar is written last, so it marks a complete entry."""
        path = self.path(name, config, code_version)
        atomic_write_bytes(path, pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))
        meta = {"name": name, "config": _jsonable(config), "code_version": code_version,
                "sha256": _sha256(path)}
        atomic_write_bytes(path.with_suffix(".json"), json.dumps(meta, indent=1, default=str).encode())
        return path

    def get_or_build(self, name: str, config: Any, code_version: str, build: Callable[[], Any]) -> Any:
        """Return the cached artifact, building and storing it first if needed."""
        obj = self.load(name, config, code_version)
        if obj is None:
            obj = build()
            self.save(name, config, code_version, obj)
        return obj
