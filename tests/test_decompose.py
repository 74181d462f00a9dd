"""Fit-and-split decomposition: known part structures, noise, outliers, realistic clouds."""

import numpy as np
import pytest

from boxgrasp import InputError
from boxgrasp.decompose import decompose, default_min_points
from boxgrasp.teacher.clouds import load_mesh, surface_points, view_cloud

import shapes

#: name -> (allowed box counts, parts that must each sit mostly in a box of their own)
STRUCTURE = {
    "box": ({1}, [0]),
    "L": ({2}, [0, 1]),
    "T": ({2, 3}, [0, 1]),
    "table": ({5}, [0, 1, 2, 3, 4]),
    "mug": ({2, 3}, [0, 1]),
    "duck": ({2, 3, 4}, [0, 1]),  # body and head; the neck may go either way
}
VARIANTS = {"clean": (0.0, 0), "noise": (0.002, 0), "outliers": (0.002, 20)}


def owners(decomposition, count):
    """The index of the box each point went to (-1: dropped)."""
    owner = np.full(count, -1)
    for i, part in enumerate(decomposition.boxes):
        owner[part.indices] = i
    return owner


def assert_consistent(decomposition, points):
    """Every point is in exactly one box or dropped, and inside its box."""
    seen = np.concatenate([p.indices for p in decomposition.boxes] + [decomposition.dropped])
    assert np.array_equal(np.sort(seen), np.arange(len(points)))
    for part in decomposition.boxes:
        assert part.count >= decomposition.min_points
        assert part.box.contains(points[part.indices]).all()


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("name", STRUCTURE)
def test_known_part_structure(name, variant):
    noise, outliers = VARIANTS[variant]
    rotation = shapes.random_rotation(np.random.default_rng(len(name)))
    points, label = shapes.cloud(name, noise=noise, outliers=outliers, labels=True,
                                 rotation=rotation, seed=3)
    result = decompose(points, 0.93)
    assert_consistent(result, points)
    counts, parts = STRUCTURE[name]
    assert len(result.boxes) in counts, [s.reason for s in result.steps]
    owner = owners(result, len(points))
    dominant = []
    for part in parts:
        mine = owner[label == part]
        box = np.bincount(mine[mine >= 0]).argmax()
        assert (mine == box).mean() >= 0.6, (part, (mine == box).mean())
        dominant.append(box)
    assert len(set(dominant)) == len(parts), "two parts ended up in the same box"
    # The far cluster is dropped as noise, and only noise is dropped.
    assert np.isin(np.flatnonzero(label == -1), result.dropped).all()
    assert len(result.dropped) <= outliers + 0.01 * len(points)


def test_single_box_is_not_split_and_records_why():
    points = shapes.cloud("box", noise=0.002)
    result = decompose(points)
    assert len(result.boxes) == 1 and result.accepted == 0
    (step,) = result.steps
    assert step.code == "gain_too_small" and not step.accepted
    assert step.gain >= 0.93
    # Θ itself, or the bound that already turned the split down (see the bound test below).
    assert (f"Θ = {step.gain:.3f}" in step.reason or f"Θ ≥ {step.gain:.3f}" in step.reason)
    assert "kept whole" in step.reason


def test_outlier_cluster_split_records_the_noise():
    points, label = shapes.cloud("L", noise=0.002, outliers=20, labels=True)
    result = decompose(points)
    noisy = [s for s in result.steps if s.dropped]
    assert [s.dropped for s in noisy] == [20]
    assert "20 points in a part below min_points" in noisy[0].reason
    assert noisy[0].accepted and noisy[0].gain < 0.93


@pytest.mark.parametrize("name", ["L", "table", "mug", "duck"])
def test_higher_thresholds_never_give_fewer_boxes(name):
    points = shapes.cloud(name, noise=0.002, seed=5)
    counts = [len(decompose(points, gain).boxes) for gain in (0.8, 0.85, 0.9, 0.93, 0.95, 0.98)]
    assert counts == sorted(counts), counts
    if name in ("mug", "duck"):  # curved shapes: a higher threshold does cut more
        assert counts[-1] > counts[0], counts


def test_gain_is_over_the_whole_decomposition_by_default():
    points = shapes.cloud("table", seed=2)
    result = decompose(points)
    volume = {0: result.steps[0].volume}
    # Rebuild each accepted step's Θ from the volumes the steps and boxes record.
    node_volume = {s.node: s.volume for s in result.steps}
    total = result.steps[0].volume
    for step in result.steps:
        if not step.accepted:
            continue
        after = sum(node_volume[c] for c in step.children)
        assert step.gain == pytest.approx((total - step.volume + after) / total, rel=1e-9)
        total += after - step.volume
    assert volume[0] > result.volume


def test_local_scope_is_the_box_gain():
    points = shapes.cloud("table", seed=2)
    result = decompose(points, scope="box")
    node_volume = {s.node: s.volume for s in result.steps}
    for step in result.steps:
        if step.accepted and step.code == "split" and not step.dropped:
            after = sum(node_volume[c] for c in step.children)
            assert step.gain == pytest.approx(after / step.volume, rel=1e-9)


def test_local_scope_shreds_single_view_surfaces_the_global_scope_does_not():
    points = view_cloud("paper_duck", 20_000, seed=1)
    whole = decompose(points)
    local = decompose(points, scope="box")
    assert 2 <= len(whole.boxes) <= 3
    assert len(local.boxes) > len(whole.boxes)


def test_lookahead_is_what_splits_a_table():
    points = shapes.cloud("table", seed=1)
    assert len(decompose(points, lookahead=False).boxes) == 1
    result = decompose(points)
    assert result.steps[0].code == "split_lookahead"
    assert result.steps[0].gain >= 0.93 > 0.7 > result.steps[0].lookahead_gain


def test_deterministic():
    points = shapes.cloud("T", noise=0.002, outliers=20)
    a, b = decompose(points), decompose(points)
    assert [s.reason for s in a.steps] == [s.reason for s in b.steps]
    for p, q in zip(a.boxes, b.boxes, strict=True):
        assert np.array_equal(p.indices, q.indices)
        assert np.allclose(p.box.center, q.box.center)


def test_caps_are_honoured():
    points = shapes.cloud("table")
    result = decompose(points, max_boxes=3)
    assert len(result.boxes) <= 3
    assert any(s.code == "max_boxes" for s in result.steps)
    result = decompose(points, max_tries=0)
    assert len(result.boxes) == 1 and result.steps[0].code == "max_tries"


def test_default_min_points():
    assert default_min_points(1000) == 30
    assert default_min_points(86_000) == 860


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"gain": 0.0}, "gain"),
        ({"gain": 1.5}, "gain"),
        ({"min_points": 0}, "min_points"),
        ({"max_boxes": 0}, "max_boxes"),
        ({"lookahead_gain": 2.0}, "lookahead_gain"),
        ({"scope": "global"}, "scope"),
        ({"grid_cells": 2}, "grid_cells"),
    ],
)
def test_bad_parameters(kwargs, field):
    with pytest.raises(InputError) as error:
        decompose(shapes.cloud("box", n=200), **kwargs)
    assert error.value.field == field


def test_bad_points():
    with pytest.raises(InputError, match="at least 4"):
        decompose(np.zeros((3, 3)))


MESHES = ["duck", "objects/mug.obj", "teddy", "bunny"]


@pytest.mark.parametrize("name", ["duck", "mug", "teddy", "bunny"])
@pytest.mark.parametrize("view", ["surface", "single_view"])
def test_realistic_meshes(name, view):
    if view == "surface":
        points = surface_points(load_mesh(name), 30_000, seed=2)
    else:
        points = view_cloud(name, 30_000, noise=0.001, seed=2)
    result = decompose(points)
    assert_consistent(result, points)
    assert 1 <= len(result.boxes) <= 6, [s.reason for s in result.steps]
    assert result.volume < result.steps[0].volume or len(result.boxes) == 1
    assert len(result.dropped) <= 0.05 * len(points)


def test_single_view_duck_is_a_body_and_a_head():
    points = view_cloud("paper_duck", 86_000)
    result = decompose(points, 0.93)
    assert len(result.boxes) == 2
    body, head = result.boxes
    # The head box sits above the body box's centre and is the smaller one.
    assert head.box.volume < body.box.volume
    assert head.box.center[2] > body.box.center[2]


@pytest.mark.parametrize("noise", [0.0, 0.002])
def test_table_is_five_boxes_for_every_seed(noise):
    """The lookahead's tie-breaks (one more level, then the most compact part) make the table
    robust to sampling: top + four legs for ten different clouds."""
    counts = [len(decompose(shapes.cloud("table", seed=seed, noise=noise)).boxes)
              for seed in range(10)]
    assert counts == [5] * 10, counts


@pytest.mark.parametrize("name", ["table", "mug", "duck", "L", "view"])
def test_splits_turned_down_by_a_bound_are_the_ones_the_fits_turn_down(name):
    """A split whose halves' hulls (or a box too small a share of the whole, or one half's box
    and the other's hull) already leave Θ ≥ gain is turned down before its boxes are fitted:
    the same boxes and steps as with every split fitted, each bound at most the fitted Θ, and
    the reason says it is a bound."""
    from boxgrasp.decompose import (
        GAIN,
        GRID_CELLS,
        LOOKAHEAD_GAIN,
        MAX_BOXES,
        MAX_TRIES,
        _Splitter,
    )

    points = (view_cloud("paper_duck", 20_000, seed=3) if name == "view"
              else shapes.cloud(name, noise=0.002, seed=3))
    runs = []
    for bound in (True, False):
        splitter = _Splitter(points, GAIN, default_min_points(len(points)), MAX_BOXES,
                             MAX_TRIES, LOOKAHEAD_GAIN, "decomposition", GRID_CELLS)
        splitter.bound = bound
        runs.append(splitter.run())
    bounded, fitted = runs
    assert [p.indices.tolist() for p in bounded.boxes] == [p.indices.tolist()
                                                           for p in fitted.boxes]
    assert [s.code for s in bounded.steps] == [s.code for s in fitted.steps]
    for b, f in zip(bounded.steps, fitted.steps, strict=True):
        if b.code == "gain_too_small" and b.gain != f.gain:
            assert GAIN <= b.gain <= f.gain + 1e-12
            assert "Θ ≥" in b.reason
    assert all("Θ =" in s.reason for s in fitted.steps if s.code == "gain_too_small")
    if name == "table":  # its legs are small shares of the whole: turned down unfitted
        assert sum("Θ ≥" in s.reason for s in bounded.steps) >= 4
    else:  # a part kept whole: the larger half's box and the other's hull already say so
        assert any("one half's box, the other's convex hull" in s.reason
                   for s in bounded.steps)


@pytest.mark.parametrize("seed", range(5))
def test_every_cut_of_a_voxel_block_against_its_halves_cut_out(seed):
    # The compiled cut tables against the halves themselves: for every cut along every axis,
    # the two parts' bounding volumes (voxels) from np.nonzero, the paper's area ratio from
    # the two face grids, and the occupancy jump between neighbouring layers of each grid.
    from boxgrasp.decompose import _best_volumes, _Cuts

    rng = np.random.default_rng(seed)
    shape = tuple(rng.integers(1, 9, 3))
    block = rng.random(shape) < rng.uniform(0.05, 0.4)
    block[tuple(rng.integers(0, n) for n in shape)] = True
    cuts = _Cuts(block)

    def bounds(part):
        if not part.any():
            return None
        index = np.nonzero(part)
        return np.array([i.max() - i.min() + 1 for i in index])

    assert cuts.whole == np.prod(bounds(block))
    for axis in range(3):
        assert len(cuts.volumes[axis]) == shape[axis] - 1
        for k in range(1, shape[axis]):
            below, above = np.split(block, [k], axis=axis)
            a, b = bounds(below), bounds(above)
            expected = np.inf if a is None or b is None else np.prod(a) + np.prod(b)
            assert cuts.volumes[axis][k - 1] == expected
            for face_axis, ratios, jumps in cuts.faces[axis]:
                span = 3 - axis - face_axis  # the face grid's other axis
                grid = block.any(axis=face_axis)  # axes (axis, span) in increasing order
                if axis > span:
                    grid = grid.T
                if a is None or b is None:
                    assert ratios[k - 1] == np.inf
                else:
                    whole = bounds(block)
                    area = a[axis] * a[span] + b[axis] * b[span]
                    assert ratios[k - 1] == area / max(whole[axis] * whole[span], 1)
                layers = grid.sum(axis=1)
                assert jumps[k - 1] == abs(layers[k] - layers[k - 1]) / shape[span]
    # Many blocks at once: each one's bounding volume and its best single cut, as alone.
    blocks = np.stack([block, np.roll(block, 1, axis=0), np.zeros(shape, bool) | block[0:1]])
    whole, best = _best_volumes(blocks)
    for one, w, b in zip(blocks, whole, best, strict=True):
        alone = _Cuts(one)
        assert w == alone.whole and b == alone.best_volume()


@pytest.mark.parametrize("seed", range(4))
def test_a_cloud_moved_by_a_tenth_of_a_nanometre_gives_the_same_boxes(seed):
    # A T's faces are flat: many of its rectangles tie, and which hull edge a search keeps
    # for them turns on the last bits of the points (a float32 cloud sent as PCD text moves
    # them by ~1e-10 m). Each box's frame depends on the box alone, so the cuts do not.
    from boxgrasp.decompose import fit_and_split

    points = shapes.cloud("T", n=4000, seed=seed)
    moved = points + np.random.default_rng(seed).normal(size=points.shape) * 1e-10

    def boxes(cloud):
        parts = fit_and_split(cloud).boxes
        return sorted((*np.round(p.box.center, 6), *np.round(p.box.extents, 6)) for p in parts)

    assert boxes(moved) == boxes(points)


def test_layer_sums_are_numpys_running_sums():
    from boxgrasp.decompose import _layer_sums

    rng = np.random.default_rng(4)
    for shape in [(1, 1, 1), (3, 1, 7), (9, 4, 2), (12, 12, 12)]:
        counts = rng.integers(0, 5, shape)
        expected = np.concatenate([np.cumsum(counts.sum(axis=tuple(a for a in range(3) if a != k)))
                                   for k in range(3)])
        np.testing.assert_array_equal(_layer_sums(counts), expected)


def test_cut_picks_are_numpys_first_least_and_greatest():
    from boxgrasp.decompose import _cut_picks

    rng = np.random.default_rng(8)
    for cuts in [(3, 0, 5), (1, 1, 1), (7, 4, 2), (0, 0, 3)]:
        count = sum(cuts)
        starts = np.cumsum([0, *cuts])
        ratios = rng.integers(0, 3, (2, count)).astype(float)  # ties
        ratios[ratios == 2] = np.inf
        jumps = rng.integers(0, 3, (2, count)) / 4
        volumes = np.where(rng.random(count) < 0.3, np.inf, rng.integers(1, 4, count))
        lows, highs, least = _cut_picks(ratios, jumps, volumes.astype(float), starts)
        for a in range(3):
            part = slice(starts[a], starts[a + 1])
            if not cuts[a]:
                assert (lows[a] == 0).all() and (highs[a] == 0).all() and least[a] == 0
                continue
            assert least[a] == np.argmin(volumes[part])
            for j in range(2):
                assert lows[a, j] == np.argmin(ratios[j, part])
                assert highs[a, j] == np.argmax(jumps[j, part])
