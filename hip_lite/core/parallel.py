"""Map a function over items in worker processes (each builds its own PyBullet client)."""
from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import threading
from typing import Callable, Iterable, TypeVar

from tqdm.auto import tqdm
from tqdm.std import tqdm as tqdm_base   # every tqdm class's base: it holds the lock they share

X = TypeVar("X")
Y = TypeVar("Y")


def progress_enabled() -> bool:
    """Progress bars are on unless HIP_LITE_PROGRESS=0."""
    return os.environ.get("HIP_LITE_PROGRESS", "1") != "0"


def parallel_map(fn: Callable[[X], Y], items: Iterable[X], workers: int = 1, desc: str = "") -> list[Y]:
    """[fn(x) for x in items], in `workers` spawned processes when > 1, with a progress bar."""
    items = list(items)
    bar = dict(total=len(items), desc=desc, disable=not progress_enabled() or not desc, leave=False)
    if workers <= 1 or len(items) <= 1:
        return [fn(x) for x in tqdm(items, **bar)]
    with _sigint_ignored():   # workers inherit it (it survives exec): Ctrl-C stops the parent, which stops them
        pool = mp.get_context("spawn").Pool(min(workers, len(items)), initializer=_one_thread_each)
    with pool:
        return list(tqdm(pool.imap(fn, items), **bar))


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while inside (main thread only): one message on Ctrl-C, not a traceback per worker."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.SIG_DFL if previous is None else previous)


def _one_thread_each() -> None:
    """Workers share the cores: several multi-threaded torch processes on 2 cores spin-wait badly.

    A worker's progress bars take a thread lock, not tqdm's default multiprocessing one: a pool stopped
    by Ctrl-C terminates its workers, and each named semaphore a worker made would outlive it, for the
    resource tracker to report as leaked on the terminal below the one line an interrupt prints."""
    os.environ["OMP_NUM_THREADS"] = "1"
    tqdm_base.set_lock(threading.RLock())
    try:
        import torch   # lazy: a simulator-only worker may run without it
    except ImportError:
        return
    torch.set_num_threads(1)


def chunks(items: list, n: int) -> list[list]:
    """Split into n nearly equal contiguous chunks (empty ones dropped)."""
    size, extra = divmod(len(items), n)
    out, start = [], 0
    for i in range(n):
        end = start + size + (i < extra)
        out.append(items[start:end])
        start = end
    return [c for c in out if c]
