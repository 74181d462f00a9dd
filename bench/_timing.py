"""Shared timing helper of the benchmarks: median of repeated runs, on one core."""

from __future__ import annotations

import os
import time

# One core, as the targets are stated: set before numpy loads its BLAS.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import numpy as np  # noqa: E402


def median_ms(function, *, repeats: int = 15, warmup: int = 2, budget_s: float = 20.0) -> float:
    """Median wall time of ``function()`` in milliseconds (at most ``budget_s`` of repeats)."""
    for _ in range(warmup):
        function()
    times = []
    deadline = time.perf_counter() + budget_s
    while len(times) < repeats and (not times or time.perf_counter() < deadline):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)
