"""Teacher data: the planner's hypotheses on simulated scenes, executed with the simulated hand.

For each scene (an object of :mod:`~boxgrasp.teacher.objects`, at its true size, dropped at a
seeded random pose on the table), a depth image from an oblique camera, with a depth sensor's
noise and millimetre steps, goes through the steps of :func:`boxgrasp.plan.plan_images` once
(:func:`~boxgrasp.plan.prepare`: points, segmentation, decomposition); every box (the
parts and the whole object) is then selected from once per pre-shape with the physical
filters only — size, support and collision, with the hand moved clear as the planner does —
so the labels cover what the hand can reach, not
only what the heuristics keep; a row is flagged ``pool`` when the default plan's heuristics
(every filter but the learned one) would offer it. Each row is executed from the same saved
physics state, and its 228 features and :data:`~boxgrasp.ranking.CONTEXT` features are
stored with the labels: ``eps``, ``vol`` (from the
contacts after closing), ``force_closure`` (eps > 0) and ``success`` (lifted, held, shaken).
One ``.npz`` per scene, so a run resumes where it stopped; ``generate`` spreads the scenes over
processes and prints a summary.

    python -m boxgrasp.teacher.dataset --seeds 0-8 --validation-seeds 0-17 --out data/teacher
    python -m boxgrasp.teacher.dataset --hand three_finger --seeds 0-2 --out data/teacher3f
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

import numpy as np

from boxgrasp.ranking import CONTEXT
from boxgrasp.teacher.objects import groups, is_validation, resolve
from boxgrasp.teacher.render import TABLE_CAMERA, TABLE_RANGE

LABELS = ("eps", "vol", "force_closure", "success")
PRESHAPES = ("backup", "pincher")
#: The filters a labelled hypothesis passes: what the hand can physically do. Occlusion,
#: blocking and visibility are the planner's caution about what the camera did not see.
RELAXED = {"occlusion": {"enabled": False}, "blocking": {"enabled": False},
           "visibility": {"enabled": False}, "quality": {"enabled": False}}
#: The default plan's filters, without a learned model's: the pool a model is judged on.
HEURISTIC = {"quality": {"enabled": False}}
COLUMNS = ("features", "context", "preshape", "pool", "box", *LABELS)


def scene_file(out: Path, name: str, seed: int) -> Path:
    return out / f"{name.replace('/', '_')}-{seed:04d}.npz"


def _empty() -> dict[str, np.ndarray]:
    return {"features": np.zeros((0, 228)), "context": np.zeros((0, len(CONTEXT))),
            "preshape": np.zeros(0, np.int8),
            "pool": np.zeros(0, bool), "box": np.zeros(0, np.int16),
            **{k: np.zeros(0) for k in LABELS}}


def scene_request(scene, hand: str = "panda") -> dict:
    """What the planner is sent for a scene: its depth image from the table camera, exactly
    what the service would be sent, with the hand's size (the planner's defaults are the
    Panda's) and room for every hypothesis."""
    from boxgrasp.teacher.hands import HANDS

    request = {"depth": scene.depth_image(TABLE_CAMERA),
               "calibration": TABLE_CAMERA.world_calibration(), "up": [0, 0, 1],
               "stereo": TABLE_RANGE, "max_results": 1000}
    if hasattr(HANDS[hand], "PLANNER"):
        request["hand"] = HANDS[hand].PLANNER
    return request


def _reachable(prepared):
    """Each (pre-shape index, box, pre-grasp, feature row, context row, offered) a scene's
    labels are made of: every box selected from once per pre-shape with the physical filters
    only, in the order :func:`label_scene` stores them."""
    from boxgrasp.errors import InputError

    try:
        # The boxes of the request's bands, each selected by its index: no plan made again
        # with narrower bands (other boxes) where the default would be empty.
        plans = {p: prepared.select(preshape=p, filters=HEURISTIC, narrow=False)
                 for p in PRESHAPES}
    except InputError:
        return
    for index, preshape in enumerate(PRESHAPES):
        offered = {g.hypothesis for g in plans[preshape].pregrasps}
        for box in range(len(plans[preshape].boxes)):
            reach = prepared.select(preshape=preshape, box=box, filters=RELAXED, narrow=False)
            for grasp, features, around in zip(reach.pregrasps, reach._features,
                                               reach._context, strict=True):
                if grasp.box == box:  # else the task fell back to another box
                    yield index, box, grasp, features, around, grasp.hypothesis in offered


def label_scene(name: str, seed: int, hand: str = "panda") -> dict[str, np.ndarray]:
    """One row per (hypothesis, pre-shape) the hand (``panda`` or ``three_finger``, see
    :data:`~boxgrasp.teacher.hands.HANDS`) can reach in one scene: features ``(R, 228)``,
    ``preshape`` (index in :data:`PRESHAPES`), ``pool`` (the default plan offers it), ``box``
    and the labels ``(R,)``."""
    from boxgrasp.errors import InputError
    from boxgrasp.plan import prepare
    from boxgrasp.teacher.hands import HANDS, execute
    from boxgrasp.teacher.render import drop

    kind = HANDS[hand]
    scene, body = drop(name, seed)
    try:
        try:  # one segmentation and decomposition, many selections
            prepared = prepare(**scene_request(scene, hand))[0]
        except InputError:
            return _empty()
        hand = kind(scene.client)
        state = scene.p.saveState(physicsClientId=scene.client)
        rows = {k: [] for k in COLUMNS}
        for index, box, grasp, features, around, offered in _reachable(prepared):
            scene.p.restoreState(state, physicsClientId=scene.client)
            outcome = execute(hand, body, grasp)
            rows["features"].append(features)
            rows["context"].append(around)
            rows["preshape"].append(index)
            rows["pool"].append(offered)
            rows["box"].append(box)
            rows["eps"].append(outcome.quality.eps)
            rows["vol"].append(outcome.quality.vol)
            rows["force_closure"].append(float(outcome.quality.force_closure))
            rows["success"].append(float(outcome.success))
        if not rows["success"]:
            return _empty()
        empty = _empty()
        return {k: np.asarray(v, dtype=empty[k].dtype) if k not in ("features", "context")
                else np.asarray(v) for k, v in rows.items()}
    finally:
        scene.close()


def context_again(name: str, seed: int, path: Path, hand: str = "panda") -> int:
    """Give a stored scene the context rows of this planner (:data:`CONTEXT`, after a new
    entry), its labels kept: the scene is rendered and planned again, nothing executed. Its
    rows must come back the same — as many, each stored row's features, pre-shape and box
    among them (matched as sets: a ranking change since reorders a box's pre-grasps) — or the
    file is left as it is and ValueError says so. Returns the number of rows."""
    from boxgrasp.errors import InputError
    from boxgrasp.plan import prepare
    from boxgrasp.teacher.render import drop

    with np.load(path) as stored:
        data = {k: stored[k] for k in stored.files}
    scene, _ = drop(name, seed)
    try:
        try:
            prepared = prepare(**scene_request(scene, hand))[0]
            found = list(_reachable(prepared))
        except InputError:
            found = []
    finally:
        scene.close()
    features = np.array([f[3] for f in found]).reshape(-1, data["features"].shape[1])
    preshape, box = np.array([f[0] for f in found], int), np.array([f[1] for f in found], int)
    # The rows as sets: each box's pre-grasps come in rank order, which ranking changes move.
    mine = np.lexsort((*np.round(features, 9).T[::-1], box, preshape))
    theirs = np.lexsort((*np.round(data["features"], 9).T[::-1], data["box"],
                         data["preshape"]))
    if (len(found) != len(data["success"])
            or not np.array_equal(preshape[mine], data["preshape"][theirs])
            or not np.array_equal(box[mine], data["box"][theirs])
            or not np.allclose(features[mine], data["features"][theirs], rtol=1e-6,
                               atol=1e-9)):
        raise ValueError(f"{path.name}: the planner's rows are not the stored ones "
                         f"({len(found)} rows, {len(data['success'])} stored)")
    context = np.array([f[4] for f in found]).reshape(-1, len(CONTEXT))
    data["context"] = np.empty_like(context)
    data["context"][theirs] = context[mine]
    np.savez_compressed(path.with_suffix(".tmp.npz"), **data)
    os.replace(path.with_suffix(".tmp.npz"), path)
    return len(found)


def _work(job: tuple[str, int, str, str]) -> tuple[str, int, int]:
    name, seed, out, hand = job
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    data = label_scene(name, seed, hand)
    path = scene_file(Path(out), name, seed)
    np.savez_compressed(path.with_suffix(".tmp.npz"), **data)
    os.replace(path.with_suffix(".tmp.npz"), path)  # a file is whole or absent
    return name, seed, len(data["success"])


#: How long one scene may take (s) before its worker is stopped: the slowest scenes (large
#: household objects, every box in both pre-shapes) take a few minutes here.
SCENE_TIMEOUT = 900.0


def _serve(connection, work) -> None:
    """A worker: ``work(job)`` for each job received until None, each answered with
    ``("done", result)`` or ``("error", message)``."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    while (job := connection.recv()) is not None:
        try:
            connection.send(("done", work(job)))
        except Exception as error:  # a broken scene is reported, the others go on
            connection.send(("error", f"{type(error).__name__}: {error}"))


def supervise(jobs: list, work, workers: int = 1, timeout: float = SCENE_TIMEOUT,
              poll: float = 1.0):
    """Run ``work(job)`` for every job in ``workers`` worker processes and yield
    ``(job, status, result)`` as each ends: ``done`` with what ``work`` returned, ``error``
    with the exception's message, ``crashed`` when the worker died, ``timed_out`` when it ran
    past ``timeout`` seconds (the worker is stopped and a fresh one takes the next job: a
    scene whose process hangs, as one asleep on a lock did, costs its own time only).
    ``work`` must be importable by name (the workers are spawned)."""
    from multiprocessing.connection import wait

    if not jobs:
        return
    context = mp.get_context("spawn")
    pending = list(reversed(jobs))
    running: dict = {}  # connection -> [process, job, started]

    def start():
        mine, theirs = context.Pipe()
        process = context.Process(target=_serve, args=(theirs, work), daemon=True)
        process.start()
        theirs.close()
        return mine, process

    idle = [start() for _ in range(max(1, min(workers, len(jobs))))]
    try:
        while pending or running:
            while idle and pending:
                connection, process = idle.pop()
                job = pending.pop()
                connection.send(job)
                running[connection] = [process, job, time.monotonic()]
            for connection in wait(list(running), timeout=poll):
                process, job, _ = running.pop(connection)
                try:
                    status, result = connection.recv()
                except (EOFError, OSError):
                    process.join(5)
                    yield job, "crashed", f"the worker exited with {process.exitcode}"
                    if pending:
                        idle.append(start())
                    continue
                idle.append((connection, process))
                yield job, status, result
            now = time.monotonic()
            for connection, (process, job, started) in list(running.items()):
                if now - started > timeout:
                    del running[connection]
                    process.kill()
                    process.join(5)
                    connection.close()
                    yield job, "timed_out", f"stopped after {timeout:g} s"
                    if pending:
                        idle.append(start())
    finally:  # the idle workers asked to stop, any still running (an interrupt) stopped
        for connection, _ in idle:
            try:
                connection.send(None)
            except OSError:
                pass
        for process, _, _ in running.values():
            process.kill()
        for _, process in idle:
            process.join(5)
            if process.is_alive():
                process.kill()


def run_jobs(jobs: list, work, workers: int = 1, timeout: float = SCENE_TIMEOUT,
             what: str = "scenes") -> tuple[list, list]:
    """:func:`supervise` with a progress line on stderr: ``(job, result)`` of the jobs done
    and ``(job, status, why)`` of those that were not (``why`` cut to 300 characters)."""
    done, unfinished = [], []
    for job, status, result in supervise(jobs, work, workers, timeout):
        if status == "done":
            done.append((job, result))
        else:
            unfinished.append((job, status, str(result)[:300]))
            print(f"\n{job[:3]}: {status} ({result})", file=sys.stderr)
        print(f"\r{len(done) + len(unfinished)}/{len(jobs)} {what}", end="", file=sys.stderr)
    print(file=sys.stderr)
    return done, unfinished


def generate(objects: list[str], seeds: list[int], out: Path, workers: int = 1,
             hand: str = "panda", validation_seeds: list[int] | None = None,
             scene_timeout: float = SCENE_TIMEOUT) -> dict:
    """Label every (object, seed) scene not yet in ``out`` with ``hand`` (the held-out
    objects with ``validation_seeds`` where given: more scenes of them for a tighter
    evaluation), each scene in a worker process stopped after ``scene_timeout`` seconds;
    returns the summary, which lists the scenes that did not finish (no file is written for
    them: the next run tries them again). One directory holds one hand's data (``hand.txt``
    says which)."""
    out.mkdir(parents=True, exist_ok=True)
    marker = out / "hand.txt"
    if marker.exists() and marker.read_text().strip() != hand:
        raise SystemExit(f"{out} holds {marker.read_text().strip()} data, not {hand}")
    marker.write_text(hand + "\n")
    jobs = [(n, s, str(out), hand) for n in objects
            for s in (validation_seeds if validation_seeds is not None and is_validation(n)
                      else seeds)
            if not scene_file(out, n, s).exists()]
    start = time.perf_counter()
    done, left = run_jobs(jobs, _work, workers, scene_timeout)
    grasps = sum(result[2] for _, result in done)
    unfinished = [{"object": job[0], "seed": job[1], "status": status, "why": why}
                  for job, status, why in left]
    elapsed = time.perf_counter() - start
    data = load(out)
    summary = {"scenes": len(list(out.glob("*.npz"))), "new_scenes": len(jobs) - len(unfinished),
               "new_grasps": grasps, "grasps": int(len(data["success"])),
               "offered_by_default": int(data["pool"].sum()),
               "grasps_per_s": round(grasps / elapsed, 2) if elapsed > 0 else 0.0,
               "wall_s": round(elapsed, 1), "unfinished": unfinished}
    for index, preshape in enumerate(PRESHAPES):  # the label balance
        rows = data["preshape"] == index
        for label in ("force_closure", "success"):
            summary[f"{preshape}_{label}_rate"] = (round(float(data[label][rows].mean()), 3)
                                                   if rows.any() else 0.0)
    return summary


def _context_work(job: tuple[str, int, str, str]) -> int:
    name, seed, path, hand = job
    return context_again(name, seed, Path(path), hand)


def contexts_again(out: Path, workers: int = 1, timeout: float = SCENE_TIMEOUT) -> dict:
    """:func:`context_again` for every scene of ``out`` whose context rows are fewer than
    :data:`CONTEXT` (made before an entry was added); returns how many were redone and the
    scenes that failed (a file whose rows did not come back the same is left as it was)."""
    hand = (out / "hand.txt").read_text().strip() if (out / "hand.txt").exists() else "panda"
    jobs = []
    for _, path, name, seed in stored_scenes(out):
        with np.load(path) as data:
            if data["context"].shape[1] < len(CONTEXT):
                jobs.append((name, seed, str(path), hand))
    done, left = run_jobs(jobs, _context_work, workers, timeout)
    return {"scenes": len(jobs), "redone": len(done),
            "failed": [{"object": job[0], "seed": job[1], "status": status, "why": why}
                       for job, status, why in left]}


def stored_scenes(out: Path, *, validation: bool | None = None):
    """The scene files of ``out`` (``validation``: only, or none of, the held-out objects'),
    each as ``(index, path, object name, seed)``; ``index`` is the file's place in the
    directory, the ``scene`` that :func:`load` gives its rows."""
    for index, path in enumerate(sorted(out.glob("*.npz"))):
        if path.name.endswith(".tmp.npz"):
            continue
        name, seed = path.stem.rsplit("-", 1)
        for group in ("random", "household"):  # scene_file wrote their "/" as "_"
            if name.startswith(group + "_"):
                name = f"{group}/{name.removeprefix(group + '_')}"
        if validation is not None and is_validation(name) != validation:
            continue
        yield index, path, name, int(seed)


def load(out: Path, *, validation: bool | None = None) -> dict[str, np.ndarray]:
    """All scenes of ``out`` concatenated (``validation``: only, or none of, the held-out);
    besides the columns, each row's ``scene`` (an index) and ``object`` (its name)."""
    parts = []
    for index, path, name, _ in stored_scenes(out, validation=validation):
        with np.load(path) as data:
            if "context" not in data:  # made before the context features were stored
                raise SystemExit(f"{path} has no context features: make it again")
            if data["context"].shape[1] != len(CONTEXT):  # made before one was added
                raise SystemExit(f"{path} has {data['context'].shape[1]} context features, "
                                 f"this planner {len(CONTEXT)} ({', '.join(CONTEXT)}): make "
                                 "it again")
            part = {k: data[k] for k in COLUMNS}
        part["scene"] = np.full(len(part["success"]), index)
        part["object"] = np.full(len(part["success"]), name)
        parts.append(part)
    if not parts:
        return {**_empty(), "scene": np.zeros(0, int), "object": np.zeros(0, str)}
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
                        help="comma-separated object names, folders of URDFs or groups: "
                             f"{', '.join(groups())} (see boxgrasp.teacher.objects)")
    parser.add_argument("--seeds", default="0-5")
    parser.add_argument("--validation-seeds",
                        help="the held-out objects' seeds, where they differ from --seeds")
    parser.add_argument("--out", type=Path, default=Path("data/teacher"))
    parser.add_argument("--workers", type=int, default=max(1, os.cpu_count() or 1))
    parser.add_argument("--scene-timeout", type=float, default=SCENE_TIMEOUT,
                        help="seconds one scene may take before its worker is stopped "
                             "(the scene is listed as unfinished and tried again next run)")
    parser.add_argument("--hand", default="panda", choices=("panda", "three_finger"),
                        help="the simulated hand (and the planner's hand parameters)")
    parser.add_argument("--context-again", action="store_true",
                        help="only give the scenes of --out made before a context entry was "
                             "added this planner's context rows (planned again, nothing "
                             "executed, the labels kept)")
    args = parser.parse_args(argv)
    if args.context_again:
        summary = contexts_again(args.out, args.workers, args.scene_timeout)
        for key, value in summary.items():
            print(f"{key:>20}: {value}")
        return 1 if summary["failed"] else 0
    objects = resolve(args.objects)
    summary = generate(objects, _seeds(args.seeds), args.out, args.workers, args.hand,
                       _seeds(args.validation_seeds) if args.validation_seeds else None,
                       args.scene_timeout)
    for key, value in summary.items():
        print(f"{key:>20}: {value}")
    return 1 if summary["unfinished"] else 0


if __name__ == "__main__":
    sys.exit(main())
