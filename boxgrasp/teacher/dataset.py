"""Teacher data: the planner's hypotheses on simulated scenes, executed with the simulated hand.

For each scene (an object of the catalogue dropped at a seeded random pose on the table), a
depth image from an oblique camera goes through :func:`boxgrasp.plan.plan_images` with every
filter on and no limit on the results; every surviving hypothesis is executed from the same
saved physics state, and its 228 features are stored with the labels: ``eps``, ``vol`` (from
the contacts after closing), ``force_closure`` (eps > 0) and ``success`` (lifted, held,
shaken). One ``.npz`` per scene, so a run resumes where it stopped; ``generate`` spreads the
scenes over processes and prints a summary.

    python -m boxgrasp.teacher.dataset --seeds 0-4 --out data/teacher   # the whole catalogue
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

import numpy as np

from boxgrasp.teacher.render import PRIMITIVES, TABLE_CAMERA, TABLE_RANGE

LABELS = ("eps", "vol", "force_closure", "success")


def catalogue(random_objects: int = 30) -> list[str]:
    """The default objects: the primitives, the first ``random_objects`` random_urdfs (those
    ending in 0 are the validation split), the duck and the mug."""
    randoms = [f"random/{i:03d}" for i in range(1, random_objects + 1)]
    return [*PRIMITIVES, *randoms, "duck", "mug"]


def is_validation(name: str) -> bool:
    """random_urdfs objects whose number ends in 0 are never trained on."""
    return name.startswith("random/") and name.endswith("0")


def scene_file(out: Path, name: str, seed: int) -> Path:
    return out / f"{name.replace('/', '_')}-{seed:04d}.npz"


def label_scene(name: str, seed: int) -> dict[str, np.ndarray]:
    """Features ``(H, 228)`` and labels ``(H,)`` of every surviving hypothesis of one scene."""
    from boxgrasp.errors import InputError
    from boxgrasp.plan import plan_images
    from boxgrasp.teacher.hands import PandaHand, execute
    from boxgrasp.teacher.render import drop

    scene, body = drop(name, seed)
    try:
        _, depth, _ = scene.render(TABLE_CAMERA)
        empty = {"features": np.zeros((0, 228)), **{k: np.zeros(0) for k in LABELS}}
        try:
            plan = plan_images(depth=depth, calibration=TABLE_CAMERA.world_calibration(),
                               up=[0, 0, 1], stereo=TABLE_RANGE, max_results=1000)
        except InputError:
            return empty
        if not plan.pregrasps:
            return empty
        hand = PandaHand(scene.client)
        state = scene.p.saveState(physicsClientId=scene.client)
        rows = {k: [] for k in LABELS}
        for grasp in plan.pregrasps:
            scene.p.restoreState(state, physicsClientId=scene.client)
            outcome = execute(hand, body, grasp)
            rows["eps"].append(outcome.quality.eps)
            rows["vol"].append(outcome.quality.vol)
            rows["force_closure"].append(float(outcome.quality.force_closure))
            rows["success"].append(float(outcome.success))
        return {"features": plan._features, **{k: np.asarray(v) for k, v in rows.items()}}
    finally:
        scene.close()


def _work(job: tuple[str, int, str]) -> tuple[str, int, int]:
    name, seed, out = job
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    data = label_scene(name, seed)
    path = scene_file(Path(out), name, seed)
    np.savez_compressed(path.with_suffix(".tmp.npz"), **data)
    os.replace(path.with_suffix(".tmp.npz"), path)  # a file is whole or absent
    return name, seed, len(data["success"])


def generate(objects: list[str], seeds: list[int], out: Path, workers: int = 1) -> dict:
    """Label every (object, seed) scene not yet in ``out``; returns the summary."""
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(n, s, str(out)) for n in objects for s in seeds
            if not scene_file(out, n, s).exists()]
    start, done = time.perf_counter(), 0
    grasps = 0
    if workers > 1 and len(jobs) > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            results = pool.imap_unordered(_work, jobs)
            for _, _, count in results:
                done += 1
                grasps += count
                print(f"\r{done}/{len(jobs)} scenes, {grasps} grasps", end="", file=sys.stderr)
    else:
        for job in jobs:
            grasps += _work(job)[2]
            done += 1
            print(f"\r{done}/{len(jobs)} scenes, {grasps} grasps", end="", file=sys.stderr)
    print(file=sys.stderr)
    elapsed = time.perf_counter() - start
    data = load(out)
    summary = {"scenes": len(list(out.glob("*.npz"))), "new_scenes": len(jobs),
               "grasps": int(len(data["success"])),
               "success_rate": float(data["success"].mean()) if len(data["success"]) else 0.0,
               "force_closure_rate": float(data["force_closure"].mean())
               if len(data["success"]) else 0.0,
               "grasps_per_s": grasps / elapsed if elapsed > 0 else 0.0}
    return summary


def load(out: Path, *, validation: bool | None = None) -> dict[str, np.ndarray]:
    """All scenes of ``out`` concatenated (``validation``: only, or none of, the held-out)."""
    parts = []
    for index, path in enumerate(sorted(out.glob("*.npz"))):
        if path.name.endswith(".tmp.npz"):
            continue
        name = path.stem.rsplit("-", 1)[0].replace("_", "/")
        if validation is not None and is_validation(name) != validation:
            continue
        with np.load(path) as data:
            part = {k: data[k] for k in ("features", *LABELS)}
        part["scene"] = np.full(len(part["success"]), index)
        parts.append(part)
    if not parts:
        return {"features": np.zeros((0, 228)), "scene": np.zeros(0, int),
                **{k: np.zeros(0) for k in LABELS}}
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _seeds(text: str) -> list[int]:
    if "-" in text:
        low, high = text.split("-")
        return list(range(int(low), int(high) + 1))
    return [int(s) for s in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", default="all",
                        help="comma-separated names, or 'all' (see catalogue())")
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--out", type=Path, default=Path("data/teacher"))
    parser.add_argument("--workers", type=int, default=max(1, os.cpu_count() or 1))
    args = parser.parse_args(argv)
    objects = catalogue() if args.objects == "all" else args.objects.split(",")
    summary = generate(objects, _seeds(args.seeds), args.out, args.workers)
    for key, value in summary.items():
        print(f"{key:>20}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
