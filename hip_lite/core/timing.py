"""Per-component wall-clock timing (candidate generation, classification, visual planning, ...)."""
import time
from collections import defaultdict
from contextlib import contextmanager


class Timer:
    """Accumulates seconds per named component: `with timer("visual_planning"): ...`."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)

    @contextmanager
    def __call__(self, component: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[component] += time.perf_counter() - start
            self.calls[component] += 1

    def merge(self, other: "Timer") -> None:
        """Add another timer's seconds and calls to this one."""
        for name, sec in other.seconds.items():
            self.seconds[name] += sec
            self.calls[name] += other.calls[name]

    def summary(self) -> dict[str, dict[str, float]]:
        """{component: {total_s, calls, mean_s}}."""
        return {name: {"total_s": round(sec, 4), "calls": self.calls[name],
                       "mean_s": round(sec / max(self.calls[name], 1), 5)}
                for name, sec in sorted(self.seconds.items())}
