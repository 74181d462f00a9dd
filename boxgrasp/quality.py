"""The learned grasp quality (Huebner & Kragic, IROS 2008, Section III-D): a 228-30-k network
from a face's projection-grid features to the teacher's scores.

Two shapes of the same network, told apart by their output names:

* the paper's 228-30-3: ``eps``, ``vol``, ``force_closure`` for any pre-shape;
* the per-pre-shape variant: ``backup.eps``, ``backup.vol``, ``backup.force_closure``,
  ``backup.success``, then the same for ``pincher`` — the scores of one face under each hand
  pre-shape, and the lift-and-shake ``success`` the paper's teacher could not give.

An ensemble of such networks (``train --members K``: each early-stopped on its own fold of
the training objects) is stored as one network with their hidden layers side by side (228-30K-k)
and a last layer that averages them: the same class and the same maths.

Weights are a small ``.npz`` (trained offline by :mod:`boxgrasp.teacher.train`, shipped as
``boxgrasp/data/quality.npz``); inference is the same maths in numpy, batched, with the input
normalisation saved beside the weights. :func:`shipped` loads the packaged model of a hand
type once per process: ``quality.npz`` (the parallel jaw's, and every type's without its own),
``quality_three_finger.npz`` when one is shipped (none is: see the README).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The scores of one pre-shape. ``force_closure`` and ``success`` are probabilities (logits in
#: the network); ``vol`` is trained on ``log1p(vol · vol_scale)``.
SCORES = ("eps", "vol", "force_closure", "success")
PROBABILITIES = ("force_closure", "success")
SHIPPED = Path(__file__).parent / "data" / "quality.npz"
#: The packaged model of each hand type (taught by that hand in simulation); a type without
#: its own uses the parallel jaw's, whose trained range of box sizes then says how far to
#: trust it (:attr:`QualityModel.domain`).
SHIPPED_BY_HAND = {"parallel_jaw": SHIPPED,
                   "three_finger": SHIPPED.with_name("quality_three_finger.npz")}


@dataclass(frozen=True)
class QualityModel:
    """``hidden = tanh((x − mean) / std · W1 + b1)``, ``out = hidden · W2 + b2``; output ``j``
    is named ``outputs[j]``, ``"<score>"`` or ``"<preshape>.<score>"``."""

    w1: np.ndarray
    b1: np.ndarray
    w2: np.ndarray
    b2: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    vol_scale: float
    version: str
    outputs: tuple[str, ...] = ("eps", "vol", "force_closure")
    #: ``(2, 3)``: the least and greatest box dimensions (width, length, depth: the last three
    #: features) of the training data; None: no bound known.
    domain: np.ndarray | None = None
    #: The :data:`~boxgrasp.ranking.CONTEXT` features the network reads after the grid and
    #: dimensions (empty: the paper's inputs only).
    context: tuple[str, ...] = ()

    @classmethod
    def load(cls, path: str | Path) -> QualityModel:
        with np.load(path) as data:
            outputs = tuple(str(o) for o in data["outputs"]) if "outputs" in data else (
                "eps", "vol", "force_closure")
            domain = data["domain"] if "domain" in data else None
            context = tuple(str(c) for c in data["context"]) if "context" in data else ()
            return cls(data["w1"], data["b1"], data["w2"], data["b2"], data["mean"],
                       data["std"], float(data["vol_scale"]), str(data["version"]), outputs,
                       domain, context)

    def save(self, path: str | Path) -> None:
        extra = {} if self.domain is None else {"domain": self.domain}
        if self.context:
            extra["context"] = np.array(self.context)
        np.savez(path, w1=self.w1, b1=self.b1, w2=self.w2, b2=self.b2, mean=self.mean,
                 std=self.std, vol_scale=self.vol_scale, version=self.version,
                 outputs=np.array(self.outputs), **extra)

    def in_domain(self, features: np.ndarray, margin: float = 0.1) -> np.ndarray:
        """``(N,)`` bool: whether each row's box dimensions lie within those the model was
        trained on (widened by ``margin``); outside, its scores are extrapolations."""
        dims = np.asarray(features, float)[:, -3:]
        if self.domain is None:
            return np.ones(len(dims), dtype=bool)
        low, high = self.domain
        return ((dims >= low * (1 - margin)) & (dims <= high * (1 + margin))).all(axis=1)

    @functools.cached_property
    def preshapes(self) -> tuple[str, ...]:
        """The pre-shapes with their own outputs (empty for the paper's network)."""
        return tuple(dict.fromkeys(o.split(".")[0] for o in self.outputs if "." in o))

    def inputs(self, features: np.ndarray, context: np.ndarray | None = None,
               names: tuple[str, ...] | None = None) -> np.ndarray:
        """The network's input rows: ``features (N, 228)``, then the ``context`` columns the
        model reads (:attr:`context`; required when it reads any). ``names``: what the
        columns of ``context`` are (default: the model's own, in its order); the model takes
        its own by name, so one trained before a feature was added reads a newer planner's
        rows."""
        features = np.asarray(features, float)
        if not self.context:
            return features
        if context is not None and names is not None:
            missing = [c for c in self.context if c not in names]
            if missing or np.shape(context)[1:] != (len(names),):
                raise ValueError(f"the model {self.version} reads the context features "
                                 f"{', '.join(self.context)}; given {', '.join(names)}")
            context = np.asarray(context)[:, [names.index(c) for c in self.context]]
        if context is None or np.shape(context)[1:] != (len(self.context),):
            raise ValueError(f"the model {self.version} reads {len(self.context)} context "
                             f"features ({', '.join(self.context)}) besides the grid")
        return np.hstack([features, np.asarray(context, float)])

    def raw(self, features: np.ndarray, context: np.ndarray | None = None,
            names: tuple[str, ...] | None = None) -> np.ndarray:
        """The network's outputs ``(N, len(outputs))`` for ``features (N, 228)`` (and
        ``context`` with its column ``names``, see :meth:`inputs`)."""
        x = (self.inputs(features, context, names) - self.mean) / self.std
        return np.tanh(x @ self.w1 + self.b1) @ self.w2 + self.b2

    def predict(self, features: np.ndarray, preshape: str | np.ndarray | None = None,
                context: np.ndarray | None = None,
                names: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """Scores ``(N,)`` each for ``features (N, 228)`` (and ``context`` with its column
        ``names``, see :meth:`inputs`): those of ``preshape`` for the per-pre-shape variant
        (required there; one for every row, or each row's ``(N,)``), the paper's three
        otherwise."""
        out = self.raw(features, context, names)
        if np.ndim(preshape) == 1:  # each row its own: one network pass, each row's outputs
            kinds, row_kind = np.unique(np.asarray(preshape, dtype=str), return_inverse=True)
            kinds = kinds.tolist()
        else:
            kinds, row_kind = [preshape], np.zeros(len(out), dtype=np.intp)
        if self.preshapes:
            for kind in kinds:
                if kind not in self.preshapes:
                    raise ValueError(f"this model scores pre-shapes {', '.join(self.preshapes)}"
                                     f"; got {kind!r}")
        kinds = kinds or [self.preshapes[0] if self.preshapes else None]  # no rows
        scores = {}
        for score in SCORES:
            names = [f"{kind}.{score}" if self.preshapes else score for kind in kinds]
            if any(name not in self.outputs for name in names):
                continue
            columns = np.array([self.outputs.index(name) for name in names])
            value = (out[:, columns[0]] if len(columns) == 1
                     else out[np.arange(len(out)), columns[row_kind]])
            if score == "vol":
                value = np.expm1(np.maximum(value, 0)) / self.vol_scale
            elif score in PROBABILITIES:
                value = 1 / (1 + np.exp(-value))
            scores[score] = value
        return scores


@functools.cache
def _load(path: Path) -> QualityModel:
    return QualityModel.load(path)


def taught_with(hand: str = "parallel_jaw") -> str | None:
    """The hand type whose simulated grasps taught the model a plan for ``hand`` uses: its
    own where one is shipped, else the parallel jaw's (None: no model at all)."""
    path = SHIPPED_BY_HAND.get(str(hand), SHIPPED)
    if path.exists():
        return str(hand) if str(hand) in SHIPPED_BY_HAND else "parallel_jaw"
    return "parallel_jaw" if SHIPPED.exists() else None


@functools.cache
def shipped(hand: str = "parallel_jaw") -> QualityModel | None:
    """The model packaged for ``hand`` (a :class:`~boxgrasp.schema.HandType`); the parallel
    jaw's where the type has none (None if that is absent too). Each file is loaded once per
    process, however many hand types share it."""
    path = SHIPPED_BY_HAND.get(str(hand), SHIPPED)
    if not path.exists():
        path = SHIPPED
    return _load(path) if path.exists() else None
