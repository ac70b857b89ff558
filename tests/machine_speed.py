"""A fixed CPU workload that tells which speed phase this (shared, virtual) machine is in.

The same code's timings swing by up to 2x here between hours (docs/PERFORMANCE.md); printing
this probe beside a figure says whether it was taken in a fast or a slow phase. The workload is
the kind the nodes run between the compiled calls: a Python loop over small numpy operations.
"""

from __future__ import annotations

import statistics
import time

import numpy as np


def speed_probe(repeats: int = 5, iterations: int = 20_000) -> float:
    """Median wall time [ms] of ``iterations`` small numpy operations in a Python loop."""
    base = np.arange(10.0)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        total = 0.0
        for i in range(iterations):
            total += float((base * 1.0001 + i)[3])
        times.append(time.perf_counter() - t0)
    return round(statistics.median(times) * 1e3, 1)
