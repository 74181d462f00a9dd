"""Grasps, not speed: the first pre-grasp of another commit's planner against this tree's, scene
by scene in one process, for a change that alters plans.

    python bench/paired.py REF --objects sim-validation --seeds 0 10 [--jobs 2] [--out F.jsonl]
        [--jitter K [--jitter-mm 3] [--jitter-deg 3]] [--clutter N] [--shelf | --wall | --tray]
        [--defaults] [--timeout S]

Each scene is the simulated-hand client's (``drop(name, seed, 0)``, the table camera's depth
image); both trees plan the same image as the client asks (``up``, the task ``pick``, three
results), and each scene's first pre-grasp of each tree is executed (lift and shake), once per
distinct grasp. Each record says which quality rule answered each tree's plan
(``ref_rule``/``this_rule``: ``threshold`` or ``fallback``), and the summary counts them.
Commit ``REF``'s package is exported by ``git archive`` under another name
(``bench/against.py``). Prints, for each tree, the first tries that lifted and the empty plans,
the scenes that changed outcome, and per object where the trees differ; ``--out`` keeps one
JSON line per scene (an interrupted run resumes from it). With ``--jitter K`` each first
pre-grasp is executed K more times, each off by a seeded error of a robot's calibration (the
same errors for both trees' grasps of a scene), and the share that held is a graded outcome:
a grasp near its limit lands either way in one execution, and the share says how near.
With ``--clutter N`` each scene has N other objects
around the target (``drop``'s distractors), and each record also says whether each tree's
first pre-grasp, the hand moved from its stand-off to its grasp, passes through another
object (``ref_crossed``/``this_crossed``: a robot's arm would run into it on the way in).
With ``--shelf`` a shelf board is over each target (:func:`add_shelf`), in the camera's
image where the camera sees it and in the request's ``scene_boxes`` (a robot knows its
furniture), the request asks for the object nearest the target's centre
(``segmentation.object`` ``nearest``, as a controller that knows where its object stands),
the records say whether each first pre-grasp's way in passes through the
board, and the board is taken away before the grasps are executed (the lift and shake
measure the grip, not the shelf): a first try counts for a robot where it lifted and did not
cross (the summary's "lifted, not crossing"). ``--wall`` does the same with a wall standing
behind each target (:func:`add_board`); ``--tray`` puts each target in a tray
(:func:`drop_in_tray`), which stays for the grasp. ``--defaults`` leaves out the
``segmentation`` fields those scenes send: the service chooses the object by its default, as
for a controller that sends the camera's cloud and nothing else.
A rule for adopting the change is
written down before the run (e.g. ``views.md``, "A compiled hull, PCA frame and scene").
"""

from __future__ import annotations

import argparse
import collections
import importlib
import json
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))


def plan_view(prepare, depth, **more):
    """One tree's plan (its ``prepare``) of the table camera's ``depth`` image, as the
    simulated-hand client asks for it (and ``more`` of the request's fields); an empty plan
    may raise that tree's InputError."""
    from boxgrasp.teacher.render import TABLE_CAMERA, TABLE_RANGE

    return prepare(depth=depth, calibration=TABLE_CAMERA.world_calibration(), up=[0, 0, 1],
                   stereo=TABLE_RANGE, task="pick", max_results=3, **more)[0].select()


#: The shelf board over a target (``--shelf``): full extents (m) away from the camera, across
#: and up; the range of its underside's height over the target's top (m; a cupboard's shelf
#: a little above what stands under it); how far its front edge reaches past the target's
#: centre towards the camera (m; the camera, 37 degrees above the table, still sees the
#: object under it).
SHELF = {"extents": (0.30, 0.40, 0.02), "gap": (0.08, 0.20), "front": 0.03}
#: The wall behind a target (``--wall``): full extents (m) away from the camera, across and
#: up, standing on the table; the range of the gap between the target's far side (from the
#: camera) and the wall (m; an object put down near a backsplash).
WALL = {"extents": (0.02, 0.40, 0.30), "gap": (0.02, 0.10)}


def add_board(scene, body: int, scene_name: str, kind: str = "shelf") -> tuple[int, dict]:
    """A static board by object ``body``: a shelf over it (:data:`SHELF`: its underside a
    height over the object's top drawn for ``scene_name``, its long side across the table
    camera's line of sight) or a wall behind it (:data:`WALL`: standing on the table beyond
    the object's far side from the camera, a gap drawn for ``scene_name``); and the
    request's fields for it: the object nearest the object's centre (its bounds' middle), and
    the board as a scene box (a robot knows its furniture; the camera does not see a board
    above its own height)."""
    import zlib

    import numpy as np

    from boxgrasp.teacher.render import TABLE_CAMERA

    p, client = scene.p, scene.client
    low, high = (np.asarray(v) for v in p.getAABB(body, physicsClientId=client))
    centre = (low + high) / 2
    toward = np.asarray(TABLE_CAMERA.eye[:2]) - centre[:2]
    toward /= np.linalg.norm(toward)
    rng = np.random.default_rng(zlib.crc32(f"{kind}:{scene_name}".encode()))
    if kind == "shelf":
        depth, width, thick = SHELF["extents"]
        middle = centre[:2] + toward * (SHELF["front"] - depth / 2)
        z = high[2] + rng.uniform(*SHELF["gap"]) + thick / 2
    else:
        depth, width, thick = WALL["extents"]
        corners = np.array([[x, y] for x in (low[0], high[0]) for y in (low[1], high[1])])
        far = float(((corners - centre[:2]) @ toward).min())  # the far side, along toward
        middle = centre[:2] + toward * (far - rng.uniform(*WALL["gap"]) - depth / 2)
        z = thick / 2
    half = [depth / 2, width / 2, thick / 2]
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    look = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
    yaw = float(np.arctan2(toward[1], toward[0]))
    turn = p.getQuaternionFromEuler([0, 0, yaw])
    board = p.createMultiBody(0, shape, look, basePosition=[*middle, z],
                              baseOrientation=turn, physicsClientId=client)
    box = {"center": [*middle.tolist(), float(z)],
           "rotation": np.reshape(p.getMatrixFromQuaternion(turn), (3, 3)).tolist(),
           "extents": [depth, width, thick]}
    return board, {"segmentation": {"object": "nearest", "object_point": centre.tolist()},
                   "scene_boxes": [box]}


#: The tray a target stands in (``--tray``): its inner side and wall height (m) and its
#: bottom's and walls' thickness (m); a kitchen tray or a shallow bin.
TRAY = {"inner": 0.34, "wall": 0.06, "thick": 0.01}


def drop_in_tray(name: str, seed: int):
    """:func:`~boxgrasp.teacher.render.drop`'s scene with a static tray (:data:`TRAY`)
    centred where the object is dropped, the object in it on its bottom; returns the scene,
    the object's body and the request's fields (the object nearest its centre: the camera
    sees the tray, nothing else is sent)."""
    import numpy as np

    from boxgrasp.teacher.render import drop

    scene, body = drop(name, seed, under=_tray)  # its lowest point 1 cm up: on the bottom
    low, high = (np.asarray(v) for v in scene.p.getAABB(body, physicsClientId=scene.client))
    return scene, body, {"segmentation": {"object": "nearest",
                                          "object_point": ((low + high) / 2).tolist()}}


def _tray(scene, position) -> None:
    """A static tray (:data:`TRAY`: a bottom and four walls) centred at ``position (x, y)``."""
    p, client = scene.p, scene.client
    inner, wall, thick = TRAY["inner"], TRAY["wall"], TRAY["thick"]
    side = inner + 2 * thick
    parts = [((0.0, 0.0, thick / 2), (side / 2, side / 2, thick / 2))]
    for x, y in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        along = (inner + thick) / 2
        half = (thick / 2, side / 2, wall / 2) if x else (side / 2, thick / 2, wall / 2)
        parts.append(((x * along, y * along, thick + wall / 2), half))
    for (dx, dy, z), half in parts:
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        look = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        p.createMultiBody(0, shape, look, basePosition=[position[0] + dx, position[1] + dy, z],
                          physicsClientId=client)


def add_shelf(scene, body: int, scene_name: str) -> tuple[int, dict]:
    """:func:`add_board`'s shelf over object ``body``."""
    return add_board(scene, body, scene_name, "shelf")


def jittered(g, scene: str, k: int, mm: float, deg: float) -> dict:
    """Pre-grasp ``g`` as a robot whose calibration is off would reach it: the ``k``-th
    seeded error of ``scene`` (the same draws whatever the grasp: two trees' grasps meet the
    same errors), the tool centre moved up to ``mm`` millimetres (uniform in a ball) and the
    hand turned up to ``deg`` degrees about it (about a random axis); the stand-off moves
    and turns with it."""
    import zlib

    import numpy as np
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng([zlib.crc32(scene.encode()), k])
    shift = rng.normal(size=3)
    shift *= mm / 1000 * rng.uniform() ** (1 / 3) / np.linalg.norm(shift)
    axis = rng.normal(size=3)
    turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.radians(deg) * rng.uniform())
    position = np.asarray(g.position) + shift
    return {"position": position.tolist(),
            "quaternion": (turn * Rotation.from_quat(g.quaternion)).as_quat().tolist(),
            "approach": turn.apply(g.approach).tolist(),
            "standoff": (position + turn.apply(np.subtract(g.standoff, g.position))).tolist(),
            "preshape": g.preshape, "opening": g.opening}


#: A body the object touches whose top is at most this (m) over the object's lowest point is
#: what it stands on (:func:`crosses`).
STANDS_ON = 0.005


def crosses(scene, hand, body: int, g, steps: int = 20) -> bool:
    """Whether the hand, teleported along pre-grasp ``g``'s way in (from its stand-off to its
    grasp, ``steps`` poses), meets any body but the hand, the object ``body`` and what the
    object stands on: the table, or a body it touches whose top is within
    :data:`STANDS_ON` of its lowest point (a tray's bottom: fingertips that close just over
    it touch it as they touch the table). No physics step: the geometry only."""
    import numpy as np

    p, client = scene.p, scene.client
    p.performCollisionDetection(physicsClientId=client)  # the contacts where things stand
    lowest = p.getAABB(body, physicsClientId=client)[0][2]
    touching = {c[2] for c in p.getContactPoints(body, physicsClientId=client)}
    under = {o for o in touching
             if p.getAABB(o, physicsClientId=client)[1][2] <= lowest + STANDS_ON}
    others = [p.getBodyUniqueId(i, physicsClientId=client)
              for i in range(p.getNumBodies(physicsClientId=client))]
    others = [o for o in others if o not in (hand.body, body, scene.table) and o not in under]
    start, end = np.asarray(g.standoff), np.asarray(g.position)
    for t in np.linspace(0, 1, steps):
        hand.reset(start + t * (end - start), list(g.quaternion), g.preshape, g.opening)
        p.performCollisionDetection(physicsClientId=client)  # the bodies' bounds, updated
        if any(p.getClosestPoints(hand.body, o, 0.0, physicsClientId=client) for o in others):
            return True
    return False


def _scene(job: tuple) -> dict:
    folder, name, seed, settings = job
    import numpy as np
    from against import OLD

    from boxgrasp.plan import prepare
    from boxgrasp.teacher.hands import HANDS, execute
    from boxgrasp.teacher.render import TABLE_CAMERA, drop
    from clients.sim import nearest_object

    sys.path.insert(0, folder)
    trees = {"ref": importlib.import_module(f"{OLD}.plan").prepare, "this": prepare}
    clutter = settings["clutter"]
    tray = settings.get("board") == "tray"
    scene, body, more = drop_in_tray(name, seed) if tray else (*drop(name, seed, clutter), {})
    hand = HANDS["panda"](scene.client)
    record: dict = {"object": name, "seed": seed}
    try:
        state = scene.p.saveState(physicsClientId=scene.client)
        board = None
        if settings.get("board") and not tray:
            board, more = add_board(scene, body, f"{name}:{seed}", settings["board"])
        if settings.get("defaults"):  # the service's own choice of object
            more = {k: v for k, v in more.items() if k != "segmentation"}
        depth = scene.depth_image(TABLE_CAMERA)
        firsts: dict = {}
        for label, plan in trees.items():
            try:
                result = plan_view(plan, depth, **more)
            except Exception as error:  # an InputError: the service's 422, an empty plan
                record[label], record[f"{label}_error"] = "empty", str(error)[:200]
                continue
            if not result.pregrasps:
                record[label] = "empty"
                continue
            # Which rule answered (the force-closure threshold or its fallback): a model whose
            # probabilities sit lower meets the fallback more often. A tree older than the
            # field has none.
            record[f"{label}_rule"] = getattr(result, "quality_rule", None)
            g = result.pregrasps[0]
            # In clutter the service plans for the object it chooses: a grasp counts for the
            # object nearest its target (in the scene as the camera saw it), as the
            # simulated-hand client counts it.
            target = body
            if clutter:
                scene.p.restoreState(state, physicsClientId=scene.client)
                target = nearest_object(scene, g)
            if clutter or board is not None or tray:
                record[f"{label}_crossed"] = crosses(scene, hand, target, g)
            firsts[label] = (g, target)
        if board is not None:  # the grip is measured without it (the way in is, above)
            scene.p.removeBody(board, physicsClientId=scene.client)
        done: dict = {}
        for label, (g, target) in firsts.items():
            key = (tuple(np.round(g.position, 5)), tuple(np.round(g.quaternion, 5)),
                   g.preshape, round(g.opening, 5))
            if key not in done:
                scene.p.restoreState(state, physicsClientId=scene.client)
                code = execute(hand, target, g).code
                held = [code == "lifted"]
                for k in range(settings["count"]):
                    scene.p.restoreState(state, physicsClientId=scene.client)
                    moved = jittered(g, f"{name}:{seed}", k, settings["mm"], settings["deg"])
                    held.append(execute(hand, target, moved).success)
                done[key] = (code, float(np.mean(held)))
            record[label] = done[key][0]
            if settings["count"]:
                record[f"{label}_held"] = done[key][1]
        # The same first grasp: one grasp for both trees, or both plans empty (not one).
        record["same_grasp"] = len(done) == 1 and len(firsts) == 2 or not firsts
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
    ruled = [r for r in records if r.get("ref_rule") or r.get("this_rule")]
    if ruled:
        fallback = {label: sum(r.get(f"{label}_rule") == "fallback" for r in ruled)
                    for label in ("ref", "this")}
        differ = [f"{r['object']} s{r['seed']}" for r in ruled
                  if r.get("ref_rule") != r.get("this_rule")]
        lines.append(f"the fallback answered: ref {fallback['ref']}, this {fallback['this']} "
                     f"of {len(ruled)} planned scenes; the rule differs in {len(differ)}"
                     + (f" ({', '.join(differ[:12])}{', …' if len(differ) > 12 else ''})"
                        if differ else ""))
    crossed = [r for r in records if "ref_crossed" in r or "this_crossed" in r]
    if crossed:
        counts = {label: sum(r.get(f"{label}_crossed", False) for r in crossed)
                  for label in ("ref", "this")}
        lines.append(f"the first grasp's way in passes through another object: ref "
                     f"{counts['ref']}, this {counts['this']} of {len(crossed)} planned scenes")
        clear = {label: sum(r[label] == "lifted" and not r.get(f"{label}_crossed", False)
                            for r in records) for label in ("ref", "this")}
        lines.append(f"lifted, not crossing: ref {clear['ref']}, this {clear['this']} of "
                     f"{len(records)}")
    held = [r for r in records if "ref_held" in r or "this_held" in r]
    if held:
        import numpy as np

        from boxgrasp.teacher.evaluate import mean_interval

        # An empty plan holds nothing; the mean over every scene, intervals over objects.
        values = {label: np.array([r.get(f"{label}_held", 0.0) for r in held])
                  for label in ("ref", "this")}
        groups = np.array([r["object"] for r in held])
        for label, value in values.items():
            mean, low, high = mean_interval(value, np.random.default_rng(0), groups=groups)
            lines.append(f"{label:>4}: first grasp held under jitter {100 * mean:.1f} % "
                         f"({100 * low:.1f}-{100 * high:.1f} over objects)")
        mean, low, high = mean_interval(values["this"] - values["ref"],
                                        np.random.default_rng(0), groups=groups)
        lines.append(f"this - ref under jitter: {100 * mean:+.1f} points "
                     f"({100 * low:+.1f}, {100 * high:+.1f} over objects; {len(held)} scenes)")
    per: dict[str, list[int]] = collections.defaultdict(lambda: [0, 0, 0])
    for r in records:
        row = per[r["object"]]
        row[0] += r["ref"] == "lifted"
        row[1] += r["this"] == "lifted"
        row[2] += 1
    lines += [f"  {name}: {a} -> {b} of {n}" for name, (a, b, n) in per.items() if a != b]
    return "\n".join(lines)


def main() -> None:
    from boxgrasp.teacher.dataset import SCENE_TIMEOUT

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("ref", help="the commit to compare with (e.g. HEAD~3)")
    parser.add_argument("--objects", default="sim-validation",
                        help="a group, a household/<name> or random/<nnn> list, or a folder")
    parser.add_argument("--seeds", type=int, nargs=2, default=(0, 10), metavar=("FIRST", "END"))
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--jitter", type=int, default=0, metavar="K",
                        help="also execute each first pre-grasp K times more, each off by a "
                             "seeded calibration error (--jitter-mm, --jitter-deg), and "
                             "report the share that held: a graded outcome per scene")
    parser.add_argument("--jitter-mm", type=float, default=3.0)
    parser.add_argument("--jitter-deg", type=float, default=3.0)
    parser.add_argument("--clutter", type=int, default=0, metavar="N",
                        help="N other objects around each target (and whether each first "
                             "pre-grasp's way in passes through one)")
    parser.add_argument("--shelf", action="store_true",
                        help="a shelf board over each target (add_shelf): the camera sees it, "
                             "and each first pre-grasp's way in is tested against it")
    parser.add_argument("--wall", action="store_true",
                        help="a wall behind each target (add_board), as --shelf tests a shelf")
    parser.add_argument("--tray", action="store_true",
                        help="each target in a tray (drop_in_tray), seen by the camera; the "
                             "way in tested against it, the grasp executed in it")
    parser.add_argument("--defaults", action="store_true",
                        help="with --shelf, --wall or --tray: send no segmentation fields (the "
                             "object nearest the target), the service's default choice")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--timeout", type=float, default=SCENE_TIMEOUT,
                        help="seconds one scene may take before its worker is stopped (it is "
                             "listed as unfinished and not written: a rerun tries it again)")
    args = parser.parse_args()
    from against import export

    from boxgrasp.teacher.dataset import supervise
    from boxgrasp.teacher.objects import resolve

    records = []
    if args.out and args.out.exists():
        records = [json.loads(line) for line in args.out.read_text().splitlines() if line]
    done = {(r["object"], r["seed"]) for r in records}
    jobs = [(n, s) for n in resolve(args.objects) for s in range(*args.seeds)
            if (n, s) not in done]
    settings = {"count": args.jitter, "mm": args.jitter_mm, "deg": args.jitter_deg,
                "clutter": args.clutter, "defaults": args.defaults,
                "board": ("shelf" if args.shelf else "wall" if args.wall
                          else "tray" if args.tray else None)}
    unfinished = []
    with tempfile.TemporaryDirectory() as folder:
        export(args.ref, Path(folder))
        sys.modules.pop("boxgrasp_against", None)
        # Supervised workers: a scene that hangs, raises or kills its worker is listed, not
        # written (a rerun with --out tries it again), and the others go on.
        for job, status, result in supervise([(folder, n, s, settings) for n, s in jobs], _scene,
                                             args.jobs, args.timeout):
            if status != "done":
                unfinished.append(f"{job[1]} seed {job[2]}: {status} ({str(result)[:200]})")
                continue
            records.append(result)
            if args.out:
                with args.out.open("a") as out:
                    out.write(json.dumps(result) + "\n")
    print(summary(records))
    for line in unfinished:
        print(f"unfinished: {line}")
    sys.exit(1 if unfinished else 0)


if __name__ == "__main__":
    main()
