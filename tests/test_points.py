import numpy as np
import pytest

from boxgrasp import InputError, preprocess
from boxgrasp.points import (
    as_points,
    column_max,
    column_mean,
    column_min,
    column_sum,
    floor_cells,
    minus,
    pick,
    plus,
    row_all,
    row_any,
    row_max,
    row_min,
    row_norm,
    scaled_cells,
    statistical_outliers,
    voxel_downsample,
)


@pytest.mark.parametrize(
    ("points", "code"),
    [
        (np.zeros((0, 3)), "too_few_points"),
        (np.zeros((3, 3)), "too_few_points"),
        (np.zeros((10, 2)), "bad_shape"),
        (np.zeros(12), "bad_shape"),
        ([[1, 2, 3], [4, 5]], "bad_type"),
        ("not points", "bad_type"),
        (np.full((10, 3), np.nan), "too_few_points"),
    ],
)
def test_bad_input_raises_one_exception_type(points, code):
    with pytest.raises(InputError) as error:
        preprocess(points)
    assert error.value.code == code
    assert error.value.field == "points"
    assert "points" in str(error.value)


def test_as_points_rejects_non_finite_with_count():
    points = np.zeros((10, 3))
    points[[2, 5], 1] = np.inf
    with pytest.raises(InputError, match="2 points with NaN or infinite"):
        as_points(points)


def test_preprocess_drops_and_counts_non_finite(rng):
    points = rng.normal(size=(100, 3))
    points[[1, 7, 9]] = np.nan
    points[20, 2] = -np.inf
    clean, report = preprocess(points)
    assert clean.shape == (96, 3)
    assert np.isfinite(clean).all()
    assert (report.input, report.nonfinite, report.output) == (100, 4, 96)


def test_voxel_downsample_merges_points_per_voxel():
    points = np.array([[0.001, 0.001, 0.001], [0.002, 0.002, 0.002], [0.5, 0.5, 0.5]])
    merged = voxel_downsample(points, 0.01)
    assert len(merged) == 2
    assert np.allclose(np.sort(merged[:, 0]), [0.0015, 0.5])
    with pytest.raises(InputError, match="voxel_size"):
        voxel_downsample(points, 0.0)


def test_statistical_outliers_finds_far_points(rng):
    cloud = rng.normal(scale=0.01, size=(2000, 3))
    far = rng.normal(scale=0.01, size=(5, 3)) + 1.0
    mask = statistical_outliers(np.concatenate([cloud, far[:1]]))
    assert mask[-1]
    assert mask[:-1].mean() < 0.1
    clean, report = preprocess(np.concatenate([cloud, far[:1]]), remove_outliers=True)
    assert report.outliers == int(mask.sum())
    assert len(clean) == 2001 - report.outliers


def test_cleaning_that_leaves_too_little_is_an_error():
    points = np.array([[0, 0, 0], [0, 0, 0.001], [0, 0.001, 0], [0.001, 0, 0], [9, 9, 9.0]])
    with pytest.raises(InputError, match="left after cleaning"):
        preprocess(points, voxel_size=1.0)


def test_fill_behind_makes_a_single_view_solid():
    from boxgrasp import mvbb
    from boxgrasp.decompose import decompose
    from boxgrasp.scene import fill_behind
    from boxgrasp.teacher.clouds import Camera, single_view

    rng = np.random.default_rng(0)
    # The surface of a 5 x 4 x 6 cm block; a camera at a corner sees three faces.
    local = rng.uniform(-0.5, 0.5, (30000, 3))
    axis = rng.integers(0, 3, 30000)
    local[np.arange(30000), axis] = rng.choice([-0.5, 0.5], 30000)
    surface = local * [0.05, 0.04, 0.06] + [0, 0, 0.03]
    eye = np.array([0.4, -0.3, 0.4])
    seen = surface[single_view(surface, Camera(eye, np.array([0, 0, 0.03])))]
    seen = seen + rng.normal(scale=0.001, size=seen.shape)  # depth noise
    filled = fill_behind(seen, eye, layers=3, max_seeds=len(seen))
    assert filled.shape == (4 * len(seen), 3)
    assert len(fill_behind(seen, eye, layers=2, max_seeds=1000)) < len(seen) + 2 * 2000
    assert mvbb(seen).contains(filled, tolerance=1e-6).all()  # never past the view's box
    assert len(decompose(filled).boxes) == 1
    box = mvbb(filled)
    assert box.volume == pytest.approx(mvbb(seen).volume, rel=0.02)
    assert 0.9 < box.volume / (0.05 * 0.04 * 0.06) < 1.6  # 1 mm noise pads each side


def test_fill_behind_with_up_fills_an_upright_box_down_to_the_support():
    from boxgrasp.decompose import decompose
    from boxgrasp.mvbb import upright_box
    from boxgrasp.scene import fill_behind
    from boxgrasp.teacher.clouds import Camera, single_view

    rng = np.random.default_rng(1)
    # A 6 x 3 x 2.5 cm bar lying on a table at z = 0, turned 30° about z, seen from above at
    # an angle: only its top and two sides, none of its bottom.
    yaw = np.radians(30)
    turn = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    local = rng.uniform(-0.5, 0.5, (30000, 3))
    axis = rng.integers(0, 3, 30000)
    local[np.arange(30000), axis] = rng.choice([-0.5, 0.5], 30000)
    surface = (local * [0.06, 0.03, 0.025]) @ turn.T + [0, 0, 0.0125]
    eye = np.array([0.35, -0.3, 0.35])
    seen = surface[single_view(surface, Camera(eye, np.array([0, 0, 0.01])))]
    seen = seen[seen[:, 2] > 0.002]  # what the segmentation leaves above the table
    box = upright_box(seen, [0, 0, 1], floor=0.0)
    assert np.allclose(box.rotation[:, 2], [0, 0, 1])
    assert np.allclose(np.sort(box.extents), [0.025, 0.03, 0.06], atol=0.002)
    assert box.center[2] - box.extents[2] / 2 == pytest.approx(0.0, abs=1e-9)
    filled = fill_behind(seen, eye, up=[0, 0, 1], floor=0.0)
    assert box.contains(filled, tolerance=1e-6).all()
    parts = decompose(filled).boxes
    assert len(parts) == 1
    assert abs(parts[0].box.rotation[:, np.argmin(parts[0].box.extents)] @ [0, 0, 1]) > 0.99


def test_coordinates_past_the_limit_are_refused_with_the_limit():
    points = np.random.default_rng(0).uniform(-0.1, 0.1, (100, 3))
    points[5] = [1.7e308, 0.0, 0.0]  # finite, but it would overflow every product
    with pytest.raises(InputError, match="beyond ±10000 m") as caught:
        preprocess(points)
    assert caught.value.field == "points" and caught.value.code == "out_of_range"


@pytest.mark.parametrize("count", [1, 2, 7, 8, 9, 1000, 65_537])
def test_column_and_row_reductions_give_numpys_values_bit_for_bit(count):
    # The planner's results must not move by a rounding when a reduction is taken a column
    # at a time: each helper equals the numpy call it replaces exactly, float for float.
    rng = np.random.default_rng(count)
    points = rng.standard_normal((count, 3)) * rng.random((count, 1)) * 10 + [1e3, -2.0, 0.5]
    points[0, 1] = -np.inf
    assert np.array_equal(column_min(points), points.min(axis=0))
    assert np.array_equal(column_max(points), points.max(axis=0))
    assert np.array_equal(row_min(points), points.min(axis=1))
    finite = points.copy()
    finite[0, 1] = 0.25
    assert np.array_equal(column_mean(finite), finite.mean(axis=0))  # the compiled sums
    assert np.array_equal(column_mean(finite[::2]), finite[::2].mean(axis=0))  # a view
    assert np.array_equal(row_norm(finite), np.linalg.norm(finite, axis=1))
    cells = np.floor(finite * 7).astype(np.int64)
    assert np.array_equal(column_max(cells), cells.max(axis=0))
    assert column_max(cells).dtype == np.int64
    flags = finite > 0
    assert np.array_equal(row_all(flags), flags.all(axis=1))
    assert np.array_equal(row_all(flags[:, :2]), flags[:, :2].all(axis=1))
    assert np.array_equal(row_any(flags), flags.any(axis=1))
    assert np.array_equal(column_sum(finite), finite.sum(axis=0))
    assert np.array_equal(column_sum(finite[::2]), finite[::2].sum(axis=0))
    # Over the last axis of more dimensions (hands by parts, sample points by boxes), with
    # signed zeros and infinities (the least and greatest taken left to right, as numpy's).
    stacked = points[:, None] * np.array([[1.0, -1.0, 0.0], [-0.0, 2.0, np.inf]])
    stacked[0] = [[0.0, -0.0, 0.0], [-0.0, 0.0, 5.0]]  # ties of zeros of either sign
    assert np.array_equal(row_min(stacked), stacked.min(axis=-1), equal_nan=True)
    assert np.array_equal(row_max(stacked), stacked.max(axis=-1), equal_nan=True)
    assert np.array_equal(np.signbit(row_min(stacked)), np.signbit(stacked.min(axis=-1)))
    assert np.array_equal(np.signbit(row_max(stacked)), np.signbit(stacked.max(axis=-1)))
    assert np.array_equal(row_all(stacked > 0), (stacked > 0).all(axis=-1))
    assert np.array_equal(row_any(stacked > 0), (stacked > 0).any(axis=-1))


@pytest.mark.parametrize("count", [1, 5, 1000, 65_537])
def test_grid_cells_are_numpys_arithmetic_bit_for_bit(count):
    # The compiled cells of the collision filter's thinning (float64) and of the clusters
    # (float32, numpy's float32 arithmetic with the scale as a float32), and the numpy
    # fallback for any other dtype or layout.
    rng = np.random.default_rng(count)
    points = rng.standard_normal((count, 3)) * 0.2 + [0.3, -0.2, 0.05]
    low = column_min(points)
    assert np.array_equal(floor_cells(points, low, 0.004),
                          np.floor((points - low) / 0.004).astype(np.int64))
    assert np.array_equal(floor_cells(points[::2], low, 0.004),
                          np.floor((points[::2] - low) / 0.004).astype(np.int64))
    single = points.astype(np.float32)
    low = column_min(single)
    assert low.dtype == np.float32
    assert np.array_equal(scaled_cells(single, low, 1 / 0.01),
                          ((single - low) * (1 / 0.01)).astype(np.int64))
    assert np.array_equal(scaled_cells(points, column_min(points), 1 / 0.01),
                          ((points - column_min(points)) * (1 / 0.01)).astype(np.int64))


def test_offsets_and_picks_are_numpys_operations_a_column_at_a_time():
    rng = np.random.default_rng(3)
    points = rng.standard_normal((5000, 3)) * 7
    offset = rng.standard_normal(3)
    assert np.array_equal(minus(points, offset), points - offset)
    assert np.array_equal(plus(points, offset), points + offset)
    single = points.astype(np.float32)
    assert minus(single, offset).dtype == (single - offset).dtype
    assert np.array_equal(minus(single, offset), single - offset)
    assert np.array_equal(minus(points[0], offset), points[0] - offset)  # other shapes too
    mask = rng.random(5000) < 0.3
    index = rng.integers(0, 5000, 700)
    assert np.array_equal(pick(points, mask), points[mask])
    assert np.array_equal(pick(points, index), points[index])
    assert np.array_equal(pick(points.T, mask, axis=1), points.T[:, mask])
    assert np.array_equal(pick(np.arange(5000), mask), np.flatnonzero(mask))


def test_least_and_greatest_at_are_numpys_unbuffered_at():
    from boxgrasp.points import greatest_at, least_at

    rng = np.random.default_rng(0)
    for _ in range(50):
        size = int(rng.integers(1, 300))
        index = rng.integers(0, size, int(rng.integers(0, 2000)))
        values = rng.normal(size=len(index))
        low, high = np.full(size, np.inf), np.full(size, -np.inf)
        np.minimum.at(low, index, values)
        np.maximum.at(high, index, values)
        np.testing.assert_array_equal(least_at(index, values, size), low)
        np.testing.assert_array_equal(greatest_at(index, values, size), high)
