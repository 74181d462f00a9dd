"""Benchmark: a 640x480 stereo pair rendered in pybullet → object cloud, and → full plan, next
to the decomposition of the same object cloud in the same run.

    python bench/stereo.py          # prints a table; --json PATH also writes the figures

Targets (issue 6): pair → object cloud <= 60 ms; stereo → full plan <= 150 ms.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_ms, report  # noqa: E402, I001  (one BLAS thread: before numpy)
import numpy as np  # noqa: E402

from boxgrasp.decompose import decompose  # noqa: E402
from boxgrasp.plan import plan_images  # noqa: E402
from boxgrasp.segment import segment  # noqa: E402
from boxgrasp.stereo import (  # noqa: E402
    disparity,
    matcher_parameters,
    points_from_disparity,
    trim_edges,
)
from boxgrasp.teacher.render import Scene, StereoCamera  # noqa: E402

CAMERA = StereoCamera(eye=(0.38, -0.3, 0.37))
RANGE = {"near": 0.3, "far": 1.5}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    world = Scene(seed=1)
    world.add_mesh("paper_duck", (0.0, 0.0), yaw=0.5)
    world.settle()
    left, right, _, _ = world.stereo(CAMERA)
    world.close()
    c = CAMERA.calibration()
    pose = CAMERA.camera_to_world()
    parameters = matcher_parameters(640, c["fx"], c["baseline"], **RANGE)

    def object_cloud() -> np.ndarray:
        disp = trim_edges(disparity(left, right, parameters))  # as plan_images does
        cloud = points_from_disparity(disp, c["fx"], c["fy"], c["cx"], c["cy"], c["baseline"],
                                      camera_to_world=pose, **RANGE)
        threshold = np.maximum(0.004, 3 * cloud.depth_sigma(c["fx"], c["baseline"]))
        found = segment(cloud.points, up=[0, 0, 1], plane_threshold=threshold)
        return cloud.points[found.objects[0]]

    points = object_cloud()
    raw = disparity(left, right, parameters)
    calibration = {**c, "camera_to_world": pose.tolist()}
    rows = {
        "disparity_ms": median_ms(lambda: disparity(left, right, parameters)),
        "trim_edges_ms": median_ms(lambda: trim_edges(raw)),
        "pair_to_object_cloud_ms": median_ms(object_cloud),
        "decompose_object_ms": median_ms(lambda: decompose(points)),
        "pair_to_plan_ms": median_ms(lambda: plan_images(
            left=left, right=right, calibration=calibration, up=[0, 0, 1], task="show",
            stereo=RANGE)),
        "object_points": len(points),
    }
    report(rows, "pair -> object cloud <= 60 ms, stereo -> full plan <= 150 ms", args.json)


if __name__ == "__main__":
    main()
