"""Point-cloud validation and cleaning (step 1 of the method, before the boxes).

Points are ``(N, 3)`` float arrays in metres. Nothing here loops over points in Python.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from boxgrasp.compiled import compiled
from boxgrasp.errors import InputError
from boxgrasp.limits import MAX_COORDINATE

#: The fewest points a box can be fitted to (a tetrahedron's worth).
MIN_POINTS = 4

#: Defaults of the statistical outlier filter (the values PCL and Open3D document): a point is an
#: outlier when its mean distance to its ``k`` nearest neighbours is more than ``std_ratio``
#: standard deviations above the mean of that distance over the cloud.
OUTLIER_NEIGHBOURS = 16
OUTLIER_STD_RATIO = 2.0


def _as_array(points, field: str) -> np.ndarray:
    """``points`` as a float64 ``(N, 3)`` array, or :class:`InputError` naming ``field``."""
    try:
        array = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"{field} must be an (N, 3) array of numbers: {exc}", field=field, code="bad_type"
        ) from None
    if array.ndim != 2 or array.shape[1] != 3:
        raise InputError(
            f"{field} must have shape (N, 3), got {array.shape}", field=field, code="bad_shape"
        )
    return array


def as_points(points, *, field: str = "points", min_points: int = 1) -> np.ndarray:
    """Validate ``points`` and return them as a float64 ``(N, 3)`` array (no copy if possible).

    Raises :class:`InputError` for anything that is not a non-empty ``(N, 3)`` array of finite
    numbers with at least ``min_points`` rows. Non-finite values are an error here; use
    :func:`drop_nonfinite` (or :func:`preprocess`) first to drop them instead.
    """
    array = _as_array(points, field)
    if len(array) < min_points:
        raise InputError(
            f"{field} has {len(array)} points; at least {min_points} are needed",
            field=field,
            code="too_few_points",
        )
    if _all_finite(array):
        return array
    finite = np.isfinite(array).all(axis=1)
    if not finite.all():
        raise InputError(
            f"{field} contains {int((~finite).sum())} points with NaN or infinite coordinates",
            field=field,
            code="non_finite",
        )
    return array


def drop_nonfinite(points, *, field: str = "points") -> tuple[np.ndarray, int]:
    """Return the finite rows of an ``(N, 3)`` array and how many rows were dropped."""
    array = _as_array(points, field)
    if _all_finite(array):
        return array, 0
    finite = np.isfinite(array).all(axis=1)
    dropped = int(len(array) - finite.sum())
    return (array if dropped == 0 else array[finite]), dropped


# --- Reductions across the short axis of an (N, k) array ------------------------------------
# numpy reduces an (N, 3) array along either axis in a slow loop: the min of 65k points over
# axis 0 takes 2 ms, column by column 0.1 ms. These give the values of the reductions they
# stand for (the same floating-point operations in the same order), a column at a time.

def column_min(array: np.ndarray) -> np.ndarray:
    """``array.min(axis=0)`` of an ``(N, k)`` array (N >= 1)."""
    return np.array([array[:, k].min() for k in range(array.shape[1])])


def column_max(array: np.ndarray) -> np.ndarray:
    """``array.max(axis=0)`` of an ``(N, k)`` array (N >= 1)."""
    return np.array([array[:, k].max() for k in range(array.shape[1])])


def column_mean(array: np.ndarray) -> np.ndarray:
    """``array.mean(axis=0)`` of a float64 ``(N, k)`` array (N >= 1): numpy sums axis 0 row
    after row, as a running sum does (:func:`_running_sums`: a cumulative sum's last values,
    without the array of the others)."""
    if array.dtype == np.float64 and array.ndim == 2 and array.flags.c_contiguous:
        return _running_sums(array) / len(array)
    return np.array([np.cumsum(array[:, k])[-1] for k in range(array.shape[1])]) / len(array)


def column_sum(array: np.ndarray) -> np.ndarray:
    """``array.sum(axis=0)`` of an ``(N, k)`` array (N >= 1; see :func:`column_mean`)."""
    if array.dtype == np.float64 and array.ndim == 2 and array.flags.c_contiguous:
        return _running_sums(array)
    return array.sum(axis=0)


@compiled("f8[::1](f8[:, ::1])")
def _running_sums(array):  # pragma: no cover - compiled; see column_mean
    """Each column's sum, row after row from the first (``np.cumsum``'s last value)."""
    out = np.zeros(array.shape[1])
    for k in range(array.shape[1]):
        total = array[0, k]
        for i in range(1, array.shape[0]):
            total += array[i, k]
        out[k] = total
    return out


def minus(array: np.ndarray, vector) -> np.ndarray:
    """``array - vector`` of an ``(N, k)`` array and a ``(k,)`` vector (broadcast along a
    short row, numpy's subtraction is as slow as its reductions)."""
    return _by_column(np.subtract, array, vector)


def plus(array: np.ndarray, vector) -> np.ndarray:
    """``array + vector`` of an ``(N, k)`` array and a ``(k,)`` vector."""
    return _by_column(np.add, array, vector)


def _by_column(operation: np.ufunc, array: np.ndarray, vector) -> np.ndarray:
    vector = np.asarray(vector)
    if array.ndim != 2 or vector.shape != array.shape[1:]:
        return operation(array, vector)  # any other shapes: numpy's broadcasting
    out = np.empty(array.shape, np.result_type(array, vector))
    for k in range(array.shape[1]):
        operation(array[:, k], vector[k], out=out[:, k])
    return out


def pick(array: np.ndarray, which, axis: int = 0) -> np.ndarray:
    """``array[which]`` (along ``axis``) by a boolean mask or an index array: numpy's
    indexing copies several times slower than ``compress`` and ``take`` (a mask over 250k
    points: 1.3 ms against 0.2 ms; rows of three: 2 ms against 0.4 ms)."""
    which = np.asarray(which)
    if not isinstance(array, np.ndarray):
        array = np.asarray(array)
    # The methods, not np.compress and np.take: their dispatch costs a microsecond a call.
    if which.dtype == bool:
        return array.compress(which, axis=axis)
    return array.take(which, axis=axis)


def row_norm(array: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(array, axis=1)`` of an ``(N, 3)`` array (squares summed left to
    right)."""
    x, y, z = array[:, 0], array[:, 1], array[:, 2]
    return np.sqrt((x * x + y * y) + z * z)


# Reductions over a short last axis (a point's three coordinates, a hand's three parts, a
# few boxes): numpy's loop over an axis of three costs some 5x an operation on each of its
# slices. These give the same values (the logical ones, and the least and greatest, taken
# left to right as numpy's reduction takes them).

def row_all(array: np.ndarray) -> np.ndarray:
    """``array.all(axis=-1)`` of a boolean ``(..., k)`` array (k >= 1)."""
    out = array[..., 0].copy()
    for k in range(1, array.shape[-1]):
        out &= array[..., k]
    return out


def row_any(array: np.ndarray) -> np.ndarray:
    """``array.any(axis=-1)`` of a boolean ``(..., k)`` array (k >= 1)."""
    out = array[..., 0].copy()
    for k in range(1, array.shape[-1]):
        out |= array[..., k]
    return out


def row_min(array: np.ndarray) -> np.ndarray:
    """``array.min(axis=-1)`` of a ``(..., k)`` array (k >= 1)."""
    out = array[..., 0].copy()
    for k in range(1, array.shape[-1]):
        np.minimum(out, array[..., k], out=out)
    return out


def row_max(array: np.ndarray) -> np.ndarray:
    """``array.max(axis=-1)`` of a ``(..., k)`` array (k >= 1)."""
    out = array[..., 0].copy()
    for k in range(1, array.shape[-1]):
        np.maximum(out, array[..., k], out=out)
    return out


def _all_finite(array: np.ndarray) -> bool:
    """True when every value is finite, in one pass: a NaN or inf makes the sum non-finite
    (an overflowing sum of finite values only sends the caller to the exact check)."""
    return bool(np.isfinite(array.sum()))


def voxel_downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Replace the points in each cubic voxel of side ``voxel_size`` (m) by their centroid.

    Takes and returns ``(N, 3)`` / ``(M, 3)`` arrays, ``M <= N``; the output order follows the
    voxels' lexicographic order.
    """
    if not voxel_size > 0:
        raise InputError(
            f"voxel_size must be > 0 m, got {voxel_size}", field="voxel_size", code="out_of_range"
        )
    cells = np.floor((points - points.min(axis=0)) / voxel_size).astype(np.int64)
    _, inverse, counts = np.unique(cells, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((len(counts), 3))
    for axis in range(3):
        sums[:, axis] = np.bincount(inverse, weights=points[:, axis], minlength=len(counts))
    return sums / counts[:, None]


def statistical_outliers(
    points: np.ndarray, *, k: int = OUTLIER_NEIGHBOURS, std_ratio: float = OUTLIER_STD_RATIO
) -> np.ndarray:
    """Boolean mask ``(N,)`` of the points that the statistical outlier filter removes."""
    if k < 1:
        raise InputError(f"outlier k must be >= 1, got {k}", field="k", code="out_of_range")
    if not std_ratio > 0:
        raise InputError(
            f"outlier std_ratio must be > 0, got {std_ratio}", field="std_ratio",
            code="out_of_range",
        )
    k = min(k, len(points) - 1)
    if k < 1:
        return np.zeros(len(points), dtype=bool)
    distances, _ = cKDTree(points).query(points, k=k + 1)
    mean_distance = distances[:, 1:].mean(axis=1)
    limit = mean_distance.mean() + std_ratio * mean_distance.std()
    return mean_distance > limit


@dataclass(frozen=True)
class CleanReport:
    """What :func:`preprocess` removed, in points."""

    input: int
    nonfinite: int
    merged_by_voxels: int
    outliers: int
    output: int


def preprocess(
    points,
    *,
    voxel_size: float | None = None,
    remove_outliers: bool = False,
    outlier_neighbours: int = OUTLIER_NEIGHBOURS,
    outlier_std_ratio: float = OUTLIER_STD_RATIO,
    min_points: int = MIN_POINTS,
    field: str = "points",
) -> tuple[np.ndarray, CleanReport]:
    """Clean a raw cloud: drop NaN/inf rows, optionally voxel-downsample, optionally drop outliers.

    Defaults: no downsampling (``voxel_size=None``) and no outlier filter
    (``remove_outliers=False``) — the decomposition itself drops sparse far clusters as noise,
    and both filters cost more than the rest of a plan on large clouds. When enabled, the
    outlier filter uses ``outlier_neighbours=16`` and ``outlier_std_ratio=2.0``.

    Returns the cleaned ``(M, 3)`` float64 array and a :class:`CleanReport`. Raises
    :class:`InputError` when the input is not ``(N, 3)`` numbers or fewer than ``min_points``
    points remain (at any stage), with a message naming what removed them.
    """
    array, nonfinite = drop_nonfinite(points, field=field)
    n_input = len(array) + nonfinite
    if len(array) and float(np.abs(array).max()) > MAX_COORDINATE:
        raise InputError(f"{field} has coordinates beyond ±{MAX_COORDINATE:g} m (the largest is "
                         f"{float(np.abs(array).max()):.3g} m)", field=field,
                         code="out_of_range")
    if len(array) < min_points:
        detail = f" after dropping {nonfinite} non-finite points" if nonfinite else ""
        raise InputError(
            f"{field} has {len(array)} usable points{detail}; at least {min_points} are needed",
            field=field,
            code="too_few_points",
        )
    merged = 0
    if voxel_size is not None:
        before = len(array)
        array = voxel_downsample(array, voxel_size)
        merged = before - len(array)
    outliers = 0
    if remove_outliers:
        mask = statistical_outliers(array, k=outlier_neighbours, std_ratio=outlier_std_ratio)
        outliers = int(mask.sum())
        array = array[~mask]
    if len(array) < min_points:
        raise InputError(
            f"{field} has {len(array)} points left after cleaning; "
            f"at least {min_points} are needed",
            field=field,
            code="too_few_points",
        )
    report = CleanReport(n_input, nonfinite, merged, outliers, len(array))
    return array, report


def floor_cells(points: np.ndarray, low: np.ndarray, spacing: float) -> np.ndarray:
    """``np.floor(minus(points, low) / spacing).astype(np.int64)``: the grid cell of each of
    ``points (N, 3)`` from the corner ``low (3,)``, in one compiled pass for float64 points
    (numpy makes four arrays of them on the way)."""
    if points.dtype == np.float64 and points.ndim == 2 and points.flags.c_contiguous:
        return _floor_cells(points, np.ascontiguousarray(low, dtype=np.float64),
                            float(spacing))
    return np.floor(minus(points, low) / spacing).astype(np.int64)


def scaled_cells(points: np.ndarray, low: np.ndarray, scale: float) -> np.ndarray:
    """``(minus(points, low) * scale).astype(np.int64)`` (toward zero), in one compiled pass
    for float32 points (numpy's arithmetic of them, with ``scale`` as a float32)."""
    low = np.asarray(low)
    if (points.dtype == np.float32 and low.dtype == np.float32 and points.ndim == 2
            and points.flags.c_contiguous):
        return _scaled_cells(points, np.ascontiguousarray(low), np.float32(scale))
    return (minus(points, low) * scale).astype(np.int64)


@compiled("i8[:, ::1](f8[:, ::1], f8[::1], f8)")
def _floor_cells(points, low, spacing):  # pragma: no cover - compiled; see floor_cells
    out = np.empty(points.shape, dtype=np.int64)
    for i in range(points.shape[0]):
        for k in range(points.shape[1]):
            out[i, k] = np.int64(np.floor((points[i, k] - low[k]) / spacing))
    return out


@compiled("i8[:, ::1](f4[:, ::1], f4[::1], f4)")
def _scaled_cells(points, low, scale):  # pragma: no cover - compiled; see scaled_cells
    out = np.empty(points.shape, dtype=np.int64)
    for i in range(points.shape[0]):
        for k in range(points.shape[1]):
            out[i, k] = np.int64((points[i, k] - low[k]) * scale)
    return out


def least_at(index: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    """``(size,)`` float: the least of ``values (N,)`` at each ``index (N,)``, inf where none —
    ``np.minimum.at(np.full(size, np.inf), index, values)`` in one compiled pass (numpy's
    unbuffered ``at`` costs about 1 ms for 30k points)."""
    return _least_at(np.ascontiguousarray(index, dtype=np.int64),
                     np.ascontiguousarray(values, dtype=np.float64), int(size))


def greatest_at(index: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    """``(size,)`` float: the greatest of ``values (N,)`` at each ``index (N,)``, -inf where
    none (``np.maximum.at``; negation is exact)."""
    return -least_at(index, -np.asarray(values, dtype=np.float64), size)


@compiled("f8[::1](i8[::1], f8[::1], i8)")
def _least_at(index, values, size):  # pragma: no cover - compiled; see least_at
    out = np.full(size, np.inf)
    for i in range(index.shape[0]):
        if values[i] < out[index[i]]:
            out[index[i]] = values[i]
    return out
