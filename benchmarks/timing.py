"""What every benchmark shares: the median of repeated calls after one warm-up."""

from __future__ import annotations

import statistics
import time

#: Timed repeats of each measurement (after one untimed warm-up call).
REPEATS = 5


def median_time(fn, repeats: int = REPEATS) -> tuple[float, object]:
    """Median seconds of ``repeats`` calls of ``fn`` after one warm-up, and its last result."""
    out = fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out
