"""Torch device selection: CUDA when present, else CPU."""
import os
import platform


def get_device(prefer: str | None = None):
    """Return `prefer` if given, else cuda when available, else cpu."""
    import torch   # lazy: fast CLI start (provenance records import this module)

    if prefer is not None:
        return torch.device(prefer)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def describe_device() -> str:
    """A short human-readable description of the compute device, for provenance records."""
    try:
        import torch   # lazy: fast CLI start

        if torch.cuda.is_available():
            return f"cuda: {torch.cuda.get_device_name(0)}"
    except ImportError:
        pass
    return f"cpu: {platform.processor() or platform.machine()}, {os.cpu_count()} cores"
