"""Timing shared by the benchmarks: the median time per call in each of several rounds."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable


def round_medians(call: Callable[[], object], calls: int, rounds: int = 5, warmup: int = 10) -> tuple[float, float]:
    """Seconds per call: the median of each of ``rounds`` rounds of ``calls`` calls, after ``warmup`` calls;
    returns the best round and the median round.

    The best round is what the code costs (as timeit advises: noise only ever adds time); on a shared
    machine the median round also holds the other tenants' load.
    """
    for _ in range(warmup):
        call()
    medians = []
    for _ in range(rounds):
        times = []
        for _ in range(calls):
            start = time.perf_counter()
            call()
            times.append(time.perf_counter() - start)
        medians.append(statistics.median(times))
    return min(medians), statistics.median(medians)
