"""Shared benchmark helpers: thread setup, min/median timing, peak RSS."""

from __future__ import annotations

import os
import resource
import statistics
import time
from typing import Callable


def setup_threads(n: int) -> None:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    os.environ["OMP_NUM_THREADS"] = str(n)
    os.environ["NUMBA_NUM_THREADS"] = str(n)


def timed(fn: Callable[[], object], runs: int, warmup: int = 1) -> tuple[float, float, list[float]]:
    """(min, median, all) seconds of ``runs`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts), statistics.median(ts), ts


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far (MB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
