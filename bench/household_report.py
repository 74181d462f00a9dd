"""The per-object table of a household run: what `boxgrasp-sim eval --json` wrote for the depth
input (all methods), the object's own cloud and the camera's whole cloud, and what
`python -m boxgrasp.teacher.search` found for the failed trials. Prints Markdown: one row per
object (the trials that are infeasible — the independent search on the true geometry lifts
nothing — in bold when all are; success and first try of the defaults, empty plans and how
many of them had a grasp that holds, the first tries' failure classes, the other inputs and
methods), the totals, and
the pooled first-try rates with 95 % bootstrap intervals over objects (whole objects resampled
with their trials).

    python bench/household_report.py bench/results/household_validation [--only a,b]

reads ``<prefix>.json``, ``<prefix>_object.json``, ``<prefix>_cloud.json`` and
``<prefix>_feasibility.json`` (those that exist).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np


def first(trial: dict) -> bool:
    return bool(trial["outcomes"]) and trial["outcomes"][0]["success"]


def short(name: str) -> str:
    """An object's name in the table: a URDF by its folder (``data/scanned/milk/model.urdf``:
    ``milk``), a named one without its group (``household/mug``: ``mug``)."""
    if name.endswith(".urdf"):
        return Path(name).parent.name if Path(name).stem == "model" else Path(name).stem
    return name.split("/", 1)[-1]


#: ``--only``'s help, this script's and ``confirmation_criteria.py``'s.
ONLY_HELP = "comma-separated object names as the table gives them: only these objects"


def name_set(text: str) -> set[str]:
    """``--only``'s names."""
    return set(filter(None, (n.strip() for n in text.split(","))))


def load(path: Path) -> list[dict]:
    return json.loads(path.read_text())["trials"] if path.exists() else []


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("prefix", type=Path)
    parser.add_argument("--only", type=name_set, default=None, help=ONLY_HELP)
    args = parser.parse_args()
    prefix = args.prefix
    by: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for suffix, tag in (("", None), ("_object", "object cloud"), ("_cloud", "camera cloud")):
        for t in load(prefix.with_name(prefix.name + suffix + ".json")):
            if tag and t["method"] != "boxgrasp":
                continue  # the other inputs' columns are the defaults'
            if args.only is not None and short(t["object"]) not in args.only:
                continue
            by[t["object"]][tag or t["method"]].append(t)
    feasible: dict[tuple, bool] = defaultdict(bool)
    path = prefix.with_name(prefix.name + "_feasibility.json")
    searches = json.loads(path.read_text())["searches"] if path.exists() else []
    # Infeasible as the issue defines it: a failed trial whose independent search (on the
    # true geometry) lifts nothing.
    lifted: dict[tuple, bool] = defaultdict(bool)
    for s in searches:
        feasible[(s["name"], s["seed"])] |= s["feasible"]
        if s.get("how") == "independent":
            lifted[(s["name"], s["seed"])] |= s["feasible"]
    searched = {(s["name"], s["seed"]) for s in searches}
    names = sorted(by)
    others = [k for k in ("object cloud", "camera cloud", "backup", "largest_box", "by_vol",
                          "paper_rule", "random", "centroid", "root_box")
              if any(by[n][k] for n in names)]
    print("| object | infeasible trials | success | first try | empty (a grasp holds) | "
          "first-try failures | " + " | ".join(f"{k} 1st" for k in others) + " |")
    print("|---" * (6 + len(others)) + "|")
    totals = Counter()
    for name in names:
        trials = by[name]["boxgrasp"]
        empty = [t for t in trials if not t["outcomes"]]
        holds = sum(feasible[(name, t["seed"])] for t in empty)
        unknown = sum((name, t["seed"]) not in searched for t in empty)
        fails = Counter(t["outcomes"][0]["code"] for t in trials
                        if t["outcomes"] and not t["outcomes"][0]["success"])
        hopeless = sum((name, t["seed"]) in lifted and not lifted[(name, t["seed"])]
                       for t in trials)
        marked = f"**{hopeless}/{len(trials)}**" if hopeless == len(trials) else (
            f"{hopeless}/{len(trials)}" if hopeless else "–")
        row = [short(name), marked, f"{sum(t['success'] for t in trials)}/{len(trials)}",
               f"{sum(map(first, trials))}/{len(trials)}",
               f"{len(empty)} ({holds}{', ' + str(unknown) + ' not searched' if unknown else ''})",
               ", ".join(f"{k} {v}" for k, v in fails.most_common()) or "–"]
        row += [f"{sum(map(first, by[name][k]))}/{len(by[name][k])}" for k in others]
        print("| " + " | ".join(row) + " |")
        totals["n"] += len(trials)
        totals["infeasible"] += hopeless
        totals["infeasible objects"] += hopeless == len(trials)
        totals["success"] += sum(t["success"] for t in trials)
        totals["empty"] += len(empty)
        totals["holds"] += holds
        for k in ("boxgrasp", *others):
            totals[k] += sum(map(first, by[name][k]))
            totals[k + " n"] += len(by[name][k])
    n = totals["n"]
    print(f"| **all ({len(names)} objects)** | {totals['infeasible']} "
          f"({totals['infeasible objects']} objects) | {totals['success']}/{n} | "
          f"{totals['boxgrasp']}/{n} | {totals['empty']} ({totals['holds']}) | | "
          + " | ".join(f"{totals[k]}/{totals[k + ' n']}" for k in others) + " |")
    print()
    rng = np.random.default_rng(0)
    draws = rng.integers(0, len(names), (10_000, len(names)))
    for key in ("boxgrasp", *others):
        hits = np.array([sum(map(first, by[name][key])) for name in names])
        count = np.array([len(by[name][key]) for name in names])
        if not count.sum():
            continue
        rates = hits[draws].sum(axis=1) / np.maximum(count[draws].sum(axis=1), 1)
        low, high = np.percentile(rates, [2.5, 97.5])
        print(f"- {key}: first try {hits.sum() / count.sum():.1%} (95 % interval over objects "
              f"{low:.1%}–{high:.1%})")


if __name__ == "__main__":
    main()
