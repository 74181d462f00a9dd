"""The simulated-hand client: a stand-in for a robot controller, in pybullet.

    boxgrasp-sim run --object block --task pick --via http://127.0.0.1:8000
    boxgrasp-sim run --object duck --via zenoh:tcp/127.0.0.1:7447
    boxgrasp-sim eval --objects block,can,random/010 --trials 5 --via http://127.0.0.1:8000
    boxgrasp-sim report results.json --against random   # a saved eval, compared again

A trial builds a table scene with the object dropped at a random pose, renders a depth image
(millimetres, with a depth sensor's noise) or a textured stereo pair (``--input stereo``) from
an oblique camera, sends it to the service (HTTP multipart or the zenoh queryable) with the
viewpoint, ``up``, the task and the hand, then executes the returned pre-grasps in rank
order (up to ``--tries``) with the Panda hand or the three-finger hand (``--hand``) — the
teacher's :func:`execute`, the same implementation — and reports whether the object was
lifted, held and shaken. ``--clutter N`` drops N distractors around the object.
Methods of ``eval``: ``boxgrasp`` (the service's defaults), ``no_fc_filter`` (the learned
ranking without the paper's force-closure threshold), ``by_vol`` (the threshold, then
ranked by the predicted vol, the paper's, instead of the lift-and-shake success),
``paper_rule`` (the threshold
strictly: when it leaves nothing, no grasp; the default falls back to the task's first box), and
``largest_box`` (the paper's task rule: only the largest box that keeps a grasp, where the
default ranks every box's together), and
baselines that ask the same service differently or not at all: ``centroid`` (a top-down
grasp at the centroid of the segmented object points, closing along their smaller horizontal
principal axis), ``root_box`` (no decomposition: the whole object's box, ``box=whole``, and
only its grasps) and ``random`` (a random surviving hypothesis instead of the ranking).
``options`` is the defaults with the request options of ``--options`` (JSON) over them, to
judge a setting on the same scenes as the defaults:

    boxgrasp-sim eval --objects sim-validation --methods boxgrasp,options \
        --options '{"filters": {"collision": {"widen": "always"}}}'
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from boxgrasp.teacher.evaluate import mean_interval
from boxgrasp.teacher.hands import HANDS, Outcome, execute, pregrasp_field
from boxgrasp.teacher.objects import resolve
from boxgrasp.teacher.render import TABLE_CAMERA as CAMERA
from boxgrasp.teacher.render import TABLE_RANGE as RANGE
from boxgrasp.teacher.render import Scene
from boxgrasp.teacher.render import drop as build
from clients.client import PlanError

#: The request options of each planned method (``centroid`` asks no planner).
METHODS: dict[str, dict] = {
    "boxgrasp": {},  # the defaults: force closure >= 0.5 (else the fallback), by success
    "no_fc_filter": {"filters": {"quality": {"enabled": False}}},  # the learned ranking only
    "by_vol": {"rank_by": "vol"},  # the paper's ranking: the threshold, then by vol
    # The paper's strict rule: when its threshold leaves nothing, nothing.
    "paper_rule": {"filters": {"quality": {"fallback": False}}},
    "root_box": {"box": "whole"},
    "largest_box": {"box": "largest"},  # the paper's T1: the largest box's grasps only
    "backup": {"preshape": "backup"},  # one pre-shape, the power grasp (pick's before auto)
    "random": {"filters": {"quality": {"enabled": False}}},
    "centroid": {},
    "options": {},  # the defaults with eval's --options over them
}


#: How long one trial may take (s) before its worker is stopped: a few seconds to a minute
#: here (planning over the wire, up to three executions); a trial past this is stuck.
TRIAL_TIMEOUT = 600.0


@dataclass
class Trial:
    object: str
    method: str
    success: bool
    tries: int
    plan_ms: float
    outcomes: list[dict] = field(default_factory=list)
    explanation: str | None = None
    seed: int = 0  # the scene's: trials of two methods with the same object and seed pair up

    @property
    def first_try(self) -> bool:
        """The top-ranked grasp lifted the object."""
        return self.success and self.tries == 1


class Planner:
    """The service, reached over HTTP (``http://…``) or zenoh (``zenoh:<endpoint>``)."""

    def __init__(self, via: str) -> None:
        from clients.client import HttpClient, ZenohClient

        if via.startswith("zenoh:"):
            endpoint = via.split(":", 1)[1]
            self.client = ZenohClient([endpoint] if endpoint else None)
            time.sleep(0.5)  # let the peers meet
        else:
            self.client = HttpClient(via)

    def plan(self, observation: dict[str, np.ndarray], **options):
        """Plan from what the camera saw: images (``{"depth": uint16 mm}`` or ``{"left": …,
        "right": …}``, with the calibration) or ``{"points": (N, 3)}`` in the world frame
        (with the camera's position as the viewpoint), ``up`` always."""
        if "points" in observation:
            return self.client.plan(observation["points"], viewpoint=list(CAMERA.eye),
                                    up=[0, 0, 1], **options)
        return self.client.plan_images(CAMERA.world_calibration(), **observation, up=[0, 0, 1],
                                       stereo=RANGE, **options)

    def close(self) -> None:
        self.client.close()


def centroid_grasp(depth: np.ndarray) -> dict | None:
    """The baseline: what the camera sees of the object (depth image in millimetres → points →
    the table removed → the largest cluster), grasped top-down at its centroid, closing along
    the smaller horizontal principal axis of its points, as deep as half its height (at most
    the finger)."""
    from scipy.spatial.transform import Rotation

    from boxgrasp.errors import InputError
    from boxgrasp.segment import segment
    from boxgrasp.stereo import points_from_depth

    c = CAMERA.calibration()
    cloud = points_from_depth(depth, c["fx"], c["fy"], c["cx"], c["cy"], depth_scale=0.001,
                              camera_to_world=CAMERA.camera_to_world(), **RANGE)
    try:
        found = segment(cloud.points, up=[0, 0, 1])
    except InputError:
        return None
    points = cloud.points[found.objects[0]].astype(np.float64)
    flat = points[:, :2] - points[:, :2].mean(axis=0)
    _, vectors = np.linalg.eigh(flat.T @ flat)
    closing = np.array([*vectors[:, 0], 0.0])
    approach = np.array([0.0, 0.0, -1.0])
    x = np.cross(closing, approach)
    quaternion = Rotation.from_matrix(np.stack([x, closing, approach], axis=1)).as_quat()
    top, bottom = points[:, 2].max(), points[:, 2].min()
    center = points.mean(axis=0)
    position = np.array([center[0], center[1], top - min(0.037, (top - bottom) / 2)])
    return {"position": position.tolist(), "quaternion": quaternion.tolist(),
            "approach": approach.tolist(), "standoff": (position - 0.1 * approach).tolist(),
            "preshape": "backup"}


#: What the simulated camera sends the service (``--input``).
INPUTS = ("depth", "stereo", "cloud", "object")


def observe(scene: Scene, depth: np.ndarray, body: int, source: str) -> dict[str, np.ndarray]:
    """What a robot's controller sends for ``source``: the depth image (``depth``), a stereo
    pair (``stereo``), the camera's whole cloud, table and all, as world-frame points
    (``cloud``, what a driver's PointCloud2 carries), or the object's own points, cut out of
    that cloud by the renderer's segmentation (``object``)."""
    if source == "stereo":
        left, right, _, _ = scene.stereo(CAMERA)
        return {"left": left, "right": right}
    if source == "depth":
        return {"depth": depth}
    from boxgrasp.stereo import points_from_depth

    c = CAMERA.calibration()
    cloud = points_from_depth(depth, c["fx"], c["fy"], c["cx"], c["cy"], depth_scale=0.001,
                              camera_to_world=CAMERA.camera_to_world())
    if source == "object":
        _, _, mask = scene.render(CAMERA)
        return {"points": cloud.points[mask.ravel()[cloud.pixels] == body]}
    return {"points": cloud.points}


def trial(name: str, planner: Planner | None, *, method: str = "boxgrasp", task: str = "pick",
          seed: int = 0, tries: int = 3, pictures: list | None = None,
          source: str = "depth", clutter: int = 0, hand_kind: str = "panda",
          request_options: dict | None = None) -> Trial:
    """One trial of ``method`` (boxgrasp, centroid, root_box, random) on object ``name`` among
    ``clutter`` distractors, the service sent the ``source`` (one of :data:`INPUTS`); with
    ``pictures``, the scene at grasp time (boxes and approach drawn) is appended to it. In
    clutter, a grasp counts for the object nearest its target (the service chooses which
    object to plan for). ``hand_kind``: ``panda`` or ``three_finger`` (the service is told
    the hand's size). ``request_options``: for the method ``options``, the request options
    sent over the defaults (other methods ignore them)."""
    scene, body = build(name, seed, clutter)
    hand = HANDS[hand_kind](scene.client)
    try:
        depth = scene.depth_image(CAMERA)
        images = observe(scene, depth, body, source)
        start = time.perf_counter()
        explanation, boxes = None, []
        if method == "centroid":
            grasps = [g for g in [centroid_grasp(depth)] if g is not None]
        else:
            options = {"task": task, "max_results": 50 if method == "random" else tries,
                       **METHODS[method],
                       **((request_options or {}) if method == "options" else {})}
            if hasattr(hand, "PLANNER"):
                options["hand"] = hand.PLANNER
            try:
                result = planner.plan(images, **options)
                grasps = list(result.pregrasps)
                explanation, boxes = result.explanation, result.boxes
            except PlanError as error:
                if error.status != 422:  # the service is down or overloaded: not a trial
                    raise
                # The service read the images and found nothing to plan for (an object too
                # flat to stand out of the table, say): a failed trial, with its reason.
                grasps, explanation = [], f"{error.code}: {error.message}"
            if method == "root_box":  # the whole object's box only, no parts to fall back on
                grasps = [g for g in grasps if boxes[g.box].whole or len(boxes) == 1]
            if method == "random":
                grasps = list(np.random.default_rng(seed).permutation(grasps)) if grasps else []
        plan_ms = (time.perf_counter() - start) * 1e3
        state = scene.p.saveState(physicsClientId=scene.client)
        outcomes: list[Outcome] = []
        for grasp in grasps[:tries]:
            scene.p.restoreState(state, physicsClientId=scene.client)
            target = nearest_object(scene, grasp) if clutter else body
            outcomes.append(execute(hand, target, grasp))
            if outcomes[-1].success:
                break
        if pictures is not None:
            pictures.append(picture(scene, grasps[len(outcomes) - 1] if outcomes else None,
                                    boxes))
        success = bool(outcomes and outcomes[-1].success)
        return Trial(name, method, success, len(outcomes), plan_ms,
                     [asdict(o) | {"quality": asdict(o.quality)} for o in outcomes],
                     explanation, seed)
    finally:
        scene.close()


def nearest_object(scene: Scene, grasp) -> int:
    """The scene's object whose centre is nearest the grasp's target point."""
    target = pregrasp_field(grasp, "target")
    point = np.asarray(target if target is not None else pregrasp_field(grasp, "position"))
    bodies = list(dict.fromkeys(scene.objects.values()))
    centres = [scene.p.getBasePositionAndOrientation(b, physicsClientId=scene.client)[0]
               for b in bodies]
    return bodies[int(np.argmin(np.linalg.norm(np.asarray(centres) - point, axis=1)))]


def picture(scene: Scene, grasp=None, boxes=()) -> np.ndarray:
    """The scene now (BGR, for OpenCV), with the plan's boxes and the chosen approach drawn."""
    import cv2

    rgb, _, _ = scene.render(CAMERA)
    image = np.ascontiguousarray(rgb[:, :, ::-1])
    pose = np.linalg.inv(CAMERA.camera_to_world())
    c = CAMERA.calibration()

    def pixel(point):
        local = pose[:3, :3] @ np.asarray(point, float) + pose[:3, 3]
        return (int(c["fx"] * local[0] / local[2] + c["cx"]),
                int(c["fy"] * local[1] / local[2] + c["cy"]))

    bits = (np.arange(8)[:, None] >> np.arange(3)) & 1
    for box in boxes:
        rotation, extents = np.asarray(box.rotation), np.asarray(box.extents)
        corners = [pixel(np.asarray(box.center) + rotation @ ((b - 0.5) * extents))
                   for b in bits]
        for i in range(8):
            for k in range(3):
                j = i | (1 << k)
                if j != i:
                    cv2.line(image, corners[i], corners[j], (0, 200, 0), 1)
    if grasp is not None:
        cv2.arrowedLine(image, pixel(pregrasp_field(grasp, "standoff")),
                        pixel(pregrasp_field(grasp, "position")), (0, 0, 255), 2)
    return image


def contact_sheet(images: list[np.ndarray], labels: list[str], path: Path,
                  columns: int = 6, width: int = 320) -> None:
    """Thumbnails of ``images`` in a grid, each with its label, written as PNG."""
    import cv2

    thumbs = []
    for image, label in zip(images, labels, strict=True):
        thumb = cv2.resize(image, (width, int(image.shape[0] * width / image.shape[1])))
        cv2.putText(thumb, label, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3)
        cv2.putText(thumb, label, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
        thumbs.append(thumb)
    blank = np.zeros_like(thumbs[0])
    rows = [thumbs[i:i + columns] for i in range(0, len(thumbs), columns)]
    rows[-1] += [blank] * (columns - len(rows[-1]))
    cv2.imwrite(str(path), cv2.vconcat([cv2.hconcat(row) for row in rows]))


def table(trials: list[Trial]) -> list[dict]:
    """Rows per (object, method), then one per method over all objects (``object`` "all")."""
    rows = {}
    for t in trials:
        for name in (t.object, "all"):
            row = rows.setdefault((name, t.method), {"object": name, "method": t.method,
                                                     "trials": 0, "success": 0, "first": 0,
                                                     "tries": 0, "plan_ms": []})
            row["trials"] += 1
            row["success"] += int(t.success)
            row["first"] += int(t.first_try)
            row["tries"] += t.tries
            row["plan_ms"].append(t.plan_ms)
    for row in rows.values():
        row["success_rate"] = row["success"] / row["trials"]
        row["first_try_rate"] = row["first"] / row["trials"]  # the top-ranked grasp lifted
        row["mean_tries"] = row["tries"] / row["trials"]
        row["plan_ms"] = float(np.median(row["plan_ms"]))
    return sorted(rows.values(), key=lambda r: r["object"] == "all")


def compare(trials: list[Trial], against: str = "boxgrasp", *, resamples: int = 2000,
            seed: int = 0) -> list[dict]:
    """``against`` minus each other method, over the trials they share (same object and
    seed): the mean difference of success and of first-try success, in points, with 95 %
    bootstrap intervals over those pairs (``*_low``, ``*_high``) and over objects (whole
    objects resampled with their trials: ``*_low_objects``, ``*_high_objects``; one object's
    trials are not independent). An interval above 0 says "clearly better"."""
    runs = {(t.method, t.object, t.seed): t for t in trials}
    rng = np.random.default_rng(seed)
    out = []
    for method in dict.fromkeys(t.method for t in trials):
        keys = [(o, s) for m, o, s in runs if m == method and (against, o, s) in runs]
        if method == against or not keys:
            continue
        objects = np.array([o for o, _ in keys])
        row = {"method": method, "pairs": len(keys), "objects": len(set(objects))}
        for name in ("success", "first_try"):
            diff = [float(getattr(runs[against, *k], name)) - float(getattr(runs[method, *k],
                                                                             name))
                    for k in keys]
            row[f"{name}_gain"], row[f"{name}_low"], row[f"{name}_high"] = mean_interval(
                diff, rng, resamples)
            _, row[f"{name}_low_objects"], row[f"{name}_high_objects"] = mean_interval(
                diff, rng, resamples, groups=objects)
        out.append(row)
    return out


def print_comparison(rows: list[dict], against: str = "boxgrasp", out=None) -> None:
    out = out or sys.stdout  # looked up now, so a redirected stdout is honoured
    for r in rows:
        print(f"{against} - {r['method']} over {r['pairs']} paired trials of {r['objects']} "
              f"objects, 95 % CI over trials [over objects]: success {r['success_gain']:+.1%} "
              f"({r['success_low']:+.1%}, {r['success_high']:+.1%}) "
              f"[{r['success_low_objects']:+.1%}, {r['success_high_objects']:+.1%}]; "
              f"first try {r['first_try_gain']:+.1%} ({r['first_try_low']:+.1%}, "
              f"{r['first_try_high']:+.1%}) [{r['first_try_low_objects']:+.1%}, "
              f"{r['first_try_high_objects']:+.1%}]", file=out)


def request_options(text: str) -> dict:
    """``--options``: a JSON object of request options, checked as the service checks a
    request (a bad one is a usage error naming the field), without the task, max_results and
    the hand, which the client sets."""
    from boxgrasp.errors import InputError
    from boxgrasp.plan import parse_request

    try:
        options = json.loads(text)
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f"not JSON: {error}") from None
    if not isinstance(options, dict):
        raise argparse.ArgumentTypeError("a JSON object of request options, e.g. "
                                         '\'{"filters": {"collision": {"widen": "always"}}}\'')
    fixed = sorted({"task", "max_results", "hand"} & set(options))
    if fixed:
        raise argparse.ArgumentTypeError(f"{', '.join(fixed)}: set by the client "
                                         "(--task, --tries, --hand)")
    try:
        parse_request(None, **options)
    except InputError as error:
        raise argparse.ArgumentTypeError(str(error)) from None
    return options


def print_table(rows: list[dict], out=None) -> None:
    out = out or sys.stdout
    print(f"{'object':>14} {'method':>12} {'success':>8} {'1st try':>8} {'tries':>6} "
          f"{'plan ms':>8}", file=out)
    for row in rows:
        print(f"{row['object']:>14} {row['method']:>12} {row['success_rate']:>8.1%} "
              f"{row['first_try_rate']:>8.1%} {row['mean_tries']:>6.2f} {row['plan_ms']:>8.1f}",
              file=out)


def write_results(path: Path, rows: list[dict], versus: list[dict], trials: list[Trial],
                  unfinished: list[dict] | None = None) -> None:
    """The eval's JSON: the table's rows, the comparison, every trial, and the trials that
    gave no result (``unfinished``: raised, crashed or timed out; kept by ``report``)."""
    path.write_text(json.dumps({"rows": rows, "comparison": versus,
                                "trials": [asdict(t) for t in trials],
                                "unfinished": unfinished or []}, indent=2))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="boxgrasp-sim", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="one trial")
    run.add_argument("--object", default="block")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--png", type=Path, default=Path("grasp.png"))
    evaluate = commands.add_parser("eval", help="success rates per object and method")
    evaluate.add_argument("--objects", default="block,bar,cube,flat",
                          help="comma-separated object names (household/blue_cup, random/010, "
                               "duck, block), folders of URDFs, or groups: household, "
                               "household-training, household-validation, "
                               "household-confirmation, sim-validation, confirmation, …")
    evaluate.add_argument("--trials", type=int, default=5)
    evaluate.add_argument("--methods", default="boxgrasp,no_fc_filter,centroid,root_box,random",
                          help=f"comma-separated, of {', '.join(METHODS)}")
    evaluate.add_argument("--options", type=request_options, default=None,
                          help="request options (JSON) for the method `options`: the "
                               "defaults with these over them")
    evaluate.add_argument("--json", type=Path)
    evaluate.add_argument("--jobs", type=int, default=1,
                          help="trials run side by side, each process with its own connection")
    evaluate.add_argument("--trial-timeout", type=float, default=TRIAL_TIMEOUT,
                          help="seconds one trial may take before its worker is stopped (the "
                               "trial is listed as unfinished, and the exit status is 1)")
    evaluate.add_argument("--sheet", type=Path, help="a contact-sheet PNG of every trial")
    report = commands.add_parser("report", help="the table and comparison of a saved eval")
    report.add_argument("json", type=Path, help="what eval --json wrote")
    report.add_argument("--out", type=Path, help="write the JSON again, recomputed")
    report.add_argument("--against", default="boxgrasp",
                        help="the method the others are compared with")
    for command in (run, evaluate):
        command.add_argument("--via", default="http://127.0.0.1:8000",
                             help="http://host:port or zenoh:tcp/host:port")
        command.add_argument("--task", default="pick")
        command.add_argument("--tries", type=int, default=3)
        command.add_argument("--input", choices=INPUTS, default="depth",
                             help="what the camera sends: a depth image, a stereo pair, its "
                                  "whole cloud, or the object's own points (see observe)")
        command.add_argument("--clutter", type=int, default=0,
                             help="distractor objects around the target")
        command.add_argument("--hand", choices=tuple(HANDS), default="panda")
    args = parser.parse_args(argv)
    if args.command == "report":
        data = json.loads(args.json.read_text())
        saved = [Trial(**t) for t in data["trials"]]
        rows, versus = table(saved), compare(saved, args.against)
        print_table(rows)
        print_comparison(versus, args.against)
        if args.out:
            write_results(args.out, rows, versus, saved, data.get("unfinished"))
        return 0
    if args.command == "run":
        import cv2

        planner = Planner(args.via)
        try:
            shots: list = []
            result = trial(args.object, planner, task=args.task, seed=args.seed,
                           tries=args.tries, pictures=shots, source=args.input,
                           clutter=args.clutter, hand_kind=args.hand)
        finally:
            planner.close()
        cv2.imwrite(str(args.png), shots[0])
        print(json.dumps(asdict(result), indent=2))
        print(f"{result.object}: {'lifted' if result.success else 'failed'} after "
              f"{result.tries} tries; planning {result.plan_ms:.0f} ms; picture {args.png}")
        return 0 if result.success else 1
    methods = args.methods.split(",")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        evaluate.error(f"--methods: {', '.join(unknown)} not one of {', '.join(METHODS)}")
    if ("options" in methods) != (args.options is not None):
        evaluate.error("--options goes with the method `options` in --methods, and it with them")
    options = {"task": args.task, "tries": args.tries, "source": args.input,
               "clutter": args.clutter, "hand_kind": args.hand,
               "request_options": args.options}
    jobs = [(name, method, seed) for name in resolve(args.objects)
            for method in methods for seed in range(args.trials)]
    trials, shots, unfinished = run_trials(jobs, args.via, options, workers=args.jobs,
                                           pictures=bool(args.sheet),
                                           timeout=args.trial_timeout)
    rows, versus = table(trials), compare(trials)
    print_table(rows)
    print_comparison(versus)
    for left in unfinished:  # no result: neither a success nor a failure of the method
        print(f"unfinished: {left['object']} {left['method']} seed {left['seed']}: "
              f"{left['status']} ({left['why']})")
    if args.json:
        write_results(args.json, rows, versus, trials, unfinished)
    if args.sheet and trials:
        contact_sheet(shots, [f"{t.object} {t.method} {'ok' if t.success else 'fail'}"
                              for t in trials], args.sheet)
    return 1 if unfinished else 0


_PLANNERS: dict = {}  # a worker's connections to the service, one per address


def _close_planners() -> None:
    while _PLANNERS:
        _PLANNERS.popitem()[1].close()


def _run_job(job: tuple) -> tuple[Trial, np.ndarray | None]:
    """One trial in a worker process, over the worker's own connection (made on its first
    trial, closed when the worker ends)."""
    import atexit

    name, method, seed, via, options, pictures = job
    if via not in _PLANNERS:
        if not _PLANNERS:
            atexit.register(_close_planners)
        _PLANNERS[via] = Planner(via)
    shots: list | None = [] if pictures else None
    result = trial(name, _PLANNERS[via], method=method, seed=seed, pictures=shots, **options)
    return result, (shots[0] if shots else None)


def run_trials(jobs: list[tuple[str, str, int]], via: str, options: dict, *, workers: int = 1,
               pictures: bool = False, timeout: float = TRIAL_TIMEOUT
               ) -> tuple[list[Trial], list | None, list[dict]]:
    """Every ``(object, method, seed)`` trial of ``jobs`` with :func:`trial`'s ``options``,
    in ``workers`` supervised processes (each with its own connection to the service;
    :func:`~boxgrasp.teacher.dataset.supervise`), in the order of ``jobs``; with
    ``pictures``, each trial's picture too. A trial that raises, kills its worker or runs past
    ``timeout`` seconds is not a result: it is listed (object, method, seed, status, why) in
    the third value, and a fresh worker takes the next trial."""
    from boxgrasp.teacher.dataset import run_jobs

    order = {job: index for index, job in enumerate(jobs)}
    done, left = run_jobs([(*job, via, options, pictures) for job in jobs], _run_job,
                          workers, timeout, what="trials")
    results = sorted(((order[job[:3]], out) for job, out in done), key=lambda item: item[0])
    unfinished = [{"object": job[0], "method": job[1], "seed": job[2], "status": status,
                   "why": why} for job, status, why in left]
    trials = [t for _, (t, _) in results]
    return trials, ([shot for _, (_, shot) in results] if pictures else None), unfinished


if __name__ == "__main__":
    sys.exit(main())
