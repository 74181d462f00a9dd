"""Evaluate a quality model on the validation scenes (held-out random_urdfs objects, whose
number ends in 0): force-closure ROC-AUC, and the lift-and-shake success of the hypothesis the
network ranks first, of a random surviving hypothesis, and of the best one in hindsight.

    python -m boxgrasp.teacher.evaluate --data data/teacher --model boxgrasp/data/quality.npz
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from boxgrasp.quality import QualityModel
from boxgrasp.teacher.dataset import load


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve by the rank statistic (ties get their mean rank)."""
    labels = labels.astype(bool)
    positives, negatives = labels.sum(), (~labels).sum()
    if not positives or not negatives:
        return float("nan")
    order = np.argsort(scores, kind="stable")
    ranks = np.empty(len(scores))
    ranks[order] = np.arange(1, len(scores) + 1)
    for value in np.unique(scores):  # mean rank for ties
        tied = scores == value
        ranks[tied] = ranks[tied].mean()
    return float((ranks[labels].sum() - positives * (positives + 1) / 2) / (positives * negatives))


def evaluate(data_dir: Path, model: QualityModel, *, validation: bool = True,
             seed: int = 0) -> dict:
    data = load(data_dir, validation=validation)
    if not len(data["success"]):
        raise ValueError(f"{data_dir} holds no {'validation ' if validation else ''}scenes")
    scores = model.predict(data["features"])
    rng = np.random.default_rng(seed)
    top, chance, oracle = [], [], []
    for scene in np.unique(data["scene"]):
        rows = np.flatnonzero(data["scene"] == scene)
        closure = rows[scores["force_closure"][rows] >= 0.5]
        pool = closure if len(closure) else rows  # the paper: drop fc < 0.5, rank by vol
        top.append(data["success"][pool[np.argmax(scores["vol"][pool])]])
        chance.append(data["success"][rng.choice(rows)])
        oracle.append(data["success"][rows].max())
    return {"scenes": int(len(top)), "grasps": int(len(data["success"])),
            "fc_roc_auc": roc_auc(scores["force_closure"], data["force_closure"]),
            "top1_success": float(np.mean(top)), "random_success": float(np.mean(chance)),
            "oracle_success": float(np.mean(oracle))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("data/teacher"))
    parser.add_argument("--model", type=Path, default=Path("quality.npz"))
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    result = evaluate(args.data, QualityModel.load(args.model))
    for key, value in result.items():
        print(f"{key:>16}: {value}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
