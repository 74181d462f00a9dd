"""Grasps, not speed: does the object narrow towards the palm where the pads close? The study
behind ``flare_last`` (``bench/results/household.md``, "Pads on a flank that narrows towards
the palm").

    python bench/pad_profile.py generated-1,generated-2 5 /tmp/profile.jsonl
    python bench/pad_profile.py --summary /tmp/profile.jsonl

Each scene (the simulated-hand client's, ``drop(name, seed)``, the table camera's depth
image) is planned with the defaults but ``flare_last`` (the model's order, as the study saw
it), and each of its three first pre-grasps is executed from the same state and measured by
:func:`boxgrasp.ranking.pad_flare`: the object's points between the open pads binned every
4 mm along the fingers, each bin's width along the closing direction; the pads close on the
widest bins (within 2 mm of the widest: the contact's ``length`` along the fingers), and
``flare`` is how fast the width falls from there towards the palm, over up to 12 mm of bins
that hold points (metres of width per metre). A pad that closes on a short ridge with the
object narrowing behind it (a bottle's body under its shoulder, a ball above its equator)
pushes the object out past the fingertips. One JSON line per execution; ``--summary`` prints
how often flagged executions held, for a few thresholds, and what ordering the flagged ones
last among the three would have changed.
"""

from __future__ import annotations

import collections
import json
import sys
from multiprocessing import Pool
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent.parent))

#: The thresholds the summary tries: (flare, the contact's longest length in m).
FLAGS = ((1.5, 0.004), (2.0, 0.004), (2.0, 0.008), (3.0, 0.004), (3.0, 0.008))


def measure(grasps, points: np.ndarray, hand) -> tuple[np.ndarray, np.ndarray]:
    """``(flare, contact)`` of pre-grasps ``grasps``: :func:`boxgrasp.ranking.pad_flare`,
    the measure ``flare_last`` ranks by."""
    from types import SimpleNamespace

    from scipy.spatial.transform import Rotation

    from boxgrasp.ranking import pad_flare

    hands = SimpleNamespace(
        rotation=Rotation.from_quat([g.quaternion for g in grasps]).as_matrix(),
        position=np.array([g.position for g in grasps]),
        opening=np.array([g.opening for g in grasps]))
    return pad_flare(hands, np.arange(len(grasps)), points, hand)


def scene(job: tuple[str, int]) -> list[dict]:
    from boxgrasp.plan import prepare
    from boxgrasp.teacher.hands import HANDS, execute_each
    from boxgrasp.teacher.render import TABLE_CAMERA, TABLE_RANGE, drop

    name, seed = job
    world, body = drop(name, seed)
    try:
        prepared = prepare(depth=world.depth_image(TABLE_CAMERA), up=[0, 0, 1],
                           calibration=TABLE_CAMERA.world_calibration(), stereo=TABLE_RANGE,
                           task="pick", max_results=3)[0]
        plan = prepared.select(flare_last=False)  # the model's order, as the study saw it
        flares, contacts = (measure(plan.pregrasps, prepared.points, prepared.request.hand)
                            if plan.pregrasps else ([], []))
        outcomes = execute_each(HANDS["panda"](world.client), body, plan.pregrasps)
        rows = []
        for rank, (grasp, value, length, outcome) in enumerate(zip(
                plan.pregrasps, flares, contacts, outcomes, strict=True)):
            rows.append({"name": name, "seed": seed, "rank": rank, "preshape": grasp.preshape,
                         "taper": grasp.scores.taper, "flare": float(value),
                         "length": float(length),
                         "code": outcome.code, "ok": outcome.success})
        return rows
    finally:
        world.close()


def summary(path: str) -> None:
    rows = [json.loads(line) for line in open(path)]
    print(f"{len(rows)} executions, {np.mean([r['ok'] for r in rows]):.3f} held")
    scenes = collections.defaultdict(list)
    for r in rows:
        scenes[r["name"], r["seed"]].append(r)
    for limit, longest in FLAGS:
        flagged = [r for r in rows if r["flare"] > limit and r["length"] <= longest]
        rest = [r for r in rows if not (r["flare"] > limit and r["length"] <= longest)]
        before = after = 0
        for group in scenes.values():
            group.sort(key=lambda r: r["rank"])
            late = [r["flare"] > limit and r["length"] <= longest for r in group]
            before += group[0]["ok"]
            after += ([r for r, f in zip(group, late, strict=True) if not f]
                      + [r for r, f in zip(group, late, strict=True) if f])[0]["ok"]
        print(f"flare > {limit}, contact <= {1000 * longest:.0f} mm: {len(flagged)} flagged, "
              f"{np.mean([r['ok'] for r in flagged]) if flagged else float('nan'):.2f} held "
              f"(the rest {np.mean([r['ok'] for r in rest]):.3f}); first tries of "
              f"{len(scenes)} scenes with the flagged last among three: {before} -> {after}")


def main() -> None:
    from boxgrasp.teacher.objects import resolve

    if sys.argv[1] == "--summary":
        summary(sys.argv[2])
        return
    jobs = [(o, s) for o in resolve(sys.argv[1]) for s in range(int(sys.argv[2]))]
    with Pool(2) as pool, open(sys.argv[3], "w") as out:
        for rows in pool.imap_unordered(scene, jobs):
            for r in rows:
                out.write(json.dumps(r) + "\n")


if __name__ == "__main__":
    main()
