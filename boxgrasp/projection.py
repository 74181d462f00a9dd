"""Projection grids of box faces (Huebner & Kragic, IROS 2008, Section III-D).

A face is described by a fixed ``cells x cells`` grid (default 15 × 15): each cell holds the
minimum distance of the box's points that fall in it to the face plane, divided by the box's
depth along the face normal, so 0 is a point on the face and 1 a point on the opposite face.
**Empty cells hold 1.0** (:data:`EMPTY`): nothing was seen between the face and the far side.
Row ``i`` runs along the face's ``edges[0]``, column ``j`` along ``edges[1]``, both from the
negative to the positive end.

The learned ranking sees a face through the hand: the grid in the hand frame (rows along the
closing direction y, columns along x) plus the box dimensions as seen from the face (width along
y, length along x, depth) — 228 features for 15 × 15. The four orientations of a face are
rotations of one grid (``np.rot90(grid, -k)`` for orientation ``k · 90°``), never recomputed.
"""

from __future__ import annotations

import functools

import numpy as np

from boxgrasp.box import FACE_SIDES, Box
from boxgrasp.compiled import compiled
from boxgrasp.hypotheses import Hypotheses

CELLS = 15
EMPTY = 1.0
#: Boxes with more points than this are gridded from an even stride of them.
MAX_GRID_POINTS = 8192  # ~36 per cell of a 15 x 15 grid


def face_grids(box: Box, points: np.ndarray, cells: int = CELLS) -> np.ndarray:
    """The six faces' grids ``(6, cells, cells)`` of ``box`` from its ``points (n, 3)``, faces in
    :data:`~boxgrasp.box.FACE_NAMES` order.

    The two faces across an axis share their cells (one grid the other's transpose), and a
    cell's least distance to either is the distance of its point farthest along the axis or
    of its nearest: one pass over the points' box-frame coordinates finds both for all three
    axes (:func:`_cell_extremes`), the distances taken on the cells only (the same numbers:
    the distance is monotonic in the coordinate, in floating point too)."""
    stride = max(1, len(points) // MAX_GRID_POINTS)
    local = np.ascontiguousarray(box.to_local(points[::stride]).T)  # (3, n): a row each
    half, extents = box.half_extents, box.extents
    size = cells * cells
    highest, lowest = _cell_extremes(local, np.ascontiguousarray(half, dtype=float),
                                     np.ascontiguousarray(extents, dtype=float), cells)
    grids = np.empty((6, cells, cells))
    for axis in range(3):
        cut = slice(axis * size, (axis + 1) * size)
        far = highest[cut].reshape(cells, cells)
        near = lowest[cut].reshape(cells, cells).T  # the - face's rows run along `second`
        with np.errstate(invalid="ignore"):
            grids[2 * axis] = (half[axis] - far) / extents[axis]
            grids[2 * axis + 1] = (half[axis] + near) / extents[axis]
    return np.where(np.isfinite(grids), np.clip(grids, 0.0, 1.0), EMPTY)


def oriented(grid: np.ndarray, orientation: int) -> np.ndarray:
    """A face grid in the hand frame of orientation ``orientation · 90°``."""
    return np.rot90(grid, -orientation)


def features(
    hypotheses: Hypotheses, which: np.ndarray, grids: dict[int, np.ndarray], boxes: list[Box]
) -> np.ndarray:
    """Feature rows ``(len(which), cells² + 3)`` for the hypotheses ``which``, from the per-box
    grids ``{box: (6, cells, cells)}``: the oriented grid, then width, length and depth."""
    if not len(which):
        cells = next(iter(grids.values())).shape[-1] if grids else CELLS
        return np.zeros((0, cells * cells + 3))
    which = np.asarray(which)
    # One row per (box, face, orientation): a hypothesis in both pre-shapes shares it, and
    # its width is the face's extent along the closing, the same for both. All rows at once:
    # each face's grid turned by a permutation of its cells (np.rot90's), the face's length
    # from its box's extents (as Box.faces gives them).
    keys = (hypotheses.box[which] * 6 + hypotheses.face[which]) * 4 + hypotheses.orientation[which]
    unique, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    b, f, k = unique // 24, unique // 4 % 6, unique % 4
    listed = list(grids)
    stacked = np.stack([grids[box] for box in listed])  # (G, 6, cells, cells)
    cells = stacked.shape[-1]
    at = np.zeros(max(listed) + 1, dtype=np.intp)
    at[listed] = np.arange(len(listed))
    flat = stacked[at[b], f].reshape(len(unique), cells * cells)
    turned = np.take_along_axis(flat, _turns(cells)[k], axis=1)
    extents = np.array([boxes[box].extents for box in range(max(b) + 1)])[b]  # (K, 3)
    sides = FACE_SIDES[f]
    rows = np.arange(len(unique))
    length = np.where(k % 2 == 0, extents[rows, sides[:, 1]], extents[rows, sides[:, 0]])
    one = which[first]  # a hypothesis of each row: its width and depth are the face's
    dims = np.column_stack([hypotheses.width[one], length, hypotheses.depth[one]])
    return np.concatenate([turned, dims], axis=1)[inverse.ravel()]


@functools.cache
def _turns(cells: int) -> np.ndarray:
    """``(4, cells²)``: for each orientation ``k``, the cells of a face's grid, flattened, in
    the order :func:`oriented` turns them to."""
    grid = np.arange(cells * cells).reshape(cells, cells)
    return np.stack([oriented(grid, k).ravel() for k in range(4)])


@compiled("Tuple((f8[::1], f8[::1]))(f8[:, ::1], f8[::1], f8[::1], i8)")
def _cell_extremes(local, half, extents, cells):  # pragma: no cover - compiled; face_grids
    """For each axis and each cell of the grid over the other two (the next axis along the
    rows, cell ``(axis, i, j)`` at ``axis * cells² + i * cells + j``): the greatest and the
    least coordinate along the axis of the points ``local (3, n)`` (box frame, centred; half
    extents ``half``) in it; -inf and inf where it is empty. A point on or past a face falls
    in the cell inside it."""
    size = cells * cells
    highest = np.full(3 * size, -np.inf)
    lowest = np.full(3 * size, np.inf)
    index = np.empty(3, dtype=np.int64)
    for m in range(local.shape[1]):
        for axis in range(3):
            unit = min(max((local[axis, m] + half[axis]) / extents[axis], 0.0), 1.0 - 1e-12)
            index[axis] = int(unit * cells)  # in [0, cells): truncation floors
        for axis in range(3):
            key = axis * size + index[(axis + 1) % 3] * cells + index[(axis + 2) % 3]
            value = local[axis, m]
            highest[key] = max(highest[key], value)
            lowest[key] = min(lowest[key], value)
    return highest, lowest
