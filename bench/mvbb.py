"""Benchmark: mvbb() against the plain PCA box, 1k to 1M points, median of repeated runs.

    python bench/mvbb.py            # prints a table; --json PATH also writes the figures

Target (issue 2): 100k points in <= 5 ms on one core.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_ms  # noqa: E402, I001  (one BLAS thread: before numpy)
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from boxgrasp import mvbb, pca_box  # noqa: E402


def cloud(count: int, seed: int = 0) -> np.ndarray:
    """A rotated, noisy box surface with a lump: no symmetry for PCA to get lucky on."""
    rng = np.random.default_rng(seed)
    local = rng.uniform(-0.5, 0.5, (count, 3))
    axis = rng.integers(0, 3, count)
    local[np.arange(count), axis] = rng.choice([-0.5, 0.5], count)
    points = local * [0.16, 0.09, 0.05] + rng.normal(scale=0.001, size=(count, 3))
    return points @ Rotation.random(random_state=seed).as_matrix().T


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    rows = []
    print(f"{'points':>9} {'pca ms':>8} {'mvbb ms':>8} {'ratio':>6} {'vol/pca':>8}")
    for count in (1_000, 10_000, 100_000, 1_000_000):
        points = cloud(count)
        repeats = 7 if count >= 1_000_000 else 25
        pca = median_ms(lambda p=points: pca_box(p), repeats=repeats)
        ours = median_ms(lambda p=points: mvbb(p), repeats=repeats)
        volume = mvbb(points).volume / pca_box(points).volume
        rows.append({"points": count, "pca_ms": pca, "mvbb_ms": ours, "volume_vs_pca": volume})
        print(f"{count:>9} {pca:>8.2f} {ours:>8.2f} {ours / pca:>6.2f} {volume:>8.3f}")
    print("target: 100k points <= 5 ms")
    if args.json:
        args.json.write_text(json.dumps({"machine": platform.processor() or platform.machine(),
                                         "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
