"""Released weights: the trained `full`-scale models that ship inside the package.

Each model is `hip_lite/weights/<name>.pt` (a state dict, fp16 where lossless enough) and
`<name>.json` (its config, the commit that trained it, its sha256 and the command that retrains
it). Loading verifies the checksum and that the stored config equals the one the code expects;
a mismatch fails with a message naming the retraining command.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hip_lite import PACKAGE_DIR, REPO_ROOT
from hip_lite.core.cache import atomic_write_bytes
from hip_lite.core.provenance import provenance
from hip_lite.core.scene import tagged_config, tagged_weights_name

if TYPE_CHECKING:  # torch is imported lazily: `import hip_lite` stays light
    import torch

WEIGHTS_ENV_VAR = "HIP_LITE_WEIGHTS"


class WeightsError(RuntimeError):
    """Released weights are missing, corrupt or were trained with another config."""


class CorruptWeightsError(WeightsError):
    """Released weights exist but are damaged: restore them, never silently retrain over them."""


def weights_dir() -> Path:
    """`$HIP_LITE_WEIGHTS` if set, else hip_lite/weights/."""
    return Path(os.environ.get(WEIGHTS_ENV_VAR, PACKAGE_DIR / "weights"))


def _config_dict(config: Any) -> dict:
    data = tagged_config(asdict(config) if is_dataclass(config) else dict(config))
    return json.loads(json.dumps(data, default=str))  # tuples -> lists, as stored


def save_weights(name: str, state_dict: dict, config: Any, retrain_command: str,
                 half: bool = True, full_precision: tuple[str, ...] = (), **fields) -> Path:
    """Release `state_dict` as `<name>.pt` (+ `<name>.json`).

    Floating tensors are stored fp16 if `half`, except those named in `full_precision` (e.g.
    normalisation statistics, where fp16 rounding would shift every prediction).
    """
    import torch   # lazy: fast CLI start (the CLI reads WeightsError from here)

    def stored(key, v):
        v = v.detach().cpu()
        return v.half() if half and v.is_floating_point() and key not in full_precision else v

    tensors = {k: stored(k, v) for k, v in state_dict.items()}
    name = tagged_weights_name(name)
    buffer = io.BytesIO()
    torch.save(tensors, buffer)
    payload = buffer.getvalue()
    path = weights_dir() / f"{name}.pt"
    atomic_write_bytes(path, payload)
    meta = provenance(name=name, config=_config_dict(config), sha256=hashlib.sha256(payload).hexdigest(),
                      retrain_command=retrain_command, fp16=half, **fields)
    atomic_write_bytes(path.with_suffix(".json"), (json.dumps(meta, indent=1) + "\n").encode())
    return path


def _restore_hint(path: Path) -> str:
    """How to get a damaged release file back: from git when it is the repository's copy."""
    try:
        return f"restore it with: git checkout -- {path.resolve().relative_to(REPO_ROOT)}"
    except ValueError:   # $HIP_LITE_WEIGHTS outside the repository
        return f"copy the repository's hip_lite/weights/{path.relative_to(weights_dir())} over it"


def weights_info(name: str, retrain_command: str | None = None) -> dict:
    """The metadata record of released weights `name`."""
    name = tagged_weights_name(name)
    meta_path = weights_dir() / f"{name}.json"
    if not meta_path.exists():
        hint = f"; train and release them with: {retrain_command}" if retrain_command else ""
        raise WeightsError(f"no released weights named {name!r} in {weights_dir()}{hint}")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CorruptWeightsError(f"{meta_path} is not valid JSON ({exc}); {_restore_hint(meta_path)}") from None
    if not isinstance(meta, dict) or not {"sha256", "config"} <= set(meta):
        raise CorruptWeightsError(f"{meta_path} lacks its sha256 or config; {_restore_hint(meta_path)}")
    return meta


def load_weights(name: str, config: Any | None, retrain_command: str | None = None) -> dict:
    """Load released weights as float32 tensors, verifying checksum and (unless None) config."""
    import torch   # lazy: fast CLI start

    meta = weights_info(name, retrain_command)
    retrain = meta.get("retrain_command", "the training command of this model")
    name = tagged_weights_name(name)
    # the config first: weights of another config are of no use, intact or not (and need no reading)
    expected = meta["config"] if config is None else _config_dict(config)
    if meta["config"] != expected:
        changed = sorted(k for k in set(expected) | set(meta["config"])
                         if expected.get(k) != meta["config"].get(k))
        raise WeightsError(f"released weights {name!r} were trained with another config "
                           f"(differs in: {', '.join(changed)}); retrain with: {retrain}")
    path = weights_dir() / f"{name}.pt"
    if not path.exists():
        raise CorruptWeightsError(f"released weights {name!r} have metadata but no {path}; {_restore_hint(path)}, "
                                  f"or retrain from scratch: {retrain} --retrain")
    payload = path.read_bytes()
    if hashlib.sha256(payload).hexdigest() != meta["sha256"]:
        raise CorruptWeightsError(f"released weights {name!r} are corrupt (sha256 mismatch in {path}); "
                                  f"{_restore_hint(path)}, or retrain from scratch: {retrain} --retrain")
    tensors = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    return {k: (v.float() if v.is_floating_point() else v) for k, v in tensors.items()}


def is_released(name: str) -> bool:
    """Whether released weights `name` exist here (intact or not: loading them checks that)."""
    return (weights_dir() / f"{tagged_weights_name(name)}.json").exists()


def load_if_released(name: str, config: Any) -> dict | None:
    """`load_weights(name, config)`, or None when there are none of this config; corrupt ones raise."""
    try:
        return load_weights(name, config)
    except CorruptWeightsError:
        raise   # a damaged release must be named, not silently replaced by hours of training
    except WeightsError:
        return None


def fingerprint(weights: torch.nn.Module | dict) -> str:
    """A short hash of a module's weights (or of a state dict): a model that reads another's outputs, or starts
    from its weights, records which one it read."""
    state = weights if isinstance(weights, dict) else weights.state_dict()
    digest = hashlib.sha256()
    for key, tensor in sorted(state.items()):
        digest.update(key.encode())
        digest.update(tensor.detach().float().numpy().tobytes())
    return digest.hexdigest()[:16]
