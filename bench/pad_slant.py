"""Grasps, not speed: do a parallel jaw's pre-grasps hold less where the object between the
pads is slanted across them? An exploratory study, kept as the record of one (household.md,
"Pads on a slanted flank: a study, no change").

    python bench/pad_slant.py "data/grab;sim-validation" 5 OUT.jsonl

For every scene of the groups (seeds 0 to N-1; groups split by ``;``) the tree's plan is made
as ``bench/paired.py`` makes it, and each of its first three pre-grasps is executed. Across
the pads of each, the object's points between the open fingers (the rendered object's own
points of the depth image; the bins of ``ranking.pad_taper``: 5 across the pad in 3 bands
along the fingers) give each flank's line across the pad, the largest and the smallest
offset along the closing direction: the taper is the difference of the two flanks' slopes,
the slant their mean. Also where each pad first touches the points as the fingers close, the
surface normal there, and the larger angle between a normal and the line joining the two
contacts (the antipodal angle). One JSON line per executed pre-grasp; then the share that
held, by slant and by antipodal angle, among those the taper rule keeps
(``scores.taper`` ≤ 1.5).
"""
import json
import multiprocessing as mp
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
from boxgrasp.ranking import TAPER_BANDS, TAPER_LIMIT  # noqa: E402


def antipodal(g, points: np.ndarray, pad: float, finger: float) -> dict:
    """Where each pad first touches the object's points as the fingers close, the surface
    normal there (PCA of the points within 8 mm), and the angle between each normal and the
    line joining the two contacts (the larger of the two), in degrees."""
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    axes = Rotation.from_quat(g.quaternion).as_matrix()
    local = (points - np.asarray(g.position)) @ axes
    x, y, z = local[:, 0], local[:, 1], local[:, 2]
    between = (np.abs(x) <= pad / 2) & (np.abs(y) <= g.opening / 2) & (z <= 0.1 * finger) \
        & (z >= -finger)
    if between.sum() < 6:
        return {"angle": 90.0, "contact_points": int(between.sum())}
    tree = cKDTree(local)
    contacts, normals = [], []
    for side in (1, -1):
        ys = side * y[between]
        first = np.flatnonzero(between)[ys >= ys.max() - 0.002]
        c = local[first].mean(axis=0)
        near = local[tree.query_ball_point(c, 0.008)]
        if len(near) < 5:
            return {"angle": 90.0, "contact_points": int(between.sum())}
        _, _, vt = np.linalg.svd(near - near.mean(axis=0), full_matrices=False)
        n = vt[2] * np.sign(vt[2][1] * side or 1)  # outward: towards the pad
        contacts.append(c)
        normals.append(n)
    line = contacts[0] - contacts[1]
    length = np.linalg.norm(line)
    if length < 1e-6:
        return {"angle": 90.0, "contact_points": int(between.sum())}
    line /= length
    a0 = np.degrees(np.arccos(np.clip(normals[0] @ line, -1, 1)))
    a1 = np.degrees(np.arccos(np.clip(-normals[1] @ line, -1, 1)))
    return {"angle": float(max(a0, a1)), "contact_points": int(between.sum())}


def measures(g, points: np.ndarray, pad: float, finger: float) -> dict:
    """The steepest band's taper, slant and flank slope of pre-grasp ``g`` (see above)."""
    from scipy.spatial.transform import Rotation

    axes = Rotation.from_quat(g.quaternion).as_matrix()  # x across, y closing, z approach
    local = (points - np.asarray(g.position)) @ axes
    across, closing, along = local[:, 0], local[:, 1], local[:, 2] / finger
    step = pad / 4
    column = np.floor(across / step + 2.5).astype(int)
    between = (column >= 0) & (column <= 4) & (np.abs(closing) <= g.opening / 2)
    bands = TAPER_BANDS
    best = {"taper": 0.0, "slant": 0.0, "flank": 0.0}
    for top, bottom in zip(bands[:-1], bands[1:], strict=True):
        band = between & (along <= top) & (along > bottom)
        offsets, highs, lows = [], [], []
        for k in range(5):
            here = closing[band & (column == k)]
            if len(here) >= 2:
                offsets.append((k - 2) * step)
                highs.append(here.max())
                lows.append(here.min())
        if len(offsets) >= 2:
            high = np.polyfit(offsets, highs, 1)[0]
            low = np.polyfit(offsets, lows, 1)[0]
            best["taper"] = max(best["taper"], abs(high - low))
            best["slant"] = max(best["slant"], abs(high + low) / 2)
            best["flank"] = max(best["flank"], abs(high), abs(low))
    return best


def job(args: tuple) -> list[dict]:
    """The first three pre-grasps of one scene, executed, with their measures."""
    name, seed = args
    from paired import plan_view

    from boxgrasp.plan import prepare
    from boxgrasp.schema import Hand
    from boxgrasp.stereo import points_from_depth
    from boxgrasp.teacher.hands import HANDS, execute
    from boxgrasp.teacher.render import TABLE_CAMERA, drop
    hand_spec = Hand()
    scene, body = drop(name, seed, 0)
    hand = HANDS["panda"](scene.client)
    out = []
    try:
        depth = scene.depth_image(TABLE_CAMERA)
        state = scene.p.saveState(physicsClientId=scene.client)
        try:
            result = plan_view(prepare, depth)
        except Exception:
            return out
        c = TABLE_CAMERA.calibration()
        cloud = points_from_depth(depth, c["fx"], c["fy"], c["cx"], c["cy"], depth_scale=0.001,
                                  camera_to_world=TABLE_CAMERA.camera_to_world())
        _, _, mask = scene.render(TABLE_CAMERA)
        pts = cloud.points[mask.ravel()[cloud.pixels] == body].astype(float)
        for g in result.pregrasps[:3]:
            scene.p.restoreState(state, physicsClientId=scene.client)
            code = execute(hand, body, g).code
            out.append({"object": name, "seed": seed, "rank": g.rank, "code": code,
                        "score_taper": g.scores.taper, "success": g.scores.success,
                        "fit": g.scores.fit, "fill": g.scores.fill, "view": g.scores.view,
                        "flare": g.scores.flare, "width": g.width, "opening": g.opening,
                        **measures(g, pts, hand_spec.finger_width, hand_spec.finger_length),
                        **antipodal(g, pts, hand_spec.finger_width, hand_spec.finger_length)})
    finally:
        scene.close()
    return out


def table(rows: list[dict]) -> None:
    """The share held by slant, among the pre-grasps the taper rule keeps."""
    held = np.array([r["code"] == "lifted" for r in rows])
    slant = np.array([r["slant"] for r in rows])
    kept = np.array([r["score_taper"] <= TAPER_LIMIT for r in rows])
    first = np.array([r["rank"] == 0 for r in rows])
    print(f"{len(rows)} pre-grasps of {len({(r['object'], r['seed']) for r in rows})} scenes")
    for low, high in ((0, 0.5), (0.5, 0.75), (0.75, 1.0), (1.0, np.inf)):
        m = kept & (slant > low) & (slant <= high) if low else kept & (slant <= high)
        if m.sum():
            print(f"slant ({low}, {high}]: {held[m].sum()} of {m.sum()} held "
                  f"({100 * held[m].mean():.1f} %); first-ranked {held[m & first].sum()} of "
                  f"{(m & first).sum()}")
    if not all("angle" in r for r in rows):
        return
    angle = np.array([r["angle"] for r in rows])
    for low, high in ((0, 30), (30, 45), (45, 89.9), (89.9, 180)):
        m = kept & (angle > low) & (angle <= high) if low else kept & (angle <= high)
        if m.sum():
            print(f"antipodal angle ({low}, {high}]°: {held[m].sum()} of {m.sum()} held "
                  f"({100 * held[m].mean():.1f} %)")


if __name__ == "__main__":
    from boxgrasp.teacher.objects import resolve

    sets, seeds, out = sys.argv[1].split(";"), int(sys.argv[2]), sys.argv[3]
    jobs = [(n, s) for group in sets for n in resolve(group) for s in range(seeds)]
    rows = []
    with mp.get_context("spawn").Pool(2) as pool, open(out, "w") as f:
        for found in pool.imap_unordered(job, jobs):
            for r in found:
                f.write(json.dumps(r) + "\n")
                rows.append(r)
    table(rows)
