"""The ``boxgrasp`` command line."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from boxgrasp.decompose import GAIN, Decomposition, decompose
from boxgrasp.errors import InputError
from boxgrasp.plan import plan
from boxgrasp.points import preprocess

#: A single-view cloud of pybullet_data's duck (86,000 points, metres, z up), shipped.
SAMPLE = Path(__file__).resolve().parent / "data" / "duck_view.npy"
#: Where the sample's camera was (the viewpoint of the visibility filter).
SAMPLE_CAMERA = [0.35, -0.25, 0.35]


def load_points(path: Path) -> np.ndarray:
    """An ``(N, 3)`` cloud from ``.npy`` or whitespace/comma separated text (``.xyz``, ``.txt``,
    ``.csv``: the first three columns)."""
    if path.suffix == ".npy":
        return np.load(path, allow_pickle=False)
    delimiter = "," if path.suffix == ".csv" else None
    return np.loadtxt(path, delimiter=delimiter, usecols=(0, 1, 2), ndmin=2)


def summary(result: Decomposition, clean_ms: float, decompose_ms: float, report) -> dict:
    return {
        "points": {"input": report.input, "nonfinite": report.nonfinite,
                   "dropped_as_noise": len(result.dropped)},
        "gain": result.gain,
        "scope": result.scope,
        "min_points": result.min_points,
        "boxes": [
            {"id": i, "node": p.node, "points": p.count, **p.box.to_dict(),
             "volume": p.box.volume}
            for i, p in enumerate(result.boxes)
        ],
        "decomposition": [
            {"step": s.index, "node": s.node, "points": s.points, "code": s.code,
             "accepted": s.accepted, "gain": s.gain, "lookahead_gain": s.lookahead_gain,
             "children": list(s.children), "dropped": s.dropped, "reason": s.reason}
            for s in result.steps
        ],
        "timings_ms": {"clean": clean_ms, "decompose": decompose_ms},
    }


def cmd_decompose(args: argparse.Namespace) -> int:
    path = Path(args.cloud) if args.cloud else SAMPLE
    try:
        raw = load_points(path)
        start = time.perf_counter()
        points, report = preprocess(raw)
        clean_ms = (time.perf_counter() - start) * 1e3
        start = time.perf_counter()
        result = decompose(points, args.gain, scope=args.scope)
        decompose_ms = (time.perf_counter() - start) * 1e3
    except (OSError, ValueError) as error:  # InputError is a ValueError
        field = f" ({error.field})" if isinstance(error, InputError) else ""
        print(f"boxgrasp: {path}{field}: {error}", file=sys.stderr)
        return 2
    data = summary(result, clean_ms, decompose_ms, report)
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    print(f"{path.name}: {report.input} points, {len(result.boxes)} boxes, "
          f"{result.tries} tries, {decompose_ms:.1f} ms")
    for box in data["boxes"]:
        extents = ", ".join(f"{e * 100:.1f}" for e in box["extents"])
        print(f"  box {box['id']}: {box['points']} points, extents [{extents}] cm")
    for step in data["decomposition"]:
        print(f"  step {step['step']} (box node {step['node']}): {step['reason']}")
    return 0


def _vector(text: str) -> list[float]:
    values = [float(v) for v in text.split(",")]
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected x,y,z, got {text!r}")
    return values


def cmd_plan(args: argparse.Namespace) -> int:
    path = Path(args.cloud) if args.cloud else SAMPLE
    options = {"task": args.task, "viewpoint": args.viewpoint, "gain": args.gain,
               "max_results": args.max_results}
    if args.up is not None:
        options["up"] = args.up
    if args.max_opening is not None:
        options["hand"] = {"max_opening": args.max_opening}
    try:
        result = plan(load_points(path), **options)
    except (OSError, ValueError) as error:
        field = f" ({error.field})" if isinstance(error, InputError) else ""
        print(f"boxgrasp: {path}{field}: {error}", file=sys.stderr)
        return 2
    if args.json:
        print(result.model_dump_json(indent=2))
        return 0
    print(f"{path.name}: {result.points['used']} points, {len(result.boxes)} boxes, "
          f"{result.timings['total']:.1f} ms")
    print("  " + " -> ".join(f"{s.kept} after {s.name}" for s in result.stages))
    for g in result.pregrasps:
        print(f"  #{g.rank}: box {g.box} face {g.face} {g.orientation_deg}° {g.preshape}, "
              f"width {g.width * 100:.1f} cm, score {g.scores.geometric:.3f}, "
              f"position {[round(v, 3) for v in g.position]}")
    if result.explanation:
        print(f"  {result.explanation}")
    return 0


def build_parser() -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    """The ``boxgrasp`` parser and its subcommands (the service adds ``serve`` to it:
    :func:`service.main.cli`, the console script; the method does not know the service)."""
    parser = argparse.ArgumentParser(prog="boxgrasp", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    dec = commands.add_parser("decompose", help="approximate a point cloud by boxes")
    dec.add_argument("cloud", nargs="?",
                     help=f"a .npy/.xyz/.txt/.csv cloud (default: the shipped {SAMPLE.name})")
    dec.add_argument("--gain", type=float, default=GAIN, help="volume-gain threshold (0.93)")
    dec.add_argument("--scope", choices=("decomposition", "box"), default="decomposition")
    dec.add_argument("--json", action="store_true", help="print the result as JSON")
    dec.set_defaults(run=cmd_decompose)
    pln = commands.add_parser("plan", help="plan pre-grasps for a point cloud")
    pln.add_argument("cloud", nargs="?",
                     help=f"a .npy/.xyz/.txt/.csv cloud (default: the shipped {SAMPLE.name})")
    pln.add_argument("--task", default="pick", choices=("pick", "show", "push", "handover",
                                                        "place"))
    pln.add_argument("--viewpoint", type=_vector, default=SAMPLE_CAMERA,
                     help="camera position x,y,z (default: the sample's camera)")
    pln.add_argument("--up", type=_vector, default=[0.0, 0.0, 1.0],
                     help="direction against gravity x,y,z (default 0,0,1)")
    pln.add_argument("--max-opening", type=float, help="the hand's widest opening, m")
    pln.add_argument("--gain", type=float, default=GAIN)
    pln.add_argument("--max-results", type=int, default=5)
    pln.add_argument("--json", action="store_true", help="print the plan as JSON")
    pln.set_defaults(run=cmd_plan)
    return parser, commands


def main(argv: list[str] | None = None) -> int:
    """``decompose`` and ``plan`` (the console script ``boxgrasp`` adds ``serve``)."""
    parser, _ = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
