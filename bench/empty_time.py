"""Benchmark: the time of plans that are empty (or were, at commit ``REF``), against ``REF``.

    python bench/empty_time.py REF [--scenes household/book_1:0 random/070:0] [--repeats 9]

The fallbacks of ``plan.select`` (edge-on faces, a wider or moved hand, a shallower grip, a
narrower edge band) are only tried when a plan would be empty, so they cost only those plans.
Each scene is the simulated-hand client's table camera depth image (``drop(name, seed, 0)``);
both trees plan it as ``bench/paired.py`` does, interleaved round by round in one process
(``_timing.interleaved``), and the median times and the median paired ratio are printed with
each tree's number of pre-grasps.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parent.parent))
from _timing import interleaved  # noqa: E402, I001  (one BLAS thread: before numpy)

import numpy as np  # noqa: E402

from against import OLD, export  # noqa: E402
from paired import plan_view  # noqa: E402

SCENES = ("household/book_1:0", "household/pudding_box:0", "random/070:0")


def _call(prepare, depth):
    """A call planning the scene with one tree's ``prepare``: its number of pre-grasps."""
    def plan() -> int:
        try:
            return len(plan_view(prepare, depth).pregrasps)
        except ValueError:  # an InputError of either tree: an empty plan
            return 0
    return plan


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ref")
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), help="name:seed")
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    from boxgrasp.plan import prepare
    from boxgrasp.teacher.render import TABLE_CAMERA, drop

    with tempfile.TemporaryDirectory() as folder:
        export(args.ref, Path(folder))
        trees = {args.ref: importlib.import_module(f"{OLD}.plan").prepare, "this": prepare}
        for spec in args.scenes:
            name, seed = spec.rsplit(":", 1)
            scene, _ = drop(name, int(seed), 0)
            depth = scene.depth_image(TABLE_CAMERA)

            calls = {label: _call(tree, depth) for label, tree in trees.items()}
            counts = {label: call() for label, call in calls.items()}
            times = interleaved(calls, repeats=args.repeats)
            old, new = times[args.ref], times["this"]
            print(f"{spec:28s} {args.ref} {np.median(old):6.0f} ms ({counts[args.ref]} pre-grasps)"
                  f"  this {np.median(new):6.0f} ms ({counts['this']})"
                  f"  ratio {np.median(new / old):.2f}x", flush=True)
            scene.close()


if __name__ == "__main__":
    main()
