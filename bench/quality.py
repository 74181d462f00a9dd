"""Benchmark: the learned quality's batched inference for 100 hypotheses, next to the geometric
score of the same 100 hypotheses (the ranking it replaces) and to one whole selection on 3
boxes, in the same run.

    python bench/quality.py            # prints a table; --json PATH also writes the figures

Target (issue 4): inference for 100 hypotheses <= 1 ms.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _timing import interleaved, report  # noqa: E402, I001  (one thread, before numpy)
import numpy as np  # noqa: E402
from plan import scattered_boxes  # noqa: E402

from boxgrasp.filters import Context  # noqa: E402
from boxgrasp.hypotheses import generate  # noqa: E402
from boxgrasp.plan import parse_request, select  # noqa: E402
from boxgrasp.projection import face_grids, features  # noqa: E402
from boxgrasp.quality import shipped  # noqa: E402
from boxgrasp.ranking import CONTEXT, context_features, geometric_scores  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    model = shipped()
    if model is None:
        sys.exit("no shipped model: train one first (see the README)")
    points, decomposition = scattered_boxes(5)
    boxes = [part.box for part in decomposition.boxes]
    request = parse_request(viewpoint=[0.6, 0.4, 0.6], up=[0, 0, 1])
    h = generate(boxes, finger_length=request.hand.finger_length)
    which = np.arange(100)  # 100 of the 120 hypotheses of 5 boxes
    grids = {b: face_grids(boxes[b], points[decomposition.boxes[b].indices])
             for b in range(len(boxes))}
    rows = features(h, which, grids, boxes)
    context = Context(boxes, request.hand, request.filters, np.asarray(request.viewpoint),
                      np.array([0, 0, 1.0]), None, [])
    three, few = scattered_boxes(3)
    times = interleaved({
        "learned": lambda: model.predict(rows, "backup", context=context_features(h, which,
                                                                                  context),
                                         names=CONTEXT),
        "geometric": lambda: geometric_scores(h, which, grids, context),
        "select_3": lambda: select(three, few, request),
    }, repeats=200)
    figures = {f"{name}_100_ms" if name != "select_3" else "select_3_boxes_ms":
               float(np.median(t)) for name, t in times.items()}
    figures["learned_over_geometric"] = float(np.median(times["learned"] / times["geometric"]))
    report(figures, f"learned quality of 100 hypotheses <= 1 ms (model {model.version})",
           args.json)


if __name__ == "__main__":
    main()
