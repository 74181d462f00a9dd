"""Benchmark: plan() of this tree against another commit's, interleaved in one process.

    python bench/against.py REF [--repeats 9] [--json PATH]

This machine's speed drifts by 10–30 % within minutes, so two runs of ``bench/views.py``
cannot show a change of a few per cent. Here the other commit's ``boxgrasp`` package is
exported (``git archive``) into a temporary folder under another name, and both plan the
18 household views of ``bench/views.py`` round by round, each round with a convex hull of
the same points: for every view the median of the paired ratios new / old, and both
trees' ratios to the hull, as ``views.py`` prints them.
"""

from __future__ import annotations

import argparse
import importlib
import io
import json
import re
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).parent.parent
sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(ROOT))
from _timing import interleaved  # noqa: E402, I001  (one BLAS thread: before numpy)

import numpy as np  # noqa: E402
from scipy.spatial import ConvexHull  # noqa: E402

OLD = "boxgrasp_against"


def export(ref: str, folder: Path):
    """The ``boxgrasp`` package of commit ``ref``, importable as :data:`OLD` from ``folder``."""
    archive = subprocess.run(["git", "archive", ref, "boxgrasp"], cwd=ROOT, check=True,
                             capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(folder, filter="data")
    package = folder / OLD
    (folder / "boxgrasp").rename(package)
    for path in package.rglob("*.py"):
        text = path.read_text()
        text = re.sub(r"\bboxgrasp(?=[.\s])", OLD, text)
        path.write_text(text)
    sys.path.insert(0, str(folder))
    return importlib.import_module(OLD)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("ref", help="the commit to compare with (e.g. HEAD~3)")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    from views import views

    from boxgrasp import plan
    from boxgrasp.teacher.objects import written_splits

    names = written_splits()["training"][::2][:18]
    clouds, camera = views(names)
    options = {"viewpoint": camera, "up": [0, 0, 1]}
    with tempfile.TemporaryDirectory() as folder:
        old = export(args.ref, Path(folder)).plan
        print(f"{'object':<30} {'old ms':>7} {'new ms':>7} {'new/old':>7} {'old/hull':>8} "
              f"{'new/hull':>8}")
        rows = []
        for name, points in clouds.items():
            calls = {"hull": lambda p=points: ConvexHull(p),
                     "old": lambda p=points: old(p, **options),
                     "new": lambda p=points: plan(p, **options)}
            times = interleaved(calls, repeats=args.repeats)
            row = {"object": name, "old_ms": float(np.median(times["old"])),
                   "new_ms": float(np.median(times["new"])),
                   "new_over_old": float(np.median(times["new"] / times["old"])),
                   "old_over_hull": float(np.median(times["old"] / times["hull"])),
                   "new_over_hull": float(np.median(times["new"] / times["hull"]))}
            rows.append(row)
            print(f"{name:<30} {row['old_ms']:>7.1f} {row['new_ms']:>7.1f} "
                  f"{row['new_over_old']:>7.2f} {row['old_over_hull']:>8.1f} "
                  f"{row['new_over_hull']:>8.1f}")
    summary = {"ref": args.ref,
               "total_new_over_old": sum(r["new_ms"] for r in rows) / sum(r["old_ms"]
                                                                          for r in rows),
               "median_new_over_old": float(np.median([r["new_over_old"] for r in rows]))}
    for tree in ("old", "new"):
        ratios = [r[f"{tree}_over_hull"] for r in rows]
        summary[f"{tree}_hull_median"] = float(np.median(ratios))
        summary[f"{tree}_hull_worst"] = float(max(ratios))
    print(f"{len(rows)} views against {args.ref}: the sum of the medians "
          f"{summary['total_new_over_old']:.2f}x, per view a median "
          f"{summary['median_new_over_old']:.2f}x; plan / hull median "
          f"{summary['old_hull_median']:.1f}x -> {summary['new_hull_median']:.1f}x, worst "
          f"{summary['old_hull_worst']:.1f}x -> {summary['new_hull_worst']:.1f}x")
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
