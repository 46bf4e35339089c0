"""Torch device selection: CUDA when present, else CPU."""


def get_device(prefer: str | None = None):
    """Return `prefer` if given, else cuda when available, else cpu."""
    import torch

    if prefer is not None:
        return torch.device(prefer)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def describe_device() -> str:
    """A short human-readable description of the compute device, for provenance records."""
    import os
    import platform

    try:
        import torch

        if torch.cuda.is_available():
            return f"cuda: {torch.cuda.get_device_name(0)}"
    except ImportError:
        pass
    return f"cpu: {platform.processor() or platform.machine()}, {os.cpu_count()} cores"
