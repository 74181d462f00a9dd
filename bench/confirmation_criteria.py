"""The pre-registered criteria of ``household_confirmation.md``, computed from its runs.

    python bench/confirmation_criteria.py bench/results/household_confirmation [--only a,b]

Reads ``<prefix>.json`` (depth: boxgrasp, centroid, random), ``<prefix>_object.json`` (the
object's own points) and ``<prefix>_feasibility.json`` (the searches). A trial is infeasible
when the independent search found no grasp that holds in its scene (as written); the first-try
rate is also given counting a trial feasible when either search found one. Intervals: 95 %
bootstrap over objects (:func:`boxgrasp.teacher.evaluate.mean_interval`, seed 0).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent.parent))
sys.path.insert(0, str(Path(__file__).parent))
from household_report import ONLY_HELP, name_set, short  # noqa: E402

from boxgrasp.teacher.evaluate import mean_interval  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("prefix", type=Path)
    parser.add_argument("--only", type=name_set, default=None, help=ONLY_HELP)
    args = parser.parse_args()
    prefix = args.prefix
    read = lambda suffix: json.loads(prefix.with_name(prefix.name + suffix).read_text())  # noqa: E731
    by = {(t["method"], t["object"], t["seed"]): t for t in read(".json")["trials"]}
    by |= {("object", t["object"], t["seed"]): t for t in read("_object.json")["trials"]}
    if args.only is not None:
        by = {k: t for k, t in by.items() if short(k[1]) in args.only}
    independent, exhaustive = {}, {}
    for s in read("_feasibility.json")["searches"]:
        (independent if s["how"] == "independent" else exhaustive)[(s["name"], s["seed"])] = (
            s["feasible"])
    scenes = sorted({(o, s) for m, o, s in by if m == "boxgrasp"})
    objects = sorted({o for o, _ in scenes})

    def first(method, scene):
        t = by[(method, *scene)]
        return bool(t["outcomes"] and t["outcomes"][0]["success"])

    def interval(values, kept):
        groups = np.array([objects.index(o) for o, _ in kept])
        return [round(100 * x, 1) for x in mean_interval(np.asarray(values, float),
                                                          np.random.default_rng(0), groups=groups)]

    for label, feasible in (
            ("as written (infeasible: the independent search finds nothing)",
             lambda k: independent.get(k, True)),
            ("either search finds a grasp", lambda k: independent.get(k, True) or exhaustive.get(k,
                                                                                        False))):
        kept = [k for k in scenes if feasible(k)]
        depth = [first("boxgrasp", k) for k in kept]
        print(f"{label}: {len(scenes) - len(kept)} trials left out")
        print(f"  1. first try {100 * np.mean(depth):.1f} % ({sum(depth)} of {len(kept)}); "
              f"mean and interval over objects {interval(depth, kept)}")
        for method in ("centroid", "random"):
            d = np.array(depth, float) - [first(method, k) for k in kept]
            print(f"  2. boxgrasp - {method}: {interval(d, kept)}")
        d = np.array([first("object", k) for k in kept], float) - depth
        print(f"  3. object cloud - depth: {interval(d, kept)}")
    empty = [k for k in scenes if not by[("boxgrasp", *k)]["outcomes"]]
    holds = [k for k in empty if independent.get(k) or exhaustive.get(k)]
    print(f"4. empty plans {len(empty)}; a grasp holds in {len(holds)} "
          f"({100 * len(holds) / len(scenes):.1f} % of {len(scenes)} trials): {holds}")


if __name__ == "__main__":
    main()
