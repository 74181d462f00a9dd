"""Benchmark: plan() on what a camera sees of real household objects, against a convex hull.

    python bench/views.py [--objects 18] [--repeats 9] [--json PATH]

The clouds a robot sends: one oblique depth camera (the simulated-hand client's, 0.55 m from
the object, depth noise on), the object's own points cut out by the renderer's segmentation,
at true size, for every other object of the household training split (seed 0; the views are
rendered with pybullet once and kept in ``data/bench/``). For each view, in one run and
interleaved round by round: in-process ``plan()`` with ``viewpoint``, ``up`` and the default
Panda hand, and ``scipy.spatial.ConvexHull`` of the same points, the reference a fixed cost
is measured against. Then ``plan()`` on single-view duck clouds of 2k to 1M points, for the
growth with N.

Targets (issue 17): plan() median <= 5x a convex hull of the same points, worst <= 15x; a 1M
cloud <= 1.2x per point a 100k one; a 2k cloud cheaper than a 20k one.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent))
from _timing import interleaved  # noqa: E402, I001  (one BLAS thread: before numpy)
import numpy as np  # noqa: E402
from scipy.spatial import ConvexHull  # noqa: E402

from boxgrasp import plan  # noqa: E402
from boxgrasp.teacher.clouds import view_cloud  # noqa: E402

CACHE = Path(__file__).parent.parent / "data" / "bench"


def views(names: list[str], seed: int = 0) -> tuple[dict[str, np.ndarray], list[float]]:
    """The object's own points of one depth view of each of ``names`` (world frame), and the
    camera's position; rendered once and cached."""
    from boxgrasp.teacher.render import TABLE_CAMERA

    key = hashlib.sha256(json.dumps([names, seed, TABLE_CAMERA.eye]).encode()).hexdigest()[:12]
    path = CACHE / f"views-{key}.npz"
    if not path.exists():
        from boxgrasp.teacher.render import drop
        from clients.sim import observe

        clouds = {}
        for name in names:
            scene, body = drop(name, seed)
            try:
                depth = scene.depth_image(TABLE_CAMERA)
                clouds[name] = observe(scene, depth, body, "object")["points"]
            finally:
                scene.close()
        CACHE.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **{n.replace("/", "__"): c for n, c in clouds.items()})
    with np.load(path) as saved:
        clouds = {n.replace("__", "/"): saved[n] for n in saved.files}
    return clouds, list(TABLE_CAMERA.eye)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", type=int, default=18, help="how many training objects")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    from boxgrasp.teacher.objects import written_splits

    names = written_splits()["training"][::2][: args.objects]
    clouds, camera = views(names)
    options = {"viewpoint": camera, "up": [0, 0, 1]}

    print(f"{'object':<28} {'points':>6} {'hull ms':>8} {'plan ms':>8} {'ratio':>6} "
          f"{'decomp ms':>9} {'boxes':>5}")
    rows = []
    for name, points in clouds.items():
        if len(points) < 4:
            continue
        times = interleaved({"hull": lambda p=points: ConvexHull(p),
                             "plan": lambda p=points: plan(p, **options)}, repeats=args.repeats)
        result = plan(points, **options)
        hull, whole = float(np.median(times["hull"])), float(np.median(times["plan"]))
        ratio = float(np.median(times["plan"] / times["hull"]))
        rows.append({"object": name, "points": len(points), "hull_ms": hull, "plan_ms": whole,
                     "ratio": ratio, "decompose_ms": result.timings.get("decompose"),
                     "boxes": len(result.boxes), "timings": result.timings})
        print(f"{name:<28} {len(points):>6} {hull:>8.2f} {whole:>8.2f} {ratio:>6.1f} "
              f"{result.timings.get('decompose', 0):>9.2f} {len(result.boxes):>5}")
    ratios = np.array([r["ratio"] for r in rows])
    summary = {"views": len(rows), "ratio_median": float(np.median(ratios)),
               "ratio_worst": float(ratios.max())}
    print(f"plan / hull over {len(rows)} views: median {summary['ratio_median']:.1f}x "
          f"(target <= 5x), worst {summary['ratio_worst']:.1f}x (target <= 15x)")

    growth = {}
    for count in (2_000, 20_000, 100_000, 1_000_000):
        cloud = view_cloud("paper_duck", count, seed=1)
        repeats = 3 if count >= 1_000_000 else args.repeats
        times = interleaved({"plan": lambda p=cloud: plan(p, viewpoint=[0.35, -0.25, 0.35],
                                                          up=[0, 0, 1])}, repeats=repeats)
        growth[count] = float(np.median(times["plan"]))
        print(f"duck {count:>9} points: plan {growth[count]:8.2f} ms "
              f"({growth[count] / count * 1e3:.3f} µs per point)")
    per_point = (growth[1_000_000] / 1_000_000) / (growth[100_000] / 100_000)
    summary |= {"growth_ms": growth, "per_point_1m_over_100k": per_point,
                "ms_2k_over_20k": growth[2_000] / growth[20_000]}
    print(f"1M / 100k per point: {per_point:.2f} (target <= 1.2); 2k / 20k: "
          f"{summary['ms_2k_over_20k']:.2f} (target < 1)")
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
