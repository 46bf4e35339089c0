"""Import PyBullet without its "pybullet build time" banner (it would be an extra line on the
terminal beside the CLI's one-line errors)."""
import ctypes
import os
import sys


def _quiet_import():
    sys.stdout.flush()
    sys.stderr.flush()
    devnull = os.open(os.devnull, os.O_WRONLY)
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    for fd in saved:
        os.dup2(devnull, fd)
    try:
        import pybullet
    finally:
        ctypes.CDLL(None).fflush(None)  # drop whatever sits in C's stdio buffers into devnull
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)
    return pybullet


p = _quiet_import()
