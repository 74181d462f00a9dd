"""Benchmark: one pipeline for every input (issue 19). A VGA depth camera's whole cloud — the
table and three objects, about 300,000 points in the world frame — planned as a controller
sends it (`viewpoint`, `up`, the defaults), against the chosen object's own points (cut out
with the renderer's mask) planned the same way, in the same run, round-robin.

    python bench/scene.py            # prints a table; --json PATH also writes the figures

Target (issue 19): the scene cloud's plan <= 1.5x the object's own cloud's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _timing import interleaved, report  # noqa: E402, I001  (one thread, before numpy)
import numpy as np  # noqa: E402

from boxgrasp import plan  # noqa: E402
from boxgrasp.stereo import points_from_depth  # noqa: E402
from boxgrasp.teacher.render import TABLE_CAMERA, Scene  # noqa: E402

#: The scene: a cup in front, a bottle and a carton beside it (household validation objects).
OBJECTS = (("household/orange_cup", (0.0, 0.0)), ("household/shampoo", (0.1, -0.16)),
           ("household/lipton_tea", (-0.12, 0.12)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    world = Scene(seed=3)
    bodies = [world.add_object(name, where, yaw=0.4) for name, where in OBJECTS]
    world.settle()
    depth = world.depth_image(TABLE_CAMERA)
    _, _, mask = world.render(TABLE_CAMERA)
    world.close()
    c = TABLE_CAMERA.calibration()
    cloud = points_from_depth(depth, c["fx"], c["fy"], c["cx"], c["cy"], depth_scale=0.001,
                              camera_to_world=TABLE_CAMERA.camera_to_world())
    # The cup, in both: the scene cloud's plan picks the object nearest its centre.
    own = cloud.points[mask.ravel()[cloud.pixels] == bodies[0]]
    options = {"viewpoint": list(TABLE_CAMERA.eye), "up": [0, 0, 1]}
    nearest = {"segmentation": {"object": "nearest", "object_point": own.mean(axis=0).tolist()}}
    plan(cloud.points, **options, **nearest)  # warm: the compiled loops load on first use
    scene_plan = plan(cloud.points, **options, **nearest)
    times = interleaved({
        "scene_cloud": lambda: plan(cloud.points, **options, **nearest),
        "object_cloud": lambda: plan(own, **options),
    }, repeats=args.repeats)
    rows = {
        "scene_points": len(cloud.points),
        "object_points": len(own),
        "objects_found": scene_plan.scene["objects"],
        "scene_cloud_ms": float(np.median(times["scene_cloud"])),
        "object_cloud_ms": float(np.median(times["object_cloud"])),
        "scene_over_object": float(np.median(times["scene_cloud"] / times["object_cloud"])),
        "scene_step_ms": scene_plan.timings["scene"],
        "object_found_points": scene_plan.points["object"],
    }
    report(rows, "scene cloud <= 1.5x the object's own cloud", args.json)


if __name__ == "__main__":
    main()
