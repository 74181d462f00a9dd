"""Train the 228-30-3 quality network on teacher data (torch), with the input normalisation
saved beside the weights and early stopping on a validation split (the held-out random_urdfs
objects, or a seeded fifth of the scenes when there are none).

    python -m boxgrasp.teacher.train --data data/teacher --out boxgrasp/data/quality.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from boxgrasp.quality import QualityModel
from boxgrasp.teacher.dataset import load

HIDDEN = 30
VOL_SCALE = 1e3


def targets(data: dict) -> np.ndarray:
    return np.stack([data["eps"], np.log1p(np.maximum(data["vol"], 0) * VOL_SCALE),
                     data["force_closure"]], axis=1)


def train(data_dir: Path, *, epochs: int = 300, seed: int = 0, patience: int = 30,
          version: str = "quality-1") -> tuple[QualityModel, list[float]]:
    """The trained model and its training-loss curve (one value per epoch)."""
    import torch

    torch.manual_seed(seed)
    validation = load(data_dir, validation=True)
    training = load(data_dir, validation=False)
    if not len(validation["success"]):  # no held-out objects: a seeded fifth of the rows
        rows = np.random.default_rng(seed).permutation(len(training["success"]))
        cut = max(1, len(rows) // 5)
        validation = {k: v[rows[:cut]] for k, v in training.items()}
        training = {k: v[rows[cut:]] for k, v in training.items()}
    if len(training["success"]) < 2:
        raise ValueError(f"{data_dir} holds {len(training['success'])} training grasps; "
                         "generate more scenes")
    mean = training["features"].mean(axis=0)
    std = training["features"].std(axis=0) + 1e-6
    x = torch.tensor((training["features"] - mean) / std, dtype=torch.float32)
    y = torch.tensor(targets(training), dtype=torch.float32)
    xv = torch.tensor((validation["features"] - mean) / std, dtype=torch.float32)
    yv = torch.tensor(targets(validation), dtype=torch.float32)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], HIDDEN), torch.nn.Tanh(),
                              torch.nn.Linear(HIDDEN, 3))
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3, weight_decay=1e-4)

    def loss_of(out, target):
        regression = torch.nn.functional.mse_loss(out[:, :2], target[:, :2])
        closure = torch.nn.functional.binary_cross_entropy_with_logits(out[:, 2], target[:, 2])
        return regression + closure

    curve, best, best_state, waited = [], np.inf, None, 0
    for _ in range(epochs):
        net.train()
        optimiser.zero_grad()
        loss = loss_of(net(x), y)
        loss.backward()
        optimiser.step()
        curve.append(float(loss.detach()))
        with torch.inference_mode():
            held = float(loss_of(net(xv), yv))
        if held < best - 1e-6:
            best, waited = held, 0
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
        else:
            waited += 1
            if waited >= patience:
                break
    net.load_state_dict(best_state)
    first, second = net[0], net[2]
    model = QualityModel(first.weight.detach().numpy().T.copy(), first.bias.detach().numpy(),
                         second.weight.detach().numpy().T.copy(), second.bias.detach().numpy(),
                         mean, std, VOL_SCALE, version)
    return model, curve


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("data/teacher"))
    parser.add_argument("--out", type=Path, default=Path("quality.npz"))
    parser.add_argument("--epochs", type=int, default=300)
    args = parser.parse_args(argv)
    model, curve = train(args.data, epochs=args.epochs)
    model.save(args.out)
    print(f"{len(curve)} epochs, training loss {curve[0]:.4f} -> {curve[-1]:.4f}; "
          f"saved {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
