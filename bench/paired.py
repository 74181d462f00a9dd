"""Grasps, not speed: the first pre-grasp of another commit's planner against this tree's, scene
by scene in one process, for a change that alters plans.

    python bench/paired.py REF --objects sim-validation --seeds 0 10 [--jobs 2] [--out F.jsonl]

Each scene is the simulated-hand client's (``drop(name, seed, 0)``, the table camera's depth
image); both trees plan the same image as the client asks (``up``, the task ``pick``, three
results), and each scene's first pre-grasp of each tree is executed (lift and shake), once per
distinct grasp. Commit ``REF``'s package is exported by ``git archive`` under another name
(``bench/against.py``). Prints, for each tree, the first tries that lifted and the empty plans,
the scenes that changed outcome, and per object where the trees differ; ``--out`` keeps one
JSON line per scene (an interrupted run resumes from it). A rule for adopting the change is
written down before the run (e.g. ``views.md``, "A compiled hull, PCA frame and scene").
"""

from __future__ import annotations

import argparse
import collections
import importlib
import json
import multiprocessing as mp
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))


def plan_view(prepare, depth):
    """One tree's plan (its ``prepare``) of the table camera's ``depth`` image, as the
    simulated-hand client asks for it; an empty plan may raise that tree's InputError."""
    from boxgrasp.teacher.render import TABLE_CAMERA, TABLE_RANGE

    return prepare(depth=depth, calibration=TABLE_CAMERA.world_calibration(), up=[0, 0, 1],
                   stereo=TABLE_RANGE, task="pick", max_results=3)[0].select()


def _scene(job: tuple[str, str, int]) -> dict:
    folder, name, seed = job
    import numpy as np
    from against import OLD

    from boxgrasp.plan import prepare
    from boxgrasp.teacher.hands import HANDS, execute
    from boxgrasp.teacher.render import TABLE_CAMERA, drop

    sys.path.insert(0, folder)
    trees = {"ref": importlib.import_module(f"{OLD}.plan").prepare, "this": prepare}
    scene, body = drop(name, seed, 0)
    hand = HANDS["panda"](scene.client)
    record: dict = {"object": name, "seed": seed}
    try:
        depth = scene.depth_image(TABLE_CAMERA)
        state = scene.p.saveState(physicsClientId=scene.client)
        done: dict = {}
        for label, plan in trees.items():
            try:
                result = plan_view(plan, depth)
            except Exception as error:  # an InputError: the service's 422, an empty plan
                record[label], record[f"{label}_error"] = "empty", str(error)[:200]
                continue
            if not result.pregrasps:
                record[label] = "empty"
                continue
            g = result.pregrasps[0]
            key = (tuple(np.round(g.position, 5)), tuple(np.round(g.quaternion, 5)),
                   g.preshape, round(g.opening, 5))
            if key not in done:
                scene.p.restoreState(state, physicsClientId=scene.client)
                done[key] = execute(hand, body, g).code
            record[label] = done[key]
        record["same_grasp"] = len(done) <= 1
    finally:
        scene.close()
    return record


def summary(records: list[dict]) -> str:
    lines = []
    for label in ("ref", "this"):
        lifted = sum(r[label] == "lifted" for r in records)
        empty = sum(r[label] == "empty" for r in records)
        lines.append(f"{label:>4}: first tries {lifted} of {len(records)}, empty plans {empty}")
    gained = sum(r["ref"] != "lifted" and r["this"] == "lifted" for r in records)
    lost = sum(r["ref"] == "lifted" and r["this"] != "lifted" for r in records)
    same = sum(r["same_grasp"] for r in records if "same_grasp" in r)
    lines.append(f"changed outcome: +{gained} -{lost}; the same first grasp in {same} scenes")
    per: dict[str, list[int]] = collections.defaultdict(lambda: [0, 0, 0])
    for r in records:
        row = per[r["object"]]
        row[0] += r["ref"] == "lifted"
        row[1] += r["this"] == "lifted"
        row[2] += 1
    lines += [f"  {name}: {a} -> {b} of {n}" for name, (a, b, n) in per.items() if a != b]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("ref", help="the commit to compare with (e.g. HEAD~3)")
    parser.add_argument("--objects", default="sim-validation",
                        help="a group, a household/<name> or random/<nnn> list, or a folder")
    parser.add_argument("--seeds", type=int, nargs=2, default=(0, 10), metavar=("FIRST", "END"))
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    from against import export

    from boxgrasp.teacher.objects import resolve

    records = []
    if args.out and args.out.exists():
        records = [json.loads(line) for line in args.out.read_text().splitlines() if line]
    done = {(r["object"], r["seed"]) for r in records}
    jobs = [(n, s) for n in resolve(args.objects) for s in range(*args.seeds)
            if (n, s) not in done]
    with tempfile.TemporaryDirectory() as folder:
        export(args.ref, Path(folder))
        sys.modules.pop("boxgrasp_against", None)
        context = mp.get_context("spawn")
        with context.Pool(args.jobs) as pool:
            for record in pool.imap_unordered(_scene, [(folder, n, s) for n, s in jobs]):
                records.append(record)
                if args.out:
                    with args.out.open("a") as out:
                        out.write(json.dumps(record) + "\n")
    print(summary(records))


if __name__ == "__main__":
    main()
