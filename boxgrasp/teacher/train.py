"""Train the quality network on teacher data (torch), with the input normalisation saved beside
the weights and early stopping on a validation split of the training objects (a seeded fifth
of them, whole objects). The held-out random_urdfs objects are never seen: they are left to
:mod:`~boxgrasp.teacher.evaluate`.

Two variants (see :mod:`boxgrasp.quality`): ``paper`` — 228-30-3, eps, vol and force closure
from every row whatever its pre-shape; ``preshape`` — 228-30-8, eps, vol, force closure and
lift-and-shake success for each pre-shape, each row teaching the outputs of its own pre-shape.

    python -m boxgrasp.teacher.train --data data/teacher --out boxgrasp/data/quality.npz
    python -m boxgrasp.teacher.train --variant paper --out bench/results/quality_paper.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from boxgrasp.quality import PROBABILITIES, QualityModel
from boxgrasp.ranking import CONTEXT
from boxgrasp.teacher.dataset import PRESHAPES, load

HIDDEN = 30
VOL_SCALE = 10.0
VARIANTS = ("paper", "preshape")


def outputs(variant: str) -> tuple[str, ...]:
    if variant == "paper":
        return ("eps", "vol", "force_closure")
    return tuple(f"{p}.{s}" for p in PRESHAPES for s in ("eps", "vol", "force_closure",
                                                          "success"))


def targets(data: dict, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Targets ``(N, K)`` for the outputs ``names`` and the mask ``(N, K)`` of those a row
    teaches (its own pre-shape's)."""
    columns, mask = [], []
    for name in names:
        preshape, _, score = name.rpartition(".")
        value = data[score]
        if score == "vol":
            value = np.log1p(np.maximum(value, 0) * VOL_SCALE)
        columns.append(value)
        mask.append(np.ones(len(value), bool) if not preshape
                    else data["preshape"] == PRESHAPES.index(preshape))
    return np.stack(columns, axis=1), np.stack(mask, axis=1)


def folds(data: dict, count: int, seed: int) -> list[np.ndarray]:
    """``count`` disjoint row masks of ``data``, each a seeded share of its objects (every
    scene of an object in the same fold), or of its scenes when it holds a single object."""
    groups = data["object"] if len(np.unique(data["object"])) > 1 else data["scene"]
    names = np.random.default_rng(seed).permutation(np.unique(groups))
    return [np.isin(groups, part) for part in np.array_split(names, count) if len(part)]


def split(data_dir: Path, seed: int, members: int = 1) -> tuple[dict, list[np.ndarray]]:
    """The training rows (every object but the held-out validation ones, which training never
    sees: they are :mod:`~boxgrasp.teacher.evaluate`'s) and, per ensemble member, the mask of
    the rows it stops on: one of ``max(members, 5)`` folds of the training objects."""
    training = load(data_dir, validation=False)
    return training, folds(training, max(members, 5), seed)[:members]


def _fit(x, t, w, stop: np.ndarray, probability: np.ndarray, *, epochs: int, patience: int,
         seed: int):
    """One 228-30-k network fitted full-batch on the rows ``~stop``, early-stopped on the
    rows ``stop``: its layers (standardised targets) and its training-loss curve."""
    import torch

    torch.manual_seed(seed)
    fit, held = torch.tensor(~stop), torch.tensor(stop)
    x, t, w, xv, tv, wv = x[fit], t[fit], w[fit], x[held], t[held], w[held]
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], HIDDEN), torch.nn.Tanh(),
                              torch.nn.Linear(HIDDEN, t.shape[1]))
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3, weight_decay=1e-4)
    is_probability = torch.tensor(probability)

    def loss_of(out, target, mask):
        squared = (out - target) ** 2
        entropy = torch.nn.functional.binary_cross_entropy_with_logits(
            out, target.clamp(0, 1), reduction="none")
        each = torch.where(is_probability, entropy, squared) * mask
        return each.sum() / mask.sum().clamp(min=1)

    curve, best, best_state, waited = [], np.inf, None, 0
    for _ in range(epochs):
        net.train()
        optimiser.zero_grad()
        loss = loss_of(net(x), t, w)
        loss.backward()
        optimiser.step()
        curve.append(float(loss.detach()))
        with torch.inference_mode():
            stopping = float(loss_of(net(xv), tv, wv)) if len(xv) else curve[-1]
        if stopping < best - 1e-6:
            best, waited = stopping, 0
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        else:
            waited += 1
            if waited >= patience:
                break
    net.load_state_dict(best_state)
    first, second = net[0], net[2]
    return (first.weight.detach().numpy().T.copy(), first.bias.detach().numpy().copy(),
            second.weight.detach().numpy().T.copy(), second.bias.detach().numpy().copy(), curve)


def train(data_dir: Path, *, variant: str = "preshape", epochs: int = 3000, seed: int = 0,
          patience: int = 200, members: int = 1, version: str | None = None,
          context: bool = False) -> tuple[QualityModel, list[float]]:
    """The trained model and its first member's training-loss curve (one value per epoch, full
    batch). ``members`` > 1: that many networks, each early-stopped on its own fold of the
    training objects and fitted on the rest, averaged — stored as one network with their
    hidden layers side by side (``members`` × 30 units) and the mean of their outputs.
    ``context``: the network also reads the :data:`~boxgrasp.ranking.CONTEXT` features (where
    the grasp sits on the whole object), after the paper's 228."""
    import torch

    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {', '.join(VARIANTS)}; got {variant!r}")
    if members < 1:
        raise ValueError(f"members must be at least 1; got {members}")
    training, stops = split(data_dir, seed, members)
    if len(stops) < members or any((~stop).sum() < 2 for stop in stops):
        raise ValueError(f"{data_dir} holds {len(training['success'])} training grasps of "
                         f"{len(np.unique(training['object']))} objects; generate more scenes")
    names = outputs(variant)
    probability = np.array([n.rpartition(".")[2] in PROBABILITIES for n in names])
    inputs = (np.hstack([training["features"], training["context"]]) if context
              else training["features"])
    mean = inputs.mean(axis=0)
    std = inputs.std(axis=0) + 1e-6
    y, m = targets(training, names)
    # Regression targets are standardised for training; the scale is folded back into the
    # last layer, so the saved network outputs the raw targets.
    shift = np.where(probability, 0.0, y.mean(axis=0))
    scale = np.where(probability, 1.0, y.std(axis=0) + 1e-6)
    x = torch.tensor((inputs - mean) / std, dtype=torch.float32)
    t = torch.tensor((y - shift) / scale, dtype=torch.float32)
    w = torch.tensor(m, dtype=torch.float32)
    layers = [_fit(x, t, w, stop, probability, epochs=epochs, patience=patience,
                   seed=seed + index) for index, stop in enumerate(stops)]
    w1 = np.concatenate([layer[0] for layer in layers], axis=1)
    b1 = np.concatenate([layer[1] for layer in layers])
    w2 = np.concatenate([layer[2] for layer in layers], axis=0) / members * scale
    b2 = np.mean([layer[3] for layer in layers], axis=0) * scale + shift
    dims = training["features"][:, -3:]
    model = QualityModel(w1, b1, w2, b2, mean, std, VOL_SCALE,
                         version or f"quality-{variant}-{len(training['success'])}", names,
                         np.stack([dims.min(axis=0), dims.max(axis=0)]),
                         CONTEXT if context else ())
    return model, layers[0][4]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("data/teacher"))
    parser.add_argument("--out", type=Path, default=Path("quality.npz"))
    parser.add_argument("--variant", choices=VARIANTS, default="preshape")
    parser.add_argument("--epochs", type=int, default=3000)
    parser.add_argument("--members", type=int, default=1,
                        help="networks averaged (each stopped on its own fold of objects)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--version", help="the model version the plans report")
    parser.add_argument("--context", action="store_true",
                        help="also read where the grasp sits on the whole object "
                             "(boxgrasp.ranking.CONTEXT)")
    args = parser.parse_args(argv)
    model, curve = train(args.data, variant=args.variant, epochs=args.epochs, seed=args.seed,
                         members=args.members, version=args.version, context=args.context)
    model.save(args.out)
    print(f"{model.version}: {len(curve)} epochs, training loss {curve[0]:.4f} -> "
          f"{curve[-1]:.4f}; saved {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
