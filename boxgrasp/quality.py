"""The learned grasp quality (Huebner & Kragic, IROS 2008, Section III-D): a 228-30-3 network
from a face's projection-grid features to ``eps``, ``vol`` and the force-closure probability.

Weights are a small ``.npz`` (trained offline by :mod:`boxgrasp.teacher.train`); inference is
the same maths in numpy, batched, with the input normalisation saved beside the weights.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

OUTPUTS = ("eps", "vol", "force_closure")


@dataclass(frozen=True)
class QualityModel:
    """``hidden = tanh((x − mean) / std · W1 + b1)``, ``out = hidden · W2 + b2``; the third
    output is a logit. ``vol`` was trained on ``log1p(vol · vol_scale)``."""

    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    vol_scale: float
    version: str

    @classmethod
    def load(cls, path: str | Path) -> QualityModel:
        with np.load(path) as data:
            return cls(data["w1"], data["b1"], data["w2"], data["b2"], data["mean"],
                       data["std"], float(data["vol_scale"]), str(data["version"]))

    def save(self, path: str | Path) -> None:
        np.savez(path, w1=self.w1, b1=self.b1, w2=self.w2, b2=self.b2, mean=self.mean,
                 std=self.std, vol_scale=self.vol_scale, version=self.version)

    def predict(self, features: np.ndarray) -> dict[str, np.ndarray]:
        """Scores ``(N,)`` each for ``features (N, 228)``."""
        x = (np.asarray(features, float) - self.mean) / self.std
        out = np.tanh(x @ self.w1 + self.b1) @ self.w2 + self.b2
        return {"eps": out[:, 0], "vol": np.expm1(np.maximum(out[:, 1], 0)) / self.vol_scale,
                "force_closure": 1 / (1 + np.exp(-out[:, 2]))}
