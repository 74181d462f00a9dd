"""Train the quality network on teacher data (torch), with the input normalisation saved beside
the weights and early stopping on the validation split (the held-out random_urdfs objects, or a
seeded fifth of the scenes when there are none).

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


def split(data_dir: Path, seed: int) -> tuple[dict, dict]:
    """Training and validation rows: held-out objects, or a seeded fifth of the scenes."""
    validation = load(data_dir, validation=True)
    training = load(data_dir, validation=False)
    if not len(validation["success"]):
        scenes = np.unique(training["scene"])
        held = np.random.default_rng(seed).permutation(scenes)[: max(1, len(scenes) // 5)]
        rows = np.isin(training["scene"], held)
        validation = {k: v[rows] for k, v in training.items()}
        training = {k: v[~rows] for k, v in training.items()}
    return training, validation


def train(data_dir: Path, *, variant: str = "preshape", epochs: int = 3000, seed: int = 0,
          patience: int = 200, version: str | None = None) -> tuple[QualityModel, list[float]]:
    """The trained model and its training-loss curve (one value per epoch, full batch)."""
    import torch

    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {', '.join(VARIANTS)}; got {variant!r}")
    torch.manual_seed(seed)
    training, validation = split(data_dir, seed)
    if len(training["success"]) < 2:
        raise ValueError(f"{data_dir} holds {len(training['success'])} training grasps; "
                         "generate more scenes")
    names = outputs(variant)
    probability = np.array([n.rpartition(".")[2] in PROBABILITIES for n in names])
    mean = training["features"].mean(axis=0)
    std = training["features"].std(axis=0) + 1e-6
    y, m = targets(training, names)
    yv, mv = targets(validation, names)
    # Regression targets are standardised for training; the scale is folded back into the
    # last layer, so the saved network outputs the raw targets.
    shift = np.where(probability, 0.0, y.mean(axis=0))
    scale = np.where(probability, 1.0, y.std(axis=0) + 1e-6)

    def tensors(rows, target, mask):
        x = torch.tensor((rows["features"] - mean) / std, dtype=torch.float32)
        return (x, torch.tensor((target - shift) / scale, dtype=torch.float32),
                torch.tensor(mask, dtype=torch.float32))

    x, t, w = tensors(training, y, m)
    xv, tv, wv = tensors(validation, yv, mv)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], HIDDEN), torch.nn.Tanh(),
                              torch.nn.Linear(HIDDEN, len(names)))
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
            held = float(loss_of(net(xv), tv, wv)) if len(xv) else curve[-1]
        if held < best - 1e-6:
            best, waited = held, 0
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        else:
            waited += 1
            if waited >= patience:
                break
    net.load_state_dict(best_state)
    first, second = net[0], net[2]
    w2 = second.weight.detach().numpy().T * scale
    b2 = second.bias.detach().numpy() * scale + shift
    dims = training["features"][:, -3:]
    model = QualityModel(first.weight.detach().numpy().T.copy(), first.bias.detach().numpy(),
                         w2, b2, mean, std, VOL_SCALE,
                         version or f"quality-{variant}-{len(training['success'])}", names,
                         np.stack([dims.min(axis=0), dims.max(axis=0)]))
    return model, curve


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("data/teacher"))
    parser.add_argument("--out", type=Path, default=Path("quality.npz"))
    parser.add_argument("--variant", choices=VARIANTS, default="preshape")
    parser.add_argument("--epochs", type=int, default=3000)
    parser.add_argument("--version", help="the model version the plans report")
    args = parser.parse_args(argv)
    model, curve = train(args.data, variant=args.variant, epochs=args.epochs,
                         version=args.version)
    model.save(args.out)
    print(f"{model.version}: {len(curve)} epochs, training loss {curve[0]:.4f} -> "
          f"{curve[-1]:.4f}; saved {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
