"""Whether a scene has a grasp that holds, found without the planner: the measure of "no empty
plan where a grasp exists" (issue 14).

Two searches of one scene — the object dropped at its seed's pose, as in the simulated-hand
client's trials — each executing grasps with the simulated hand (lift 15 cm, hold, shake:
:func:`~boxgrasp.teacher.hands.execute`) until one holds:

* :func:`independent`: grasps sampled on the true geometry, not on what a camera saw —
  antipodal pairs of surface points (found by casting rays at the object and through it, the
  normals within 30° of opposite) approached from every side but below, and top-down grasps
  over a grid of the object's footprint at three depths and eight turns. Poses where the open
  hand already touches something are not executed. An object whose scenes this finds nothing
  in is **infeasible** for the hand.
* :func:`exhaustive`: every hypothesis of every box the planner makes of the scene, under the
  physical filters only (the teacher's labelling, :func:`~boxgrasp.teacher.dataset.label_scene`).

    python -m boxgrasp.teacher.search --run bench/results/household_validation.json \\
        --out bench/results/household_validation_feasibility.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from boxgrasp.teacher.dataset import SCENE_TIMEOUT, run_jobs

#: Antipodal: the two contact normals at least this far from opposite (degrees) are rejected.
ANTIPODAL_DEG = 30.0
#: How many grasps a search executes at most.
BUDGET = 300


@dataclass
class Found:
    """What a search of one scene found: ``feasible`` (a grasp held), how many grasps it
    executed and how many it had (after the collision screen), and the first that held."""

    name: str
    seed: int
    how: str
    feasible: bool
    executed: int
    candidates: int
    grasp: dict | None = field(default=None)


def _surface(p, body: int, client: int, count: int = 600, seed: int = 0):
    """Points ``(S, 3)`` on the body's surface and their outward normals, from rays cast at
    its centre from a sphere of directions around it."""
    low, high = (np.asarray(v) for v in p.getAABB(body, physicsClientId=client))
    centre, radius = (low + high) / 2, np.linalg.norm(high - low) / 2 + 0.05
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    # Aim each ray at a random point near the centre, so that concave parts are hit too.
    aims = centre + rng.uniform(-0.5, 0.5, (count, 3)) * (high - low)
    hits = p.rayTestBatch((aims + directions * radius).tolist(), aims.tolist(),
                          physicsClientId=client)
    on = [h for h in hits if h[0] == body]
    return (np.array([h[3] for h in on]).reshape(-1, 3),
            np.array([h[4] for h in on]).reshape(-1, 3))


def _frame(approach: np.ndarray, closing: np.ndarray) -> list[float]:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.stack([np.cross(closing, approach), closing, approach],
                                         axis=1)).as_quat().tolist()


def _grasp(position, approach, closing, opening, preshape="pincher") -> dict:
    position, approach = np.asarray(position, float), np.asarray(approach, float)
    return {"position": position.tolist(), "quaternion": _frame(approach, closing),
            "approach": approach.tolist(), "standoff": (position - 0.1 * approach).tolist(),
            "preshape": preshape, "opening": float(opening)}


def candidates(p, body: int, client: int, hand, seed: int = 0) -> tuple[list[dict], list[dict]]:
    """Antipodal and top-down grasps ``(antipodal, top_down)`` of ``body`` for ``hand``."""
    points, normals = _surface(p, body, client, seed=seed)
    widest = hand.max_opening - 0.004
    antipodal = []
    if len(points):
        # Through the object along the inward normal: the first hit coming back from the far
        # side is the opposite contact.
        far = points - normals * widest
        back = p.rayTestBatch(far.tolist(), (points - normals * 0.001).tolist(),
                              physicsClientId=client)
        cos = np.cos(np.radians(ANTIPODAL_DEG))
        for point, normal, hit in zip(points, normals, back, strict=True):
            if hit[0] != body:
                continue
            other, other_normal = np.asarray(hit[3]), np.asarray(hit[4])
            width = float(np.linalg.norm(point - other))
            if width < 0.003 or other_normal @ normal > -cos:
                continue
            closing = (point - other) / width
            middle = (point + other) / 2
            helper = np.eye(3)[int(np.argmin(np.abs(closing)))]
            u = np.cross(closing, helper)
            u /= np.linalg.norm(u)
            v = np.cross(closing, u)
            for angle in np.linspace(0, 2 * np.pi, 12, endpoint=False):
                approach = np.cos(angle) * u + np.sin(angle) * v
                if approach[2] > 0.3:  # from below the table
                    continue
                # Fingertips 1 cm past the contacts, the hand open 1 cm past them each side.
                antipodal.append(_grasp(middle + approach * 0.01, approach, closing,
                                        min(hand.max_opening, width + 0.02)))
    low, high = (np.asarray(v) for v in p.getAABB(body, physicsClientId=client))
    xs, ys = (np.arange(lo + 0.01, hi, 0.02) for lo, hi in zip(low[:2], high[:2], strict=True))
    columns = np.array([[x, y] for x in xs for y in ys]).reshape(-1, 2)
    tops = p.rayTestBatch([[x, y, high[2] + 0.05] for x, y in columns],
                          [[x, y, -0.01] for x, y in columns], physicsClientId=client)
    top_down = []
    down = np.array([0.0, 0.0, -1.0])
    for (x, y), hit in zip(columns, tops, strict=True):
        if hit[0] != body:
            continue
        for depth in (0.01, 0.025, 0.04):
            z = max(hit[3][2] - depth, 0.006)
            for turn in np.linspace(0, np.pi, 8, endpoint=False):
                closing = np.array([np.cos(turn), np.sin(turn), 0.0])
                top_down.append(_grasp([x, y, z], down, closing, hand.max_opening))
    return antipodal, top_down


def _clear(hand, grasp: dict) -> bool:
    """Whether the open hand touches nothing at the grasp's stand-off and at the grasp."""
    for where in ("standoff", "position"):
        hand.reset(grasp[where], grasp["quaternion"], grasp["preshape"], grasp["opening"])
        if hand.colliding():
            return False
    return True


def independent(name: str, seed: int, hand_kind: str = "panda", budget: int = BUDGET,
                search_seed: int = 0) -> Found:
    """The independent search of the scene of ``name`` at ``seed`` (see the module)."""
    from boxgrasp.teacher.hands import HANDS, execute
    from boxgrasp.teacher.render import drop

    scene, body = drop(name, seed)
    try:
        p, client = scene.p, scene.client
        hand = HANDS[hand_kind](client)
        state = p.saveState(physicsClientId=client)
        antipodal, top_down = candidates(p, body, client, hand, search_seed)
        rng = np.random.default_rng(search_seed)
        pools = [[antipodal[i] for i in rng.permutation(len(antipodal))],
                 [top_down[i] for i in rng.permutation(len(top_down))]]
        # Alternate between the two kinds until the budget is spent.
        order = [g for pair in zip(*pools, strict=False) for g in pair]
        longer = max(pools, key=len)
        order += longer[min(map(len, pools)):]
        executed = screened = 0
        for grasp in order:
            if executed >= budget:
                break
            p.restoreState(state, physicsClientId=client)
            if not _clear(hand, grasp):
                continue
            screened += 1
            p.restoreState(state, physicsClientId=client)
            executed += 1
            if execute(hand, body, grasp).success:
                return Found(name, seed, "independent", True, executed, len(order), grasp)
        return Found(name, seed, "independent", False, executed, len(order))
    finally:
        scene.close()


def exhaustive(name: str, seed: int, hand_kind: str = "panda") -> Found:
    """Every hypothesis of every box of the planner's decomposition, executed (see the
    module): feasible when one held."""
    from boxgrasp.teacher.dataset import label_scene

    rows = label_scene(name, seed, hand_kind)
    held = bool(rows["success"].any()) if len(rows["success"]) else False
    return Found(name, seed, "exhaustive", held, int(len(rows["success"])),
                 int(len(rows["success"])))


def _job(job: tuple[str, str, int, str]) -> dict:
    how, name, seed, hand_kind = job
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    found = independent(name, seed, hand_kind) if how == "independent" else exhaustive(
        name, seed, hand_kind)
    return asdict(found)


def failed_trials(run: dict, method: str = "boxgrasp") -> list[tuple[str, int]]:
    """``(object, seed)`` of every trial of ``method`` in a saved ``boxgrasp-sim eval`` run
    whose grasps did not hold (an empty plan included)."""
    return sorted({(t["object"], t["seed"]) for t in run["trials"]
                   if t["method"] == method and not t["success"]})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=Path, required=True, help="what boxgrasp-sim eval --json "
                        "wrote: its failed boxgrasp trials are searched")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--method", default="boxgrasp")
    parser.add_argument("--hand", default="panda")
    parser.add_argument("--workers", type=int, default=max(1, os.cpu_count() or 1))
    parser.add_argument("--timeout", type=float, default=SCENE_TIMEOUT,
                        help="seconds one search may take before its worker is stopped (it "
                             "is listed as unfinished: the scene counts as not searched)")
    args = parser.parse_args(argv)
    scenes = failed_trials(json.loads(args.run.read_text()), args.method)
    jobs = [(how, name, seed, args.hand) for name, seed in scenes
            for how in ("independent", "exhaustive")]
    done, left = run_jobs(jobs, _job, args.workers, args.timeout, "searches")
    results = [found for _, found in done]
    unfinished = [{"name": job[1], "seed": job[2], "how": job[0], "status": status, "why": why}
                  for job, status, why in left]
    results.sort(key=lambda f: (f["name"], f["seed"], f["how"]))
    args.out.write_text(json.dumps({"run": str(args.run), "searches": results,
                                    "unfinished": unfinished}, indent=1))
    for f in results:
        print(f"{f['name']:>34} seed {f['seed']} {f['how']:>12}: "
              f"{'a grasp holds' if f['feasible'] else 'nothing holds'} "
              f"({f['executed']} executed of {f['candidates']})")
    for f in unfinished:
        print(f"{f['name']:>34} seed {f['seed']} {f['how']:>12}: {f['status']} ({f['why']})")
    return 1 if unfinished else 0


if __name__ == "__main__":
    sys.exit(main())
