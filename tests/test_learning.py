"""The smoke version of the learned quality: teacher data from a few simulated scenes, a short
training that lowers the loss, saved weights that load and rank."""

import numpy as np

from boxgrasp.quality import QualityModel
from boxgrasp.teacher.dataset import generate, is_validation, load
from boxgrasp.teacher.train import train


def test_generate_train_load_rank(tmp_path):
    summary = generate(["block", "cube"], [0, 1], tmp_path, workers=1)
    assert summary["scenes"] == 4 and summary["grasps"] > 0
    data = load(tmp_path)
    count = len(data["success"])
    assert data["features"].shape == (count, 228) and np.isfinite(data["features"]).all()
    for label in ("force_closure", "success"):
        assert set(np.unique(data[label])) <= {0.0, 1.0}
    assert (data["vol"] >= 0).all()
    assert np.array_equal(data["force_closure"], (data["eps"] > 0).astype(float))
    # Resumable: nothing left to do the second time.
    assert generate(["block", "cube"], [0, 1], tmp_path, workers=1)["new_scenes"] == 0

    model, curve = train(tmp_path, epochs=80, patience=80)
    assert curve[-1] < 0.5 * curve[0]
    path = tmp_path / "quality.npz"
    model.save(path)
    loaded = QualityModel.load(path)
    scores = loaded.predict(data["features"])
    assert set(scores) == {"eps", "vol", "force_closure"}
    assert all(s.shape == (count,) and np.isfinite(s).all() for s in scores.values())
    assert ((scores["force_closure"] > 0) & (scores["force_closure"] < 1)).all()
    order = np.argsort(-scores["vol"])
    assert sorted(order.tolist()) == list(range(count))


def test_validation_split():
    assert is_validation("random/010") and is_validation("random/990")
    assert not is_validation("random/011") and not is_validation("duck")
