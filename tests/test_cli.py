import json

import numpy as np

from boxgrasp.cli import main

import shapes


def test_decompose_json_on_a_file(tmp_path, capsys):
    path = tmp_path / "table.xyz"
    np.savetxt(path, shapes.cloud("table", seed=3))
    assert main(["decompose", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["boxes"]) == 5
    assert out["decomposition"][0]["code"] == "split_lookahead"
    assert out["points"]["input"] == len(np.loadtxt(path))
    assert sum(b["points"] for b in out["boxes"]) + out["points"]["dropped_as_noise"] == len(
        np.loadtxt(path)
    )


def test_decompose_the_shipped_sample(capsys):
    assert main(["decompose"]) == 0
    out = capsys.readouterr().out
    header = out.splitlines()[0]
    assert header.startswith("duck_view.npy: 86000 points, ")
    boxes = int(header.split(", ")[1].split()[0])
    assert 2 <= boxes <= 3
    assert sum(line.startswith("  box ") for line in out.splitlines()) == boxes


def test_bad_file_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "bad.npy"
    np.save(path, np.zeros((5, 2)))
    assert main(["decompose", str(path)]) == 2
    assert "shape (N, 3)" in capsys.readouterr().err


def test_plan_on_the_shipped_sample(capsys):
    assert main(["plan", "--task", "show", "--max-opening", "0.15"]) == 0
    out = capsys.readouterr().out
    assert "after task" in out and "#0: box" in out


def test_plan_json_and_a_clear_error(tmp_path, capsys):
    path = tmp_path / "box.npy"
    np.save(path, shapes.cloud("box"))
    assert main(["plan", str(path), "--json", "--max-opening", "0.04"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["pregrasps"] == [] and "size filter" in out["explanation"]
    assert main(["plan", str(path), "--max-opening", "-1"]) == 2
    assert "hand.max_opening" in capsys.readouterr().err
