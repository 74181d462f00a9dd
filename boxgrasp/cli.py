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
from boxgrasp.points import preprocess

#: A single-view cloud of pybullet_data's duck (86,000 points, metres, z up), shipped.
SAMPLE = Path(__file__).resolve().parent / "data" / "duck_view.npy"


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="boxgrasp", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    dec = commands.add_parser("decompose", help="approximate a point cloud by boxes")
    dec.add_argument("cloud", nargs="?",
                     help=f"a .npy/.xyz/.txt/.csv cloud (default: the shipped {SAMPLE.name})")
    dec.add_argument("--gain", type=float, default=GAIN, help="volume-gain threshold (0.93)")
    dec.add_argument("--scope", choices=("decomposition", "box"), default="decomposition")
    dec.add_argument("--json", action="store_true", help="print the result as JSON")
    dec.set_defaults(run=cmd_decompose)
    args = parser.parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
