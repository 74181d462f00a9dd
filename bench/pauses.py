"""Benchmark: the garbage collector's pauses in a long run of plans, as a worker makes them.

    python bench/pauses.py [--rounds 20] [--runs 2] [--json PATH]

A service's worker plans one request after another for hours. Every plan leaves some objects
to the collector's older generations, and every so often CPython runs a full collection,
which walks every object the process holds: the modules, the model's weights, the compiled
loops, some 130k objects. The service's workers freeze what they loaded once they are warm
(``gc.freeze()`` in ``service/pool.py``), so that a full collection walks only what came
after. Here, in one run, child processes plan the 18 household views of ``bench/views.py``
``--rounds`` times each, in turn with the collector as it comes (``default``) and frozen
after the same warm-up (``frozen``), ``--runs`` times each, alternating: per mode, the
collector's time per plan (measured by ``gc.callbacks``), the full collections and the
longest of them, and the plans' median, P99 and longest time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent
#: One BLAS thread, as in the service's workers.
ONE_THREAD = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")


def child(mode: str, rounds: int) -> dict:
    """One process's run of plans (``mode``: ``default`` or ``frozen``)."""
    sys.path.insert(0, str(HERE))
    sys.path.insert(0, str(HERE.parent))
    import gc
    import time

    import numpy as np
    from views import views

    from boxgrasp import compiled, plan
    from boxgrasp.teacher.objects import written_splits

    names = written_splits()["training"][::2][:18]
    clouds, camera = views(names)
    clouds = {n: c for n, c in clouds.items() if len(c) >= 4}
    compiled.warm()
    for cloud in clouds.values():  # the warm-up: every view once
        plan(cloud, viewpoint=camera, up=[0, 0, 1])
    if mode == "frozen":
        gc.collect()
        gc.freeze()
    pauses: list[tuple[int, float]] = []
    started = [0.0]

    def timed(phase, info):
        if phase == "start":
            started[0] = time.perf_counter()
        else:
            pauses.append((info["generation"], (time.perf_counter() - started[0]) * 1e3))

    gc.callbacks.append(timed)
    times = []
    for _ in range(rounds):
        for cloud in clouds.values():
            start = time.perf_counter()
            plan(cloud, viewpoint=camera, up=[0, 0, 1])
            times.append((time.perf_counter() - start) * 1e3)
    gc.callbacks.remove(timed)
    full = [ms for generation, ms in pauses if generation == 2]
    return {"mode": mode, "plans": len(times), "tracked": len(gc.get_objects()),
            "gc_ms_per_plan": sum(ms for _, ms in pauses) / len(times),
            "full_collections": len(full), "longest_full_ms": max(full, default=0.0),
            "p50_ms": float(np.percentile(times, 50)), "p99_ms": float(np.percentile(times, 99)),
            "max_ms": max(times)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--child", choices=("default", "frozen"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.rounds)))
        return
    runs = []
    for _ in range(args.runs):
        for mode in ("default", "frozen"):
            out = subprocess.run([sys.executable, __file__, "--child", mode,
                                  "--rounds", str(args.rounds)], check=True,
                                 capture_output=True, text=True, env=ONE_THREAD).stdout
            runs.append(json.loads(out.strip().splitlines()[-1]))
    print(f"{'mode':<8} {'plans':>5} {'gc ms/plan':>10} {'full':>4} {'longest full':>12} "
          f"{'p50 ms':>7} {'p99 ms':>7} {'max ms':>7}")
    for r in runs:
        print(f"{r['mode']:<8} {r['plans']:>5} {r['gc_ms_per_plan']:>10.3f} "
              f"{r['full_collections']:>4} {r['longest_full_ms']:>12.1f} {r['p50_ms']:>7.2f} "
              f"{r['p99_ms']:>7.2f} {r['max_ms']:>7.1f}")
    summary = {}
    for mode in ("default", "frozen"):
        mine = [r for r in runs if r["mode"] == mode]
        summary[mode] = {key: sum(r[key] for r in mine) / len(mine)
                         for key in ("gc_ms_per_plan", "longest_full_ms", "p99_ms", "max_ms")}
    d, f = summary["default"], summary["frozen"]
    print(f"frozen against default, the mean of {args.runs} runs each: the collector "
          f"{f['gc_ms_per_plan']:.3f} against {d['gc_ms_per_plan']:.3f} ms a plan, its longest "
          f"full collection {f['longest_full_ms']:.1f} against {d['longest_full_ms']:.1f} ms, "
          f"P99 {f['p99_ms']:.1f} against {d['p99_ms']:.1f} ms")
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "runs": runs}, indent=2) + "\n")


if __name__ == "__main__":
    main()
