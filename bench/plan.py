"""Benchmark: grasp selection (hypotheses + filters + projection grids + ranking + answer) on 3
and 20 boxes, and the whole plan() on the 86k-point single-view duck next to its decomposition.

    python bench/plan.py            # prints a table; --json PATH also writes the figures

Targets (issue 3): selection for 3 boxes <= 2 ms and for 20 boxes <= 10 ms; plan() on the
86k-point duck <= 60 ms. The decomposition alone is timed in the same run as the reference.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _timing import interleaved, median_ms, report  # noqa: E402, I001  (one BLAS thread: before numpy)
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from boxgrasp import Box, plan  # noqa: E402
from boxgrasp.decompose import Decomposition, Part, decompose  # noqa: E402
from boxgrasp.plan import parse_request, select  # noqa: E402
from boxgrasp.teacher.clouds import view_cloud  # noqa: E402

CAMERA = [0.35, -0.25, 0.35]


def scattered_boxes(count: int, points_per_box: int = 2000, seed: int = 0):
    """``count`` boxes of 2–6 cm in a 40 cm cube, each with surface points."""
    rng = np.random.default_rng(seed)
    parts, clouds, start = [], [], 0
    for node in range(count):
        extents = rng.uniform(0.02, 0.06, 3)
        box = Box(rng.uniform(-0.2, 0.2, 3), Rotation.random(random_state=rng).as_matrix(),
                  extents)
        local = rng.uniform(-0.5, 0.5, (points_per_box, 3))
        axis = rng.integers(0, 3, points_per_box)
        local[np.arange(points_per_box), axis] = rng.choice([-0.5, 0.5], points_per_box)
        clouds.append(box.to_world(local * extents))
        parts.append(Part(node, box, np.arange(start, start + points_per_box)))
        start += points_per_box
    decomposition = Decomposition(tuple(parts), (), np.zeros(0, int), 0.93, 30)
    return np.concatenate(clouds), decomposition


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    request = parse_request(viewpoint=[0.6, 0.4, 0.6], up=[0, 0, 1])
    rows = {}
    for count in (3, 20):
        points, decomposition = scattered_boxes(count)
        rows[f"select_{count}_boxes_ms"] = median_ms(
            lambda p=points, d=decomposition: select(p, d, request), repeats=50)
    duck = view_cloud("paper_duck", 86_000, camera_position=CAMERA)
    times = interleaved({
        "decompose": lambda: decompose(duck),
        "plan": lambda: plan(duck, viewpoint=CAMERA, up=[0, 0, 1], task="show",
                             hand={"max_opening": 0.15}),
    }, repeats=15)
    rows["decompose_duck_ms"] = float(np.median(times["decompose"]))
    rows["plan_duck_ms"] = float(np.median(times["plan"]))
    rows["plan_minus_decompose_ms"] = float(np.median(times["plan"] - times["decompose"]))
    report(rows, "select 3 boxes <= 2 ms, 20 boxes <= 10 ms; plan on the duck <= 60 ms", args.json)


if __name__ == "__main__":
    main()
