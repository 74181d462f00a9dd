"""Benchmark: decompose() on single-view clouds of pybullet_data's duck, 10k to 1M points.

    python bench/decompose.py       # prints a table; --json PATH also writes the figures

The root mvbb() of the same cloud is timed in the same run as the reference, so the growth with
N and the cost of the splitting itself are visible. Target (issue 2): the ~86k-point duck
(the paper's real duck had 86,310 points and took 22 s) in <= 50 ms on one core.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_ms  # noqa: E402, I001  (one BLAS thread: before numpy)
from boxgrasp import mvbb  # noqa: E402
from boxgrasp.decompose import decompose  # noqa: E402
from boxgrasp.teacher.clouds import view_cloud  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    rows = []
    print(f"{'points':>9} {'mvbb ms':>8} {'decompose ms':>13} {'per 1k pts':>10} "
          f"{'boxes':>5} {'tries':>5}")
    for count in (10_000, 86_000, 100_000, 1_000_000):
        points = view_cloud("paper_duck", count, seed=1)
        repeats = 5 if count >= 1_000_000 else 15
        root = median_ms(lambda p=points: mvbb(p), repeats=repeats)
        whole = median_ms(lambda p=points: decompose(p), repeats=repeats)
        result = decompose(points)
        rows.append({"points": len(points), "mvbb_ms": root, "decompose_ms": whole,
                     "boxes": len(result.boxes), "tries": result.tries})
        print(f"{len(points):>9} {root:>8.2f} {whole:>13.2f} {whole / len(points) * 1e3:>10.3f} "
              f"{len(result.boxes):>5} {result.tries:>5}")
    print("target: the 86k-point duck <= 50 ms")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
