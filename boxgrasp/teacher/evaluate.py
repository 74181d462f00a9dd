"""Evaluate quality models on the validation scenes (held-out random_urdfs objects, whose number
ends in 0): force-closure and success ROC-AUC over every labelled row, and — per pre-shape,
among the hypotheses the default plan's heuristics offer in each scene (``offered``), and
among every hypothesis the hand can reach there (``reachable``) — the lift-and-shake
success of the one the network ranks first (the paper's rule: drop force closure < 0.5, rank by
vol; and ranked by predicted success), of a random one, and of the best one in hindsight; the
first choice's gain over random per scene with a 95 % bootstrap interval over scenes and one
over objects (whole objects resampled with their scenes), and the share of the oracle's gain it
captures.

    python -m boxgrasp.teacher.evaluate --data data/teacher --model boxgrasp/data/quality.npz
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import rankdata

from boxgrasp.quality import QualityModel
from boxgrasp.ranking import CONTEXT
from boxgrasp.teacher.dataset import PRESHAPES, load, stored_scenes


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve by the rank statistic (ties get their mean rank)."""
    labels = labels.astype(bool)
    positives, negatives = labels.sum(), (~labels).sum()
    if not positives or not negatives:
        return float("nan")
    ranks = rankdata(scores)
    return float((ranks[labels].sum() - positives * (positives + 1) / 2) / (positives * negatives))


def _scores(model: QualityModel, data: dict) -> dict[str, np.ndarray]:
    """Each row's scores under its own pre-shape."""
    out: dict[str, np.ndarray] = {}
    for index, preshape in enumerate(PRESHAPES):
        rows = data["preshape"] == index
        for key, value in model.predict(data["features"][rows], preshape,
                                        context=data["context"][rows], names=CONTEXT).items():
            out.setdefault(key, np.zeros(len(rows)))[rows] = value
    return out


#: What :func:`planner_choices` gives a scene whose plan is empty.
EMPTY = -1.0
#: The planners :func:`planner_choices` scores: the shipped defaults (where the threshold leaves
#: no box anything, the task's first box answers below it), and the paper's strict rule.
PLANNERS = {"planner": {}, "planner_strict": {"filters": {"quality": {"fallback": False}}}}


def _planner_choice(job: tuple[str, int, str, str]) -> dict[str, dict[str, float]]:
    """For each of :data:`PLANNERS`, the label of its first pre-grasp per pre-shape in one
    scene (re-rendered from its seed, so the planner sees the same depth image the teacher
    did), found among the scene's labelled rows by its features; :data:`EMPTY` for an empty
    plan (a miss), NaN when no labelled row matches (the scene was labelled by another
    version of the planner)."""
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from boxgrasp.errors import InputError
    from boxgrasp.plan import prepare
    from boxgrasp.teacher.dataset import scene_request
    from boxgrasp.teacher.render import drop

    name, seed, path, hand = job
    scene, _ = drop(name, seed)
    try:
        request = scene_request(scene, hand)
    finally:
        scene.close()
    with np.load(path) as stored:
        features, preshapes, success = (stored[k] for k in ("features", "preshape", "success"))
    try:
        prepared = prepare(**request)[0]
    except InputError:
        return {name: dict.fromkeys(PRESHAPES, EMPTY) for name in PLANNERS}
    out: dict[str, dict[str, float]] = {name: {} for name in PLANNERS}
    for (name, changes), (index, preshape) in itertools.product(PLANNERS.items(),
                                                                enumerate(PRESHAPES)):
        plan = prepared.select(preshape=preshape, **changes)
        if not plan.pregrasps:
            out[name][preshape] = EMPTY
            continue
        match = np.flatnonzero((preshapes == index)
                               & np.isclose(features, plan._features[0], atol=1e-9).all(axis=1))
        out[name][preshape] = float(success[match[0]]) if len(match) else float("nan")
    return out


def planner_choices(data_dir: Path, workers: int = 1, validation: bool | None = True
                    ) -> dict[int, dict[str, dict[str, float]]]:
    """:func:`_planner_choice` for every scene of ``data_dir`` (``validation``: only, or none
    of, the held-out objects'), keyed by the scene index that
    :func:`~boxgrasp.teacher.dataset.load` gives it."""
    import multiprocessing as mp

    marker = data_dir / "hand.txt"  # the hand the directory's data was labelled with
    hand = marker.read_text().strip() if marker.exists() else "panda"
    scenes = list(stored_scenes(data_dir, validation=validation))
    jobs = [(name, seed, str(path), hand) for _, path, name, seed in scenes]
    if workers > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            answers = pool.map(_planner_choice, jobs, chunksize=4)
    else:
        answers = [_planner_choice(job) for job in jobs]
    return {index: answer for (index, *_), answer in zip(scenes, answers, strict=True)}


def evaluate(data_dir: Path, model: QualityModel, *, validation: bool = True,
             seed: int = 0, planner: dict[int, dict[str, dict[str, float]]] | None = None
             ) -> dict:
    """The figures above for ``model``; with ``planner`` (:func:`planner_choices`, the
    shipped planner's own first pre-grasps) also, for each of :data:`PLANNERS`,
    ``top1_<name>``: the success of what that planner answers first, where an empty plan is
    a miss, its gain over random (keys ``<name>_gain…``), ``<name>_empty`` and
    ``<name>_unmatched``."""
    data = load(data_dir, validation=validation)
    if not len(data["success"]):
        raise ValueError(f"{data_dir} holds no {'validation ' if validation else ''}scenes")
    scores = _scores(model, data)
    result = {"model": model.version, "scenes": int(len(np.unique(data["scene"]))),
              "grasps": int(len(data["success"])),
              "fc_roc_auc": roc_auc(scores["force_closure"], data["force_closure"])}
    if "success" in scores:
        result["success_roc_auc"] = roc_auc(scores["success"], data["success"])
    rng = np.random.default_rng(seed)
    for (index, preshape), among in itertools.product(enumerate(PRESHAPES),
                                                      ("offered", "reachable")):
        picks: dict[str, list[float]] = {"top1_vol": [], "random": [], "oracle": []}
        objects: list[str] = []
        if "success" in scores:
            picks["top1_success"] = []
        answers: dict[str, list[float]] = {name: [] for name in PLANNERS}
        offered = data["pool"] if among == "offered" else np.ones(len(data["pool"]), bool)
        for scene in np.unique(data["scene"]):
            pool = np.flatnonzero((data["scene"] == scene) & offered
                                  & (data["preshape"] == index))
            if not len(pool):
                continue
            closure = pool[scores["force_closure"][pool] >= 0.5]
            kept = closure if len(closure) else pool
            picks["top1_vol"].append(data["success"][kept[np.argmax(scores["vol"][kept])]])
            if "success" in scores:
                picks["top1_success"].append(
                    data["success"][pool[np.argmax(scores["success"][pool])]])
            if among == "offered" and planner is not None:
                for name in PLANNERS:
                    answers[name].append(planner[int(scene)][name][preshape])
            picks["random"].append(data["success"][pool].mean())  # a random pick's expectation
            picks["oracle"].append(data["success"][pool].max())
            objects.append(data["object"][pool[0]])
        key = preshape if among == "offered" else f"{preshape}_reachable"
        random, oracle, groups = (np.array(v) for v in (picks["random"], picks["oracle"],
                                                          objects))
        result[key] = {"scenes": len(oracle), "objects": len(set(objects)),
                       **{k: float(np.mean(v)) if v else float("nan")
                          for k, v in picks.items()},
                       **_margin(np.array(picks["top1_vol"]), random, oracle, rng,
                                 groups=groups)}
        if "top1_success" in picks:
            result[key].update(_margin(np.array(picks["top1_success"]), random, oracle, rng,
                                       prefix="success_", groups=groups))
        for name, given in answers.items():
            if not given:
                continue
            answer = np.array(given)
            known = ~np.isnan(answer)  # scenes labelled by another planner are left out
            top1 = np.maximum(answer[known], 0.0)  # an empty plan is a miss
            result[key].update({f"top1_{name}": float(top1.mean()),
                                f"{name}_empty": int((answer == EMPTY).sum()),
                                f"{name}_unmatched": int((~known).sum())})
            result[key].update(_margin(top1, random[known], oracle[known], rng,
                                       prefix=f"{name}_", groups=groups[known]))
    return result


def mean_interval(values: np.ndarray, rng: np.random.Generator, resamples: int = 2000,
                  groups: np.ndarray | None = None) -> tuple[float, float, float]:
    """The mean of ``values (n,)`` and its 95 % bootstrap interval (percentiles of the means
    of ``resamples`` resamplings with replacement). With ``groups (n,)`` (e.g. each scene's
    object) whole groups are resampled, so values that share a group are not counted as
    independent: the honest interval when a few objects give many scenes each."""
    values = np.asarray(values, float)
    if groups is None:
        means = values[rng.integers(0, len(values), (resamples, len(values)))].mean(axis=1)
    else:
        _, group = np.unique(groups, return_inverse=True)
        sums = np.bincount(group, values)
        counts = np.bincount(group).astype(float)
        draws = rng.integers(0, len(sums), (resamples, len(sums)))
        means = sums[draws].sum(axis=1) / counts[draws].sum(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(values.mean()), float(low), float(high)


def _margin(top1: np.ndarray, random: np.ndarray, oracle: np.ndarray, rng,
            prefix: str = "", groups: np.ndarray | None = None) -> dict[str, float]:
    """How much the first choice beats a random one, per scene: the mean gain with a 95 %
    bootstrap interval over scenes (``gain_low`` > 0: clearly better) and, with ``groups``
    (each scene's object), over objects (``gain_low_objects``, ``gain_high_objects``), and the
    share of the oracle's gain over random that it captures; keys start with ``prefix``."""
    if not len(top1):
        return {}
    gain, low, high = mean_interval(top1 - random, rng)
    possible = float((oracle - random).mean())
    out = {f"{prefix}gain": gain, f"{prefix}gain_low": low, f"{prefix}gain_high": high,
           f"{prefix}gain_captured": gain / possible if possible > 0 else float("nan")}
    if groups is not None:
        _, low, high = mean_interval(top1 - random, rng, groups=groups)
        out.update({f"{prefix}gain_low_objects": low, f"{prefix}gain_high_objects": high})
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("data/teacher"))
    parser.add_argument("--model", type=Path, nargs="+", default=[Path("quality.npz")])
    parser.add_argument("--json", type=Path)
    parser.add_argument("--planner", action="store_true",
                        help="also re-plan every scene with the shipped planner's defaults and "
                             "score its first pre-grasp (an empty plan is a miss)")
    parser.add_argument("--workers", type=int, default=1, help="processes for --planner")
    args = parser.parse_args(argv)
    choices = planner_choices(args.data, args.workers) if args.planner else None
    results = [evaluate(args.data, QualityModel.load(path), planner=choices)
               for path in args.model]
    print(f"{'model':>20} {'preshape, pool':>17} {'fc AUC':>7} {'succ AUC':>8} {'top1 vol':>8} "
          f"{'top1 succ':>9} {'random':>7} {'oracle':>7} {'gain, vol (95 % CI)':>23} "
          f"{'CI by object':>17} {'gain, succ (95 % CI)':>23} {'scenes':>6} {'objects':>7}")

    def interval(row: dict, prefix: str) -> str:
        if f"{prefix}gain" not in row:
            return ""
        return (f"{row[prefix + 'gain']:+.1%} ({row[prefix + 'gain_low']:+.1%}, "
                f"{row[prefix + 'gain_high']:+.1%})")

    def by_object(row: dict, prefix: str = "") -> str:
        if f"{prefix}gain_low_objects" not in row:
            return ""
        return (f"({row[prefix + 'gain_low_objects']:+.1%}, "
                f"{row[prefix + 'gain_high_objects']:+.1%})")

    for r in results:
        for preshape in (*PRESHAPES, *(f"{p}_reachable" for p in PRESHAPES)):
            row = r[preshape]
            print(f"{r['model']:>20} {preshape:>17} {r['fc_roc_auc']:>7.3f} "
                  f"{r.get('success_roc_auc', float('nan')):>8.3f} {row['top1_vol']:>8.1%} "
                  f"{row.get('top1_success', float('nan')):>9.1%} {row['random']:>7.1%} "
                  f"{row['oracle']:>7.1%} {interval(row, ''):>23} {by_object(row):>17} "
                  f"{interval(row, 'success_'):>23} {row['scenes']:>6} {row['objects']:>7}")
            for name in PLANNERS:
                if f"{name}_gain" not in row:
                    continue
                print(f"{'':>20} {name.replace('_', ', '):>17} {'':>7} {'':>8} "
                      f"{row['top1_' + name]:>8.1%} {'':>9} {'':>7} {'':>7} "
                      f"{interval(row, name + '_'):>23} {by_object(row, name + '_'):>17} "
                      f"{row[name + '_empty']} empty plans, {row[name + '_unmatched']} scenes "
                      "unmatched")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
