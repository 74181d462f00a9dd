"""Approximate minimum-volume oriented bounding boxes, after Barequet & Har-Peled (2001).

The algorithm the ICRA 2008 paper uses, vectorised with numpy (its inner loops compiled,
:mod:`boxgrasp.compiled`):

1. A first frame from principal component analysis (PCA).
2. A representative sample of the cloud: for each pair of PCA axes, a ``sample_grid`` x
   ``sample_grid`` grid over that plane, and in every cell the two points extreme along the third
   axis (the "grid of extreme points" of the paper). This keeps the points of the convex hull that
   matter and throws away the interior at O(N) cost; the convex hull of the sample is then small.
3. An exhaustive search over a grid of directions in the PCA frame (the primitive integer vectors
   of ``{-g..g}^3``): for each direction, project the hull onto the plane perpendicular to it and
   take the minimum-area rectangle of that 2D hull (rotating calipers: a side of the optimal
   rectangle lies on a hull edge). Direction + rectangle give a box.
4. A few rounds of per-axis 2D refitting of the best box: hold one axis, refit the rectangle in
   the plane perpendicular to it, keep the result if the volume went down.
5. Grow the best frame's box to enclose *every* input point (one pass over all points), and never
   return a box larger than the PCA box.
6. Give the box a frame that depends on the box alone (axes longest first, turned to a fixed
   side): of its equivalent frames, the one the search keeps turns on the order of the hull's
   facets, and the decomposition's cuts and the hypotheses' faces follow the frame.

The hull of step 2's sample is a compiled quickhull (Qhull, through scipy, for a flat sample).

Points are ``(N, 3)`` float arrays in metres; the result is a :class:`~boxgrasp.box.Box`.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from boxgrasp.box import MIN_EXTENT, Box
from boxgrasp.compiled import compiled
from boxgrasp.points import as_points

#: Cells per side of each extreme-point sample grid (three grids, two points per cell at most).
SAMPLE_GRID = 10
#: Directions searched: primitive integer vectors in ``{-g..g}^3`` of the PCA frame (g=1: 13).
DIRECTION_GRID = 1
#: The normals of this many of the sample hull's largest facets are searched as axes too: the
#: optimal box often has a face flush with a hull facet.
FACET_AXES = 8
#: Hulls with at most this many vertices also search their edge directions and the cross
#: products of their edge pairs.
SMALL_HULL = 16
#: Clouds larger than this are searched on an even stride of their points (the box is still grown
#: over all of them).
SEARCH_POINTS = 16384
#: Upper bound on the rounds of per-axis refitting (it usually converges in two), and the
#: relative volume decrease below which a round counts as converged.
REFINE_ROUNDS = 3
REFINE_GAIN = 1e-5
#: How many of the best boxes of the search are refined (together, in one batch per round).
REFINE_STARTS = 2

_INDEX_BITS = 36  # point index in the low bits of a packed (coordinate, index) key
_QUANT_LEVELS = (1 << 26) - 1  # coordinate quantisation of the packed key (26 bits)
_INT64_MAX = np.iinfo(np.int64).max


def mvbb(
    points,
    *,
    sample_grid: int = SAMPLE_GRID,
    direction_grid: int = DIRECTION_GRID,
    refine_rounds: int = REFINE_ROUNDS,
) -> Box:
    """Approximate minimum-volume bounding box of ``points (N, 3)``; encloses every point.

    Coplanar or collinear points give a box padded to :data:`~boxgrasp.box.MIN_EXTENT`.
    Raises :class:`~boxgrasp.errors.InputError` for an empty, non-finite or wrongly shaped input.
    """
    array = as_points(points, min_points=1)
    return fit_columns(
        np.ascontiguousarray(array.T),
        sample_grid=sample_grid,
        direction_grid=direction_grid,
        refine_rounds=refine_rounds,
    )


def pca_box(points) -> Box:
    """The bounding box in the principal-axes frame of ``points (N, 3)`` (the reference)."""
    columns = np.ascontiguousarray(as_points(points, min_points=1).T)
    return Box.enclosing_columns(columns, principal_axes(columns))


def fit_columns(
    columns: np.ndarray,
    *,
    sample_grid: int = SAMPLE_GRID,
    direction_grid: int = DIRECTION_GRID,
    refine_rounds: int = REFINE_ROUNDS,
    search_points: int = SEARCH_POINTS,
    facet_axes: int = FACET_AXES,
    refine_starts: int = REFINE_STARTS,
) -> Box:
    """:func:`mvbb` on points given as a contiguous ``(3, N)`` array (no validation).

    The decomposition keeps its points in this layout: reductions along rows are several times
    faster than along the columns of an ``(N, 3)`` array.
    """
    frame, hull = search_hull(columns, sample_grid=sample_grid, search_points=search_points)
    return fit_hull(columns, frame, hull, direction_grid=direction_grid,
                    refine_rounds=refine_rounds, facet_axes=facet_axes,
                    refine_starts=refine_starts)


def search_hull(columns: np.ndarray, *, sample_grid: int = SAMPLE_GRID,
                search_points: int = SEARCH_POINTS) -> tuple[np.ndarray, _Hull]:
    """The first half of :func:`fit_columns`: the PCA frame ``(3, 3)`` of ``columns (3, N)``
    and the convex hull of their grid-extreme sample in it. The hull's :attr:`_Hull.volume`
    is a lower bound on the volume of any box around the points (the sample is a subset of
    them), which lets the decomposition turn down a split before fitting its boxes."""
    # The search runs on an even stride of at most ~2 * search_points points; only the final
    # box is grown over all of them. On dense clouds the stride changes the hull by less than
    # the point spacing, and it keeps the fit linear in N with a small constant.
    columns = np.ascontiguousarray(columns, dtype=float)
    stride = max(1, columns.shape[1] // search_points)
    # The frame, the sample and its hull in one compiled call (:func:`_search_kernel`; a
    # decomposition searches some ten hulls, and the steps' calls cost a quarter of them).
    frame, sample, simplices, _, normals, volume, ends, facets, vertices, edges = (
        _search_kernel(columns, max(1, columns.shape[1] // PRINCIPAL_POINTS), stride,
                       sample_grid))
    if len(simplices):
        return frame, _Hull.of(sample, simplices, normals, volume, ends, facets, vertices,
                               edges)
    # Too few points (every pair an edge), or a flat sample the quickhull declined (Qhull
    # answers).
    return frame, _Hull(sample, declined=len(sample) >= 5)


def fit_hull(columns: np.ndarray, frame: np.ndarray, hull: _Hull, *,
             direction_grid: int = DIRECTION_GRID, refine_rounds: int = REFINE_ROUNDS,
             facet_axes: int = FACET_AXES, refine_starts: int = REFINE_STARTS) -> Box:
    """The second half of :func:`fit_columns`, from :func:`search_hull`'s frame and hull:
    steps 3–5 in one compiled call (:func:`_fit_kernel`), then step 6."""
    axes = np.concatenate(
        [_directions(direction_grid), hull.large_facet_normals(facet_axes), hull.edge_axes()])
    lower, upper, rotation = _fit_kernel(
        np.ascontiguousarray(columns, dtype=float), np.ascontiguousarray(frame, dtype=float),
        np.ascontiguousarray(axes, dtype=float), hull.normals, hull.facets, hull.edges,
        hull.ends, hull.sample, hull.vertices, hull.facet_areas, MIN_EXTENT, refine_rounds,
        refine_starts, REFINE_GAIN)
    return _canonical(lower, upper, rotation)


@compiled("Tuple((f8[::1], f8[::1], f8[:, ::1]))(f8[:, ::1], f8[:, ::1], f8[:, ::1], "
          "f8[:, ::1], i8[:, ::1], f8[:, ::1], i8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], "
          "f8, i8, i8, f8)")
def _fit_kernel(columns, frame, axes, normals, facets, edges, ends, sample, vertices, areas,
                min_extent, refine_rounds, refine_starts,
                refine_gain):  # pragma: no cover - compiled; see fit_hull
    """Steps 3–5 of the module's algorithm: the rectangle around the hull for every axis of
    ``axes (K, 3)`` and the hull's own frame (the PCA frame, in which the sample is); the
    best ``refine_starts`` refined together, each axis of each held in turn and its
    rectangle refitted, a start keeping a refit that lowers its volume by ``refine_gain``;
    the best box and the PCA box grown over every point of ``columns (3, N)`` (world
    coordinates; ``frame`` the PCA frame), the smaller kept (the fit on a tie). Returns its
    bounds ``(3,)`` each and its frame ``(3, 3)``. (``areas``: twice the hull's facet areas,
    for :func:`_rectangles` to pass over the axes that cannot be among the best.)"""
    aligned = 1.0
    for k in range(3):
        lo, hi = vertices[0, k], vertices[0, k]
        for v in range(1, vertices.shape[0]):
            lo, hi = min(lo, vertices[v, k]), max(hi, vertices[v, k])
        aligned *= max(hi - lo, min_extent)
    volumes, rotations = _rectangles(axes, normals, facets, edges, ends, sample, vertices,
                                     min_extent, areas, aligned, refine_starts)
    count = volumes.shape[0]
    every = np.empty(count + 1)
    every[:count] = volumes
    every[count] = aligned
    starts = np.argsort(every, kind="mergesort")[:refine_starts]
    s = starts.shape[0]
    volume = np.empty(s)
    rotation = np.empty((s, 3, 3))
    for j in range(s):
        if starts[j] == count:
            volume[j] = aligned
            rotation[j] = np.eye(3)
        else:
            volume[j] = volumes[starts[j]]
            rotation[j] = rotations[starts[j]]
    held = np.empty((3 * s, 3))
    for _ in range(refine_rounds):
        for j in range(s):
            for a in range(3):
                for k in range(3):
                    held[3 * j + a, k] = rotation[j, k, a]
        refits, frames = _rectangles(held, normals, facets, edges, ends, sample, vertices,
                                     min_extent, areas, np.inf, 0)
        better = False
        for j in range(s):
            k = 3 * j
            for a in range(1, 3):
                if refits[3 * j + a] < refits[k]:
                    k = 3 * j + a
            if refits[k] < volume[j] * (1 - refine_gain):
                volume[j] = refits[k]
                rotation[j] = frames[k]
                better = True
        if not better:
            break
    best = 0
    for j in range(1, s):
        if volume[j] < volume[best]:
            best = j
    fitted = frame @ rotation[best]
    bounds = np.empty((2, 6))
    for a in range(6):
        f = fitted if a < 3 else frame
        c = a % 3
        r0, r1, r2 = f[0, c], f[1, c], f[2, c]
        lo, hi = np.inf, -np.inf
        for i in range(columns.shape[1]):
            t = r0 * columns[0, i] + r1 * columns[1, i] + r2 * columns[2, i]
            lo, hi = min(lo, t), max(hi, t)
        bounds[0, a], bounds[1, a] = lo, hi
    first, second = 1.0, 1.0
    for c in range(3):
        first *= max(bounds[1, c] - bounds[0, c], min_extent)
        second *= max(bounds[1, 3 + c] - bounds[0, 3 + c], min_extent)
    i = 3 if second < first else 0
    return bounds[0, i:i + 3].copy(), bounds[1, i:i + 3].copy(), fitted if i == 0 else frame.copy()


#: A fixed direction in no simple relation to the axes, whose side each box axis is turned
#: to (see :func:`_canonical`); its largest part is along z, so a vertical axis points up.
_SIDE = tuple((np.array([1.0, 1.6180339887498949, 2.6180339887498949])
               / 3.2360679774997898).tolist())
_SIDE_ARRAY = np.array(_SIDE)
_SIDE_ARRAY.flags.writeable = False


def _canonical(lower: np.ndarray, upper: np.ndarray, rotation: np.ndarray,
               keep_third: bool = False) -> Box:
    """The box spanning ``[lower, upper]`` in the frame ``rotation``, in a frame that depends
    on the box alone: the axes ordered by extent, longest first; the first two turned to the
    side of :data:`_SIDE` and the third made right-handed. With ``keep_third`` (an upright
    box: its third axis is ``up``), only the first two are ordered, the first turned to the
    side of :data:`_SIDE` and the second made right-handed.

    The same box has many frames (a rectangle's side lies along either of two hull edges, an
    axis either way), and which of them the search keeps depends on the order of the hull's
    facets, which a change in the last bits of a point changes; the decomposition's cuts and
    the hypotheses' faces follow the frame."""
    lower, upper, rotation = _canonical_kernel(
        np.ascontiguousarray(lower, dtype=float), np.ascontiguousarray(upper, dtype=float),
        np.ascontiguousarray(rotation, dtype=float), keep_third, _SIDE_ARRAY)
    return Box.from_local_bounds(lower, upper, rotation)


@compiled("Tuple((f8[::1], f8[::1], f8[:, ::1]))(f8[::1], f8[::1], f8[:, ::1], b1, f8[::1])")
def _canonical_kernel(lower, upper, rotation, keep_third, side):  # pragma: no cover - compiled
    """:func:`_canonical`'s bounds and frame: the free axes ordered by extent (a stable
    order, longest first), turned to ``side``, the last one made right-handed; each sum in
    the order the Python floats were summed before."""
    count = 2 if keep_third else 3
    order = np.arange(3)
    for i in range(1, count):  # insertion sort: stable, as Python's sorted
        j = i
        while j > 0 and (lower[order[j]] - upper[order[j]]
                         < lower[order[j - 1]] - upper[order[j - 1]]):
            order[j], order[j - 1] = order[j - 1], order[j]
            j -= 1
    axes = np.empty((3, 3))  # the axes as rows
    low = np.empty(3)
    high = np.empty(3)
    for r in range(3):
        k = order[r]
        low[r], high[r] = lower[k], upper[k]
        for c in range(3):
            axes[r, c] = rotation[c, k]
    turned = 1 if keep_third else 2
    for k in range(turned):  # turned to the side; the last free axis follows
        if 0.0 + axes[k, 0] * side[0] + axes[k, 1] * side[1] + axes[k, 2] * side[2] < 0:
            for c in range(3):
                axes[k, c] = -axes[k, c]
            low[k], high[k] = -high[k], -low[k]
    a0, a1, a2 = axes[0, 0], axes[0, 1], axes[0, 2]
    b0, b1, b2 = axes[1, 0], axes[1, 1], axes[1, 2]
    c0, c1, c2 = axes[2, 0], axes[2, 1], axes[2, 2]
    if a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0) < 0:
        k = turned  # right-handed
        for c in range(3):
            axes[k, c] = -axes[k, c]
        low[k], high[k] = -high[k], -low[k]
    return low, high, np.ascontiguousarray(axes.T)


def upright_box(points, up, floor: float | None = None) -> Box:
    """The smallest box around ``points (N, 3)`` with one axis along ``up (3,)`` (its third
    column): the minimum-area rectangle of the points seen from above, times their height.
    With ``floor`` (the support plane's height along ``up``), the box reaches down to it.

    An object at rest on a table stands on it: this is the box a single view of it is filled
    in (see :func:`boxgrasp.scene.fill_behind`), whatever the camera saw of its sides.
    ``points`` must be finite (as the planner's door leaves them; not checked again).
    """
    columns = np.ascontiguousarray(np.asarray(points, float).T)
    up = np.asarray(up, float) / np.linalg.norm(up)
    frame, hull = search_hull(columns)
    rotation = frame @ hull.fit_around((frame.T @ up)[None])[1][0]
    side = rotation[:, 0] - (rotation[:, 0] @ up) * up  # exactly square to up
    side /= np.linalg.norm(side)
    rotation = np.stack([side, cross(up, side), up], axis=1)
    bounds = rotation.T @ columns
    lower, upper = bounds.min(axis=1), bounds.max(axis=1)
    if floor is not None:
        lower[2] = min(lower[2], floor)
    return _canonical(lower, upper, rotation, keep_third=True)


#: The principal axes are those of an even stride of at most about this many points.
PRINCIPAL_POINTS = 8192


def principal_axes(columns: np.ndarray, max_points: int = PRINCIPAL_POINTS) -> np.ndarray:
    """Right-handed rotation ``(3, 3)`` whose columns are the principal axes of ``columns (3, N)``,
    largest variance first. Large clouds use an even stride of ``max_points`` points: the frame
    only seeds the search, it need not be exact. One compiled call (:func:`_principal_kernel`):
    it runs on every fit."""
    return _principal_kernel(np.ascontiguousarray(columns, dtype=float),
                             max(1, columns.shape[1] // max_points))


def _extreme_sample(local: np.ndarray, cells: int) -> np.ndarray:
    """Indices of the grid-extreme points of ``local (3, N)`` (PCA coordinates), ascending.

    For each axis ``c``, the points are binned on a ``cells x cells`` grid over the other two
    axes, and each bin keeps its lowest and highest point along ``c`` (of points at the same
    quantised coordinate: the first for the lowest, the last for the highest).
    One compiled pass over the points (:func:`_extreme_kernel`): this is the O(N) part.
    """
    n = local.shape[1]
    if n <= 8:
        return np.arange(n)
    return _extreme_kernel(np.ascontiguousarray(local, dtype=float), cells)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis of broadcastable ``(..., 3)`` arrays (np.cross costs
    tens of microseconds of bookkeeping per call; this is on the fitting path)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


@functools.cache
def _directions(grid: int) -> np.ndarray:
    """Unit vectors ``(K, 3)`` of the primitive integer vectors in ``{-grid..grid}^3``, one per
    line through the origin (K = 13 for grid 1, 49 for grid 2)."""
    r = np.arange(-grid, grid + 1)
    v = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    v = v[np.any(v != 0, axis=1)]
    gcd = np.gcd.reduce(np.abs(v), axis=1)
    v = v[gcd == 1]
    first = v[np.arange(len(v)), np.argmax(v != 0, axis=1)]
    v = v[first > 0]
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    v.flags.writeable = False
    return v


class _Hull:
    """The convex hull of a sample, set up for minimum-area-rectangle queries.

    For a direction ``d``, the outline of the hull projected along ``d`` is made of its silhouette
    edges: the edges between a facet facing ``d`` and one facing away. A side of the minimum-area
    rectangle of that outline lies on one of them (rotating calipers), so the candidates for every
    direction come from one hull, with no 2D hull per direction.
    """

    def __init__(self, sample: np.ndarray, *, declined: bool = False) -> None:
        #: The hull's volume (m³; 0 for a flat or tiny sample).
        self.volume = 0.0
        sample = np.ascontiguousarray(sample, dtype=float)
        if len(sample) >= 5:
            # A compiled quickhull (a tenth of a millisecond on a few hundred points; Qhull
            # through scipy costs about 0.4 ms); Qhull where it declines (a flat sample;
            # ``declined``: it has, not tried again).
            if not declined:
                simplices, neighbours, normals, volume = _hull_facets(sample)
                if len(simplices):
                    self._from_facets(sample, simplices, neighbours, normals, volume)
                    return
            try:
                # QJ joggles the input so flat or collinear samples still give a simplicial hull;
                # the joggled coordinates are never used, only which points and facets.
                hull = ConvexHull(sample, qhull_options="QJ")
            except QhullError:
                hull = None
            if hull is not None:
                self._from_facets(sample, np.ascontiguousarray(hull.simplices, dtype=np.int64),
                                  np.ascontiguousarray(hull.neighbors, dtype=np.int64),
                                  np.ascontiguousarray(hull.equations[:, :3]), hull.volume)
                return
        # Too few points or a degenerate sample: every pair of points is an edge, and every
        # edge is on the outline of every projection (no facets: the kernel takes them all).
        self.vertices = self.sample = sample
        i, j = np.triu_indices(len(sample), 1)  # none for one point: any frame will do
        self.ends = np.ascontiguousarray(np.stack([i, j], axis=1), dtype=np.int64)
        self.edges = np.ascontiguousarray(sample[j] - sample[i], dtype=float)
        self.facets = np.zeros((len(i), 2), dtype=np.int64)
        self.normals = np.zeros((0, 3))

    @classmethod
    def of(cls, sample: np.ndarray, simplices: np.ndarray, normals: np.ndarray, volume: float,
           ends: np.ndarray, facets: np.ndarray, vertices: np.ndarray,
           edges: np.ndarray) -> _Hull:
        """The hull :func:`_search_kernel` found: what :meth:`_from_facets` sets, given."""
        hull = cls.__new__(cls)
        hull._set(sample, simplices, normals, volume, ends, facets, vertices, edges)
        return hull

    def _from_facets(self, sample: np.ndarray, simplices: np.ndarray, neighbours: np.ndarray,
                     normals: np.ndarray, volume: float) -> None:
        """From a simplicial hull: corner triples ``(F, 3)``, the facet opposite each corner
        ``(F, 3)``, outward unit normals ``(F, 3)``, the volume."""
        # Each edge once (of the two facets it joins, from the lower-numbered one), as sample
        # rows (E, 2) and the facets (E, 2); the vertices, ascending.
        ends, facets, vertices = _hull_edges(simplices, neighbours, len(sample))
        self._set(sample, simplices, normals, volume, ends, facets, sample[vertices],
                  sample[ends[:, 1]] - sample[ends[:, 0]])

    def _set(self, sample, simplices, normals, volume, ends, facets, vertices, edges) -> None:
        self.sample, self.simplices, self.normals = sample, simplices, normals
        self.ends, self.facets, self.vertices, self.edges = ends, facets, vertices, edges
        # A bound, not a fit: Qhull's is of the joggled hull (QJ moves points by ~1e-11 of
        # their span), the quickhull's leaves out points within its tolerance of a facet.
        self.volume = float(volume) * (1 - 1e-9)

    @functools.cached_property
    def facet_areas(self) -> np.ndarray:
        """Twice each facet's area ``(F,)`` (none without facets)."""
        if len(self.normals) == 0:
            return np.zeros(0)
        return _facet_areas(self.sample, self.simplices)

    def large_facet_normals(self, count: int) -> np.ndarray:
        """Unit normals ``(<=count, 3)`` of the largest hull facets."""
        if len(self.normals) == 0 or count <= 0:
            return np.zeros((0, 3))
        return self.normals[np.argsort(self.facet_areas)[::-1][:count]]

    def edge_axes(self, max_vertices: int = SMALL_HULL) -> np.ndarray:
        """For a small hull, every edge direction and every cross product of two edges: the
        grid of directions is too coarse for a hull of a handful of points, and these few
        hundred axes cost less than the search on a large hull."""
        if len(self.vertices) > max_vertices:
            return np.zeros((0, 3))
        return _edge_axes(np.ascontiguousarray(self.edges, dtype=float))

    def fit_around(self, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each unit axis ``(K, 3)``, the smallest box with that axis around the hull.

        Returns volumes ``(K,)`` and rotations ``(K, 3, 3)`` (columns: the rectangle's two sides
        and the axis, right-handed).
        """
        return _rectangles(np.ascontiguousarray(axes, dtype=float), self.normals,
                           self.facets, self.edges, self.ends, self.sample, self.vertices,
                           MIN_EXTENT, self.facet_areas, np.inf, 0)


# --- Compiled loops (boxgrasp.compiled) -----------------------------------------------------
# Each runs on a few hundred points or edges per call, many times per decomposition: as
# numpy expressions their cost was the fixed cost of tens of calls on short arrays.


@compiled("i8[::1](f8[:, ::1], i8)")
def _extreme_kernel(local, cells):  # pragma: no cover - compiled; see _extreme_sample
    n = local.shape[1]
    lower = np.empty(3)
    scale = np.empty(3)
    for k in range(3):
        lo = local[k, 0]
        hi = local[k, 0]
        for i in range(1, n):
            lo = min(lo, local[k, i])
            hi = max(hi, local[k, i])
        span = hi - lo
        lower[k] = lo
        scale[k] = 1.0 / span if span > 1e-12 else 0.0  # sub-picometre spans are flat
    width = cells * (1 - 1e-9)  # truncation floors the values in [0, 1]; keeps 1.0 inside
    bins = cells * cells
    high = np.full((3, bins), -1, dtype=np.int64)
    low = np.full((3, bins), _INT64_MAX, dtype=np.int64)
    for i in range(n):
        r0 = (local[0, i] - lower[0]) * scale[0]
        r1 = (local[1, i] - lower[1]) * scale[1]
        r2 = (local[2, i] - lower[2]) * scale[2]
        c0, c1, c2 = int(r0 * width), int(r1 * width), int(r2 * width)
        # The quantised coordinate above the index: the greatest key is the point itself.
        k0 = (int(r0 * _QUANT_LEVELS) << _INDEX_BITS) | i
        k1 = (int(r1 * _QUANT_LEVELS) << _INDEX_BITS) | i
        k2 = (int(r2 * _QUANT_LEVELS) << _INDEX_BITS) | i
        # Grid c is over the axes c + 1 (rows) and c + 2 (columns), modulo 3.
        j0, j1, j2 = c1 * cells + c2, c2 * cells + c0, c0 * cells + c1
        high[0, j0], low[0, j0] = max(high[0, j0], k0), min(low[0, j0], k0)
        high[1, j1], low[1, j1] = max(high[1, j1], k1), min(low[1, j1], k1)
        high[2, j2], low[2, j2] = max(high[2, j2], k2), min(low[2, j2], k2)
    picked = np.zeros(n, dtype=np.bool_)
    mask = (1 << _INDEX_BITS) - 1
    for c in range(3):
        for j in range(bins):
            if high[c, j] >= 0:
                picked[high[c, j] & mask] = True
                picked[low[c, j] & mask] = True
    return np.nonzero(picked)[0].astype(np.int64)


@compiled("Tuple((f8[::1], f8[:, :, ::1]))(f8[:, ::1], f8[:, ::1], i8[:, ::1], f8[:, ::1], "
           "i8[:, ::1], f8[:, ::1], f8[:, ::1], f8, f8[::1], f8, i8)")
def _rectangles(axes, normals, facets, edges, ends, sample, vertices, min_extent, areas,
                known, keep):  # pragma: no cover - compiled; see _Hull.fit_around
    """For each axis ``d``: the plane basis ``e1 = d x (the unit vector least along d)``,
    ``e2 = d x e1``; the silhouette edges of the hull seen along ``d`` (between a facet facing
    it and one facing away; every edge when there are no facets); for each of them in turn,
    the rectangle with a side along its projection around the projected ends of all of them;
    the first smallest. No usable edge (all points on the axis): any frame around the axis.

    With ``keep`` > 0, only the ``keep`` smallest volumes (of these and of ``known``, a
    volume found before) are needed: an axis whose volume cannot be among them is passed over
    (volume inf, its frame not set). A rectangle holds the hull's outline, so its area is at
    least the outline's, the facets facing ``d`` projected (``areas``: twice each facet's
    area, times its normal's part along ``d``, halved); when that times the height exceeds
    the ``keep``-th smallest volume so far, the axis is not among the smallest, ties too."""
    count = axes.shape[0]
    volumes = np.empty(count)
    rotations = np.empty((count, 3, 3))
    faces, total = normals.shape[0], edges.shape[0]
    every = faces == 0
    facing = np.empty(faces, dtype=np.bool_)
    outline = np.empty(total, dtype=np.int64)
    px = np.empty(2 * total)
    py = np.empty(2 * total)
    # Each silhouette vertex is projected once (it ends two silhouette edges): the same
    # values, half the points for every rectangle's extremes.
    stamp = np.full(sample.shape[0], -1, dtype=np.int64)
    prune = keep > 0 and areas.shape[0] == faces and faces > 0
    smallest = np.full(max(keep, 1), np.inf)  # the keep smallest volumes so far, ascending
    if keep > 0:
        smallest[0] = known
    for k in range(count):
        d0, d1, d2 = axes[k, 0], axes[k, 1], axes[k, 2]
        norm = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        d0, d1, d2 = d0 / norm, d1 / norm, d2 / norm
        a0, a1, a2 = abs(d0), abs(d1), abs(d2)
        helper = 0  # argmin |d|, the first on a tie
        if a1 < a0:
            helper = 2 if a2 < a1 else 1
        elif a2 < a0:
            helper = 2
        if helper == 0:
            x0, x1, x2 = 0.0, d2, -d1
        elif helper == 1:
            x0, x1, x2 = -d2, 0.0, d0
        else:
            x0, x1, x2 = d1, -d0, 0.0
        norm = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        x0, x1, x2 = x0 / norm, x1 / norm, x2 / norm
        y0, y1, y2 = d1 * x2 - d2 * x1, d2 * x0 - d0 * x2, d0 * x1 - d1 * x0
        outline_area = 0.0
        for f in range(faces):
            along = normals[f, 0] * d0 + normals[f, 1] * d1 + normals[f, 2] * d2
            facing[f] = along > 0
            if prune and along > 0:
                outline_area += areas[f] * along
        lo, hi = np.inf, -np.inf
        for v in range(vertices.shape[0]):
            t = d0 * vertices[v, 0] + d1 * vertices[v, 1] + d2 * vertices[v, 2]
            lo, hi = min(lo, t), max(hi, t)
        height = max(hi - lo, min_extent)
        # A margin far beyond the rounding of either sum: only an axis well past is skipped.
        if prune and outline_area * 0.5 * (1 - 1e-9) * height > smallest[keep - 1]:
            volumes[k] = np.inf
            continue
        m, q = 0, 0
        for e in range(total):
            if every or facing[facets[e, 0]] != facing[facets[e, 1]]:
                outline[m] = e
                for s in range(2):
                    i = ends[e, s]
                    if stamp[i] != k:
                        stamp[i] = k
                        px[q] = sample[i, 0] * x0 + sample[i, 1] * x1 + sample[i, 2] * x2
                        py[q] = sample[i, 0] * y0 + sample[i, 1] * y1 + sample[i, 2] * y2
                        q += 1
                m += 1
        best, u0, u1 = np.inf, 1.0, 0.0
        for j in range(m):
            e = outline[j]
            f0 = edges[e, 0] * x0 + edges[e, 1] * x1 + edges[e, 2] * x2
            f1 = edges[e, 0] * y0 + edges[e, 1] * y1 + edges[e, 2] * y2
            length = np.sqrt(f0 * f0 + f1 * f1)
            if not length > 1e-12:
                continue
            c, s = f0 / length, f1 / length
            lo_a, hi_a, lo_c, hi_c = np.inf, -np.inf, np.inf, -np.inf
            for v in range(q):
                along = c * px[v] + s * py[v]
                across = -s * px[v] + c * py[v]
                lo_a, hi_a = min(lo_a, along), max(hi_a, along)
                lo_c, hi_c = min(lo_c, across), max(hi_c, across)
            area = max(hi_a - lo_a, min_extent) * max(hi_c - lo_c, min_extent)
            if area < best:
                best, u0, u1 = area, c, s
        if best < np.inf:
            volumes[k] = best * height
        else:
            u0, u1 = 1.0, 0.0
            volumes[k] = min_extent * min_extent * height
        if keep > 0:  # into the smallest so far, in order
            value = volumes[k]
            for j in range(keep):
                if value < smallest[j]:
                    value, smallest[j] = smallest[j], value
        s0, s1, s2 = u0 * x0 + u1 * y0, u0 * x1 + u1 * y1, u0 * x2 + u1 * y2
        rotations[k, 0, 0], rotations[k, 1, 0], rotations[k, 2, 0] = s0, s1, s2
        rotations[k, 0, 1] = d1 * s2 - d2 * s1
        rotations[k, 1, 1] = d2 * s0 - d0 * s2
        rotations[k, 2, 1] = d0 * s1 - d1 * s0
        rotations[k, 0, 2], rotations[k, 1, 2], rotations[k, 2, 2] = d0, d1, d2
    return volumes, rotations


@compiled("f8[::1](f8[:, ::1], i8[:, ::1])")
def _facet_areas(sample, simplices):  # pragma: no cover - compiled; see _Hull
    """The length of the cross product of each facet's two sides from its first corner
    (twice its area), numpy's arithmetic in numpy's order (:func:`cross`, then the norm)."""
    area = np.empty(simplices.shape[0])
    for f in range(simplices.shape[0]):
        a, b, c = simplices[f, 0], simplices[f, 1], simplices[f, 2]
        u0, u1, u2 = (sample[b, 0] - sample[a, 0], sample[b, 1] - sample[a, 1],
                      sample[b, 2] - sample[a, 2])
        v0, v1, v2 = (sample[c, 0] - sample[a, 0], sample[c, 1] - sample[a, 1],
                      sample[c, 2] - sample[a, 2])
        x, y, z = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
        area[f] = np.sqrt(x * x + y * y + z * z)
    return area


@compiled("f8[:, ::1](f8[:, ::1])")
def _edge_axes(edges):  # pragma: no cover - compiled; see _Hull.edge_axes
    """The edges ``(E, 3)`` longer than 1e-12, then the cross product of each pair of them
    (``i < j``, row by row), those longer than 1e-12: :meth:`_Hull.edge_axes`'s axes."""
    kept = np.empty((edges.shape[0], 3))
    m = 0
    for e in range(edges.shape[0]):
        x, y, z = edges[e, 0], edges[e, 1], edges[e, 2]
        if np.sqrt(x * x + y * y + z * z) > 1e-12:
            kept[m, 0], kept[m, 1], kept[m, 2] = x, y, z
            m += 1
    axes = np.empty((m + m * (m - 1) // 2, 3))
    axes[:m] = kept[:m]
    k = m
    for i in range(m):
        a0, a1, a2 = kept[i, 0], kept[i, 1], kept[i, 2]
        for j in range(i + 1, m):
            b0, b1, b2 = kept[j, 0], kept[j, 1], kept[j, 2]
            x, y, z = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
            if np.sqrt(x * x + y * y + z * z) > 1e-12:
                axes[k, 0], axes[k, 1], axes[k, 2] = x, y, z
                k += 1
    return axes[:k].copy()


@compiled("Tuple((f8[:, ::1], f8[:, ::1], i8[:, ::1], i8[:, ::1], f8[:, ::1], f8, i8[:, ::1], "
          "i8[:, ::1], f8[:, ::1], f8[:, ::1]))(f8[:, ::1], i8, i8, i8)")
def _search_kernel(columns, principal_stride, stride, cells):  # pragma: no cover - compiled
    """:func:`search_hull` in one call: the principal frame of every ``principal_stride``-th
    of ``columns (3, N)`` (:func:`principal_axes`), every ``stride``-th column in it, their
    grid-extreme sample ``(S, 3)`` (:func:`_extreme_sample`, ``cells``) and its quickhull
    (:func:`_quickhull`): facets, neighbours, normals, volume, then the edges' ends and facets,
    the vertices and the edge vectors (:meth:`_Hull._from_facets`). No facets: too few points
    or a flat sample, for the caller's fallback."""
    frame = _principal_kernel(columns, principal_stride)
    part = columns if stride == 1 else np.ascontiguousarray(columns[:, ::stride])
    local = np.ascontiguousarray(frame.T) @ part  # numpy's (BLAS's) product, to the bit
    n = local.shape[1]
    chosen = np.arange(n) if n <= 8 else _extreme_kernel(local, cells)
    sample = np.empty((len(chosen), 3))
    for s in range(len(chosen)):
        for k in range(3):
            sample[s, k] = local[k, chosen[s]]
    none_i = np.zeros((0, 3), dtype=np.int64)
    none_e = np.zeros((0, 2), dtype=np.int64)
    none_f = np.zeros((0, 3))
    if len(chosen) < 5:
        return frame, sample, none_i, none_i, none_f, 0.0, none_e, none_e, none_f, none_f
    simplices, neighbours, normals, volume = _hull_facets(sample)
    if not len(simplices):
        return frame, sample, none_i, none_i, none_f, 0.0, none_e, none_e, none_f, none_f
    ends, facets, used = _hull_edges(simplices, neighbours, len(sample))
    vertices = np.empty((len(used), 3))
    for v in range(len(used)):
        for k in range(3):
            vertices[v, k] = sample[used[v], k]
    edges = np.empty((len(ends), 3))
    for e in range(len(ends)):
        for k in range(3):
            edges[e, k] = sample[ends[e, 1], k] - sample[ends[e, 0], k]
    return frame, sample, simplices, neighbours, normals, volume, ends, facets, vertices, edges


@compiled("Tuple((i8[:, ::1], i8[:, ::1], i8[::1]))(i8[:, ::1], i8[:, ::1], i8)")
def _hull_edges(simplices, neighbours, count):  # pragma: no cover - compiled; see _Hull
    """The edges of a simplicial hull, each once: edge ``j`` of facet ``f`` (the one opposite
    its corner ``j``) when ``f`` is the lower-numbered of the two facets it joins, in that
    order; their ends and facets ``(E, 2)`` each; and the vertices of the hull, ascending."""
    faces = simplices.shape[0]
    total = 0
    for f in range(faces):
        for j in range(3):
            if f < neighbours[f, j]:
                total += 1
    ends = np.empty((total, 2), dtype=np.int64)
    facets = np.empty((total, 2), dtype=np.int64)
    used = np.zeros(count, dtype=np.bool_)
    e = 0
    for f in range(faces):
        for j in range(3):
            used[simplices[f, j]] = True
            if f < neighbours[f, j]:
                ends[e, 0], ends[e, 1] = simplices[f, (j + 1) % 3], simplices[f, (j + 2) % 3]
                facets[e, 0], facets[e, 1] = f, neighbours[f, j]
                e += 1
    return ends, facets, np.nonzero(used)[0].astype(np.int64)


@compiled("Tuple((i8[:, ::1], i8[:, ::1], f8[:, ::1], f8))(f8[:, ::1])")
def _hull_facets(sample):  # pragma: no cover - compiled; see _Hull
    """:func:`_quickhull` of ``sample``, and where that declines, with ``merge``."""
    simplices, neighbours, normals, volume = _quickhull(sample, False)
    if len(simplices):
        return simplices, neighbours, normals, volume
    return _quickhull(sample, True)


@compiled("Tuple((i8[:, ::1], i8[:, ::1], f8[:, ::1], f8))(f8[:, ::1], b1)")
def _quickhull(sample, merge):  # pragma: no cover - compiled; see _Hull
    """The convex hull of ``sample (n, 3)`` by quickhull: its facets as outward-oriented
    corner triples ``(F, 3)``, the facet opposite each corner ``(F, 3)`` (scipy's
    ``neighbors``), the outward unit normals ``(F, 3)`` and the volume. Points closer than a
    tolerance (1e-10 of the sample's size) to a facet's plane count as inside it. ``F = 0``
    when the sample is flat or the result fails its checks (one simple horizon per point
    added; closed, convex, Euler's count). (A point the tolerance leaves out is within 1e-10
    of the size of a facet: the box fitted around the hull is grown over every point anyway,
    and the hull's volume stays a lower bound.)

    With ``merge``, a facet the point being added lies within the tolerance of counts as
    seen from it, and is replaced: a point on a hull edge (within 1e-9 m of it, in a depth
    camera's view) would otherwise make a sliver facet with no usable normal, and the result
    fail the convexity check. The callers try without, then with it (:func:`_hull_facets`):
    the hulls that pass without are as they were, and Qhull is left only to flat samples."""
    n = sample.shape[0]
    none_i = np.zeros((0, 3), dtype=np.int64)
    none_f = np.zeros((0, 3))
    if n < 4:
        return none_i, none_i, none_f, 0.0
    # Centred coordinates: distances to planes are then exact to the cloud's size, not its
    # position.
    p = np.empty((n, 3))
    mean = np.zeros(3)
    for i in range(n):
        for k in range(3):
            mean[k] += sample[i, k]
    for k in range(3):
        mean[k] /= n
    size = 0.0
    for i in range(n):
        for k in range(3):
            p[i, k] = sample[i, k] - mean[k]
            size = max(size, abs(p[i, k]))
    if not size > 0.0:
        return none_i, none_i, none_f, 0.0
    eps = 1e-10 * size

    # The first simplex: the two points farthest apart of the six axis extremes, the point
    # farthest from their line, the point farthest from their plane.
    ext = np.empty(6, dtype=np.int64)
    for k in range(3):
        lo, hi = 0, 0
        for i in range(1, n):
            if p[i, k] < p[lo, k]:
                lo = i
            if p[i, k] > p[hi, k]:
                hi = i
        ext[2 * k], ext[2 * k + 1] = lo, hi
    i0, i1, best = ext[0], ext[1], -1.0
    for a in range(6):
        for b in range(a + 1, 6):
            d = 0.0
            for k in range(3):
                d += (p[ext[a], k] - p[ext[b], k]) ** 2
            if d > best:
                best, i0, i1 = d, ext[a], ext[b]
    # Scalars, not small arrays: numba allocates each of those (the same arithmetic).
    root = np.sqrt(best)
    u0, u1, u2 = ((p[i1, 0] - p[i0, 0]) / root, (p[i1, 1] - p[i0, 1]) / root,
                  (p[i1, 2] - p[i0, 2]) / root)
    i2, best = -1, -1.0
    for i in range(n):
        w0, w1, w2 = p[i, 0] - p[i0, 0], p[i, 1] - p[i0, 1], p[i, 2] - p[i0, 2]
        t = w0 * u0 + w1 * u1 + w2 * u2
        d = w0 * w0 + w1 * w1 + w2 * w2 - t * t
        if d > best:
            best, i2 = d, i
    if not np.sqrt(max(best, 0.0)) > 1e3 * eps:
        return none_i, none_i, none_f, 0.0
    e1 = p[i1] - p[i0]
    e2 = p[i2] - p[i0]
    nrm = np.array([e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2],
                    e1[0] * e2[1] - e1[1] * e2[0]])
    nrm /= np.sqrt(nrm[0] ** 2 + nrm[1] ** 2 + nrm[2] ** 2)
    i3, best = -1, -1.0
    for i in range(n):
        d = abs((p[i, 0] - p[i0, 0]) * nrm[0] + (p[i, 1] - p[i0, 1]) * nrm[1]
                + (p[i, 2] - p[i0, 2]) * nrm[2])
        if d > best:
            best, i3 = d, i
    if not best > 1e3 * eps:
        return none_i, none_i, none_f, 0.0

    cap = 16 * n + 64
    fv = np.empty((cap, 3), dtype=np.int64)   # corners, counter-clockwise seen from outside
    fn = np.empty((cap, 3), dtype=np.int64)   # the facet across edge (corner k, corner k+1)
    normal = np.empty((cap, 3))
    offset = np.empty(cap)
    alive = np.zeros(cap, dtype=np.bool_)
    head = np.full(cap, -1, dtype=np.int64)   # first point of the facet's outside set
    nxt = np.full(n, -1, dtype=np.int64)      # next point of the same outside set
    seen = np.zeros(cap, dtype=np.int64)      # the round that visited a facet
    count = 0

    def above(f, i):  # how far point i lies above facet f's plane
        return normal[f, 0] * p[i, 0] + normal[f, 1] * p[i, 1] + normal[f, 2] * p[i, 2] + offset[f]

    def plane(g, a, b, c):  # facet g on corners a, b, c (counter-clockwise from outside)
        e10, e11, e12 = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
        e20, e21, e22 = p[c, 0] - p[a, 0], p[c, 1] - p[a, 1], p[c, 2] - p[a, 2]
        x = e11 * e22 - e12 * e21
        y = e12 * e20 - e10 * e22
        z = e10 * e21 - e11 * e20
        length = np.sqrt(x * x + y * y + z * z)
        fv[g, 0], fv[g, 1], fv[g, 2] = a, b, c
        normal[g, 0], normal[g, 1], normal[g, 2] = x / length, y / length, z / length
        offset[g] = -(normal[g, 0] * p[a, 0] + normal[g, 1] * p[a, 1] + normal[g, 2] * p[a, 2])
        alive[g] = True
        return length  # 0: a sliver with no normal

    def assign(i, first, facets):  # point i to the facet of first..first+facets it is
        best, to = eps, -1         # farthest above (by more than eps), if any
        for f in range(first, first + facets):
            d = above(f, i)
            if d > best:
                best, to = d, f
        if to >= 0:
            nxt[i] = head[to]
            head[to] = i

    simplex = np.array([i0, i1, i2, i3])
    faces = np.array([[0, 1, 2, 3], [0, 3, 1, 2], [1, 3, 2, 0], [0, 2, 3, 1]])  # + opposite
    for f in range(4):
        a, b, c = simplex[faces[f, 0]], simplex[faces[f, 1]], simplex[faces[f, 2]]
        plane(f, a, b, c)
        if above(f, simplex[faces[f, 3]]) > 0:  # facing the opposite corner: turn it
            plane(f, a, c, b)
    count = 4
    for f in range(4):
        for k in range(3):
            a, b = fv[f, k], fv[f, (k + 1) % 3]
            for g in range(4):
                for j in range(3):
                    if fv[g, j] == b and fv[g, (j + 1) % 3] == a:
                        fn[f, k] = g
    for i in range(n):
        if i != i0 and i != i1 and i != i2 and i != i3:
            assign(i, 0, 4)

    stack = np.empty(cap, dtype=np.int64)
    visible = np.empty(cap, dtype=np.int64)
    h_a = np.empty(cap, dtype=np.int64)
    h_b = np.empty(cap, dtype=np.int64)
    h_out = np.empty(cap, dtype=np.int64)
    start = np.full(n, -1, dtype=np.int64)   # horizon edge leaving a vertex, this round
    mark = np.zeros(n, dtype=np.int64)       # the round that set start
    rnd = 0
    f = 0
    while f < count:
        if not alive[f] or head[f] < 0:
            f += 1
            continue
        rnd += 1
        # The eye: the outside point farthest from the facet.
        eye, best = -1, -1.0
        i = head[f]
        while i >= 0:
            d = above(f, i)
            if d > best:
                best, eye = d, i
            i = nxt[i]
        # The facets it sees (connected, from f) and the horizon around them.
        top, nvis, nh = 0, 0, 0
        stack[0] = f
        top = 1
        seen[f] = rnd
        while top > 0:
            top -= 1
            g = stack[top]
            visible[nvis] = g
            nvis += 1
            for k in range(3):
                h = fn[g, k]
                if seen[h] == rnd:
                    continue
                if above(h, eye) > (-eps if merge else eps):
                    seen[h] = rnd
                    stack[top] = h
                    top += 1
                else:
                    h_a[nh], h_b[nh], h_out[nh] = fv[g, k], fv[g, (k + 1) % 3], h
                    nh += 1
        if count + nh > cap:
            return none_i, none_i, none_f, 0.0
        # The horizon must be one simple loop.
        for e in range(nh):
            a = h_a[e]
            if mark[a] == rnd:
                return none_i, none_i, none_f, 0.0
            mark[a] = rnd
            start[a] = e
        e, steps = 0, 0
        while True:
            b = h_b[e]
            if mark[b] != rnd:
                return none_i, none_i, none_f, 0.0
            e = start[b]
            steps += 1
            if e == 0 or steps > nh:
                break
        if steps != nh:
            return none_i, none_i, none_f, 0.0
        base = count
        for e in range(nh):
            a, b, g = h_a[e], h_b[e], base + e
            if not plane(g, a, b, eye) > 0.0:
                return none_i, none_i, none_f, 0.0
            head[g] = -1
            out = h_out[e]
            fn[g, 0] = out
            for j in range(3):
                if fv[out, j] == b and fv[out, (j + 1) % 3] == a:
                    fn[out, j] = g
            fn[g, 1] = base + start[b]          # across (b, eye): the edge leaving b
        for e in range(nh):
            fn[base + start[h_b[e]], 2] = base + e  # across (eye, a) of the next one
        count += nh
        # The visible facets' outside points go to the new facets they are outside of.
        for v in range(nvis):
            g = visible[v]
            alive[g] = False
            i = head[g]
            while i >= 0:
                following = nxt[i]
                if i != eye:
                    assign(i, base, nh)
                i = following
            head[g] = -1
        f += 1

    # The result, renumbered, and checked: closed, convex, simplicial (F = 2V - 4).
    index = np.full(count, -1, dtype=np.int64)
    faces_out = 0
    for g in range(count):
        if alive[g]:
            index[g] = faces_out
            faces_out += 1
    simplices = np.empty((faces_out, 3), dtype=np.int64)
    neighbours = np.empty((faces_out, 3), dtype=np.int64)
    normals = np.empty((faces_out, 3))
    volume = 0.0
    used = np.zeros(n, dtype=np.bool_)
    tol = 1e3 * eps
    for g in range(count):
        if not alive[g]:
            continue
        r = index[g]
        for k in range(3):
            simplices[r, k] = fv[g, k]
            used[fv[g, k]] = True
            h = fn[g, (k + 1) % 3]  # opposite corner k: the edge (k + 1, k + 2)
            if not alive[h] or fn[h, 0] != g and fn[h, 1] != g and fn[h, 2] != g:
                return none_i, none_i, none_f, 0.0
            neighbours[r, k] = index[h]
            # Convex: the neighbour's far corner is not above this facet.
            for j in range(3):
                if above(g, fv[h, j]) > tol:
                    return none_i, none_i, none_f, 0.0
            normals[r, k] = normal[g, k]
        a, b, c = fv[g, 0], fv[g, 1], fv[g, 2]
        volume += (p[a, 0] * (p[b, 1] * p[c, 2] - p[b, 2] * p[c, 1])
                   + p[a, 1] * (p[b, 2] * p[c, 0] - p[b, 0] * p[c, 2])
                   + p[a, 2] * (p[b, 0] * p[c, 1] - p[b, 1] * p[c, 0]))
    vertices = 0
    for i in range(n):
        if used[i]:
            vertices += 1
    if faces_out != 2 * vertices - 4:
        return none_i, none_i, none_f, 0.0
    return simplices, neighbours, normals, volume / 6.0


@compiled("f8[:, ::1](f8[:, ::1], i8)")
def _principal_kernel(columns, stride):  # pragma: no cover - compiled; see principal_axes
    """The principal axes of every ``stride``-th column of ``columns (3, N)``: the scatter
    matrix's eigenvectors, largest eigenvalue first, the third negated if need be so that
    the frame is right-handed."""
    n = columns.shape[1]
    count = (n + stride - 1) // stride
    mean = np.zeros(3)
    for i in range(0, n, stride):
        for k in range(3):
            mean[k] += columns[k, i]
    for k in range(3):
        mean[k] /= count
    scatter = np.zeros((3, 3))
    for i in range(0, n, stride):
        x, y, z = columns[0, i] - mean[0], columns[1, i] - mean[1], columns[2, i] - mean[2]
        scatter[0, 0] += x * x
        scatter[0, 1] += x * y
        scatter[0, 2] += x * z
        scatter[1, 1] += y * y
        scatter[1, 2] += y * z
        scatter[2, 2] += z * z
    scatter[1, 0], scatter[2, 0], scatter[2, 1] = scatter[0, 1], scatter[0, 2], scatter[1, 2]
    _, vectors = np.linalg.eigh(scatter)
    rotation = np.empty((3, 3))
    for k in range(3):
        for j in range(3):
            rotation[k, j] = vectors[k, 2 - j]
    det = (rotation[0, 0] * (rotation[1, 1] * rotation[2, 2] - rotation[1, 2] * rotation[2, 1])
           - rotation[0, 1] * (rotation[1, 0] * rotation[2, 2] - rotation[1, 2] * rotation[2, 0])
           + rotation[0, 2] * (rotation[1, 0] * rotation[2, 1] - rotation[1, 1] * rotation[2, 0]))
    if det < 0:
        for k in range(3):
            rotation[k, 2] = -rotation[k, 2]
    return rotation
