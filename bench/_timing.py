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


def interleaved(calls: dict, repeats: int = 15) -> dict[str, np.ndarray]:
    """Times (ms) of each call, measured round-robin — one of each per round — so that the
    machine's noise hits every call and its baseline alike."""
    for call in calls.values():
        call()
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            times[name].append((time.perf_counter() - start) * 1e3)
    return {name: np.array(t) for name, t in times.items()}


def report(rows: dict, targets: str, path=None) -> None:
    """Print ``name: value`` rows and the targets; write them as JSON to ``path`` if given."""
    import json

    for name, value in rows.items():
        print(f"{name:>26}: {value:8.2f}")
    print(f"targets: {targets}")
    if path:
        path.write_text(json.dumps(rows, indent=2) + "\n")
