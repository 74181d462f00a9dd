"""Grasps, not speed: does the object narrow towards the palm where the pads close? A study
for a ranking rule not yet made (``bench/results/household.md``, "Pads on a flank that narrows
towards the palm").

    python bench/pad_profile.py generated-1,generated-2 5 /tmp/profile.jsonl
    python bench/pad_profile.py --summary /tmp/profile.jsonl

Each scene (the simulated-hand client's, ``drop(name, seed)``, the table camera's depth
image) is planned with the defaults, and each of its three first pre-grasps is executed from
the same state. For each, the object's points between the open pads (within 0.625 of the pad
width across, the opening along the closing direction, from 4 mm beyond the fingertips back a
finger length) are binned every 4 mm along the fingers, and each bin's width along the
closing direction taken. The pads close on the widest bins (within 2 mm of the widest): the
contact's ``length`` along the fingers; ``flare`` is how fast the width falls from there
towards the palm, over up to 12 mm of bins that hold points (metres of width per metre). A
pad that closes on a short ridge with the object narrowing behind it (a bottle's body under
its shoulder, a ball above its equator) pushes the object out past the fingertips. One JSON
line per execution; ``--summary`` prints how often flagged executions held, for a few
thresholds, and what ordering the flagged ones last among the three would have changed.
"""

from __future__ import annotations

import collections
import json
import sys
from multiprocessing import Pool
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent.parent))

#: Bin length (m) along the fingers.
BIN = 0.004
#: The thresholds the summary tries: (flare, the contact's longest length in m).
FLAGS = ((1.5, 0.004), (2.0, 0.004), (2.0, 0.008), (3.0, 0.004), (3.0, 0.008))


def widths(grasp, points: np.ndarray, finger: float = 0.05, pad: float = 0.02) -> np.ndarray:
    """The width along the closing direction of the points between the open pads, in bins
    of :data:`BIN` from 4 mm beyond the fingertips towards the palm (NaN: under 2 points)."""
    from scipy.spatial.transform import Rotation

    local = (points - np.asarray(grasp.position)) @ Rotation.from_quat(
        grasp.quaternion).as_matrix()
    local = local[(np.abs(local[:, 0]) <= 0.625 * pad)
                  & (np.abs(local[:, 1]) <= grasp.opening / 2)
                  & (local[:, 2] <= 0.004) & (local[:, 2] >= -finger)]
    bins = int(round((0.004 + finger) / BIN))
    k = np.clip(np.floor((0.004 - local[:, 2]) / BIN).astype(int), 0, bins - 1)
    high, low = np.full(bins, -np.inf), np.full(bins, np.inf)
    count = np.zeros(bins, int)
    np.maximum.at(high, k, local[:, 1])
    np.minimum.at(low, k, local[:, 1])
    np.add.at(count, k, 1)
    return np.where(count >= 2, high - low, np.nan)


def flare(width: np.ndarray) -> tuple[float, float]:
    """``(flare, length)`` of a width profile (see the module's text)."""
    if np.all(np.isnan(width)):
        return 0.0, 0.0
    top = np.nanmax(width)
    contact = np.flatnonzero(width >= top - 0.002)
    length = float((contact.max() - contact.min() + 1) * BIN)
    end = contact.max()
    beyond = [j for j in range(end + 1, min(end + 4, len(width))) if not np.isnan(width[j])]
    if not beyond:
        return 0.0, length
    return float((top - width[beyond[-1]]) / ((beyond[-1] - end) * BIN)), length


def scene(job: tuple[str, int]) -> list[dict]:
    from boxgrasp.plan import prepare
    from boxgrasp.teacher.hands import HANDS, execute
    from boxgrasp.teacher.render import TABLE_CAMERA, TABLE_RANGE, drop

    name, seed = job
    world, body = drop(name, seed)
    try:
        prepared = prepare(depth=world.depth_image(TABLE_CAMERA), up=[0, 0, 1],
                           calibration=TABLE_CAMERA.world_calibration(), stereo=TABLE_RANGE,
                           task="pick", max_results=3)[0]
        plan = prepared.select()
        hand = HANDS["panda"](world.client)
        state = world.p.saveState(physicsClientId=world.client)
        rows = []
        for rank, grasp in enumerate(plan.pregrasps):
            world.p.restoreState(state, physicsClientId=world.client)
            outcome = execute(hand, body, grasp)
            value, length = flare(widths(grasp, prepared.points))
            rows.append({"name": name, "seed": seed, "rank": rank, "preshape": grasp.preshape,
                         "taper": grasp.scores.taper, "flare": value, "length": length,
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
