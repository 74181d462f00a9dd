"""Approximate minimum-volume oriented bounding boxes, after Barequet & Har-Peled (2001).

The algorithm the ICRA 2008 paper uses, vectorised with numpy:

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

Points are ``(N, 3)`` float arrays in metres; the result is a :class:`~boxgrasp.box.Box`.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from boxgrasp.box import MIN_EXTENT, Box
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
    frame = principal_axes(columns)
    # The search runs on an even stride of at most ~2 * search_points points; only the final
    # box is grown over all of them. On dense clouds the stride changes the hull by less than
    # the point spacing, and it keeps the fit linear in N with a small constant.
    stride = max(1, columns.shape[1] // search_points)
    local = frame.T @ (columns[:, ::stride] if stride > 1 else columns)
    return frame, _Hull(local[:, _extreme_sample(local, sample_grid)].T)


def fit_hull(columns: np.ndarray, frame: np.ndarray, hull: _Hull, *,
             direction_grid: int = DIRECTION_GRID, refine_rounds: int = REFINE_ROUNDS,
             facet_axes: int = FACET_AXES, refine_starts: int = REFINE_STARTS) -> Box:
    """The second half of :func:`fit_columns`, from :func:`search_hull`'s frame and hull."""
    volumes, rotations = hull.fit_around(
        np.concatenate(
            [_directions(direction_grid), hull.large_facet_normals(facet_axes), hull.edge_axes()]
        )
    )
    volumes = np.append(volumes, hull.aligned_volume())
    rotations = np.concatenate([rotations, np.eye(3)[None]])
    # Refine the best few starts together: hold each axis of each box in turn and refit the
    # rectangle around it; a start keeps a refit that lowers its volume.
    starts = np.argsort(volumes)[:refine_starts]
    volume, rotation = volumes[starts], rotations[starts]
    for _ in range(refine_rounds):
        refits, frames = hull.fit_around(rotation.transpose(0, 2, 1).reshape(-1, 3))
        refits, frames = refits.reshape(-1, 3), frames.reshape(-1, 3, 3, 3)
        k = np.argmin(refits, axis=1)
        better = refits[np.arange(len(k)), k] < volume * (1 - REFINE_GAIN)
        if not better.any():
            break
        volume = np.where(better, refits[np.arange(len(k)), k], volume)
        rotation = np.where(better[:, None, None], frames[np.arange(len(k)), k], rotation)
    rotation = rotation[int(np.argmin(volume))]

    # Grow the best box and the PCA box over all points in one pass; the PCA box is the floor.
    rotations = (frame @ rotation, frame)
    local = np.concatenate(rotations, axis=1).T @ columns  # (6, N)
    lower, upper = local.min(axis=1), local.max(axis=1)
    sizes = np.maximum(upper - lower, MIN_EXTENT)
    i = 3 if np.prod(sizes[3:]) < np.prod(sizes[:3]) else 0  # the smaller; the fit on a tie
    return Box.from_local_bounds(lower[i : i + 3], upper[i : i + 3], rotations[i // 3])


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
    frame = principal_axes(columns)
    stride = max(1, columns.shape[1] // SEARCH_POINTS)
    local = frame.T @ columns[:, ::stride]
    hull = _Hull(local[:, _extreme_sample(local, SAMPLE_GRID)].T)
    rotation = frame @ hull.fit_around((frame.T @ up)[None])[1][0]
    side = rotation[:, 0] - (rotation[:, 0] @ up) * up  # exactly square to up
    side /= np.linalg.norm(side)
    rotation = np.stack([side, cross(up, side), up], axis=1)
    bounds = rotation.T @ columns
    lower, upper = bounds.min(axis=1), bounds.max(axis=1)
    if floor is not None:
        lower[2] = min(lower[2], floor)
    return Box.from_local_bounds(lower, upper, rotation)


def principal_axes(columns: np.ndarray, max_points: int = 8192) -> np.ndarray:
    """Right-handed rotation ``(3, 3)`` whose columns are the principal axes of ``columns (3, N)``,
    largest variance first. Large clouds use an even stride of ``max_points`` points: the frame
    only seeds the search, it need not be exact."""
    stride = max(1, columns.shape[1] // max_points)
    sample = columns[:, ::stride]
    centred = sample - sample.mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(centred @ centred.T)
    rotation = vectors[:, ::-1].copy()
    if np.linalg.det(rotation) < 0:
        rotation[:, 2] *= -1
    return rotation


def _extreme_sample(local: np.ndarray, cells: int) -> np.ndarray:
    """Indices of the grid-extreme points of ``local (3, N)`` (PCA coordinates).

    For each axis ``c``, the points are binned on a ``cells x cells`` grid over the other two
    axes, and each bin keeps its lowest and highest point along ``c``. A point's quantised ``c``
    coordinate and its index are packed into one int64 so that one unbuffered ``maximum.at`` /
    ``minimum.at`` pass per grid finds the extreme points themselves, not just their values.
    Works in preallocated buffers, row by row with scalar operands: this is the O(N) part.
    """
    n = local.shape[1]
    if n <= 8:
        return np.arange(n)
    lower, upper = local.min(axis=1), local.max(axis=1)
    cell = np.empty((3, n), dtype=np.int32)
    key = np.empty((3, n), dtype=np.int64)
    row = np.empty(n)
    for k in range(3):
        span = float(upper[k] - lower[k])
        np.subtract(local[k], float(lower[k]), out=row)
        row *= 1.0 / span if span > 1e-12 else 0.0  # in [0, 1]; sub-picometre spans are flat
        # Casting truncates, i.e. floors the non-negative values; the factor keeps 1.0 inside.
        np.multiply(row, cells * (1 - 1e-9), out=cell[k], casting="unsafe")
        np.multiply(row, float(_QUANT_LEVELS), out=key[k], casting="unsafe")
    key <<= _INDEX_BITS
    key |= np.arange(n, dtype=np.int64)
    bins = np.empty(n, dtype=np.int32)
    picked = []
    for c in range(3):
        np.multiply(cell[(c + 1) % 3], cells, out=bins)
        bins += cell[(c + 2) % 3]
        high = np.full(cells * cells, -1, dtype=np.int64)
        np.maximum.at(high, bins, key[c])
        low = np.full(cells * cells, np.iinfo(np.int64).max, dtype=np.int64)
        np.minimum.at(low, bins, key[c])
        occupied = high >= 0
        picked.append(high[occupied])
        picked.append(low[occupied])
    return np.unique(np.concatenate(picked) & ((1 << _INDEX_BITS) - 1))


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

    def __init__(self, sample: np.ndarray) -> None:
        self.normals = None
        #: The hull's volume (m³; 0 for a flat or tiny sample).
        self.volume = 0.0
        if len(sample) >= 5:
            try:
                # QJ joggles the input so flat or collinear samples still give a simplicial hull;
                # the joggled coordinates are never used, only which points and facets.
                hull = ConvexHull(sample, qhull_options="QJ")
            except QhullError:
                hull = None
            if hull is not None:
                self._from_hull(sample, hull)
                return
        self.vertices = sample
        count = len(sample)
        i, j = np.triu_indices(count, 1)
        self.edges = sample[j] - sample[i] if count > 1 else np.zeros((1, 3))  # every pair

    def _from_hull(self, sample: np.ndarray, hull: ConvexHull) -> None:
        simplices, neighbours = hull.simplices, hull.neighbors
        facet = np.repeat(np.arange(len(simplices)), 3)
        other = neighbours.ravel()
        once = facet < other  # each edge is shared by two facets; keep it once
        j = np.tile(np.arange(3), len(simplices))[once]
        f = facet[once]
        start = simplices[f, (j + 1) % 3]
        end = simplices[f, (j + 2) % 3]
        self.sample = sample
        self.vertices = sample[hull.vertices]
        self.ends = np.stack([start, end], axis=1)  # (E, 2): indices into the sample
        self.edges = sample[end] - sample[start]  # (E, 3)
        self.facets = np.stack([f, other[once]], axis=1)  # (E, 2)
        self.normals = hull.equations[:, :3]
        self.corners = sample[simplices]  # (F, 3, 3)
        # Of the joggled hull (QJ moves points by ~1e-11 of their span): a bound, not a fit.
        self.volume = float(hull.volume) * (1 - 1e-9)

    def large_facet_normals(self, count: int) -> np.ndarray:
        """Unit normals ``(<=count, 3)`` of the largest hull facets."""
        if self.normals is None or count <= 0:
            return np.zeros((0, 3))
        a, b, c = (self.corners[:, i] for i in range(3))
        area = np.linalg.norm(cross(b - a, c - a), axis=1)
        return self.normals[np.argsort(area)[::-1][:count]]

    def edge_axes(self, max_vertices: int = SMALL_HULL) -> np.ndarray:
        """For a small hull, every edge direction and every cross product of two edges: the
        grid of directions is too coarse for a hull of a handful of points, and these few
        hundred axes cost less than the search on a large hull."""
        if len(self.vertices) > max_vertices:
            return np.zeros((0, 3))
        edges = self.edges[np.linalg.norm(self.edges, axis=1) > 1e-12]
        i, j = np.triu_indices(len(edges), 1)
        axes = np.concatenate([edges, cross(edges[i], edges[j])])
        return axes[np.linalg.norm(axes, axis=1) > 1e-12]

    def aligned_volume(self) -> float:
        return float(np.prod(np.maximum(np.ptp(self.vertices, axis=0), MIN_EXTENT)))

    def fit_around(self, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each unit axis ``(K, 3)``, the smallest box with that axis around the hull.

        Returns volumes ``(K,)`` and rotations ``(K, 3, 3)`` (columns: the rectangle's two sides
        and the axis, right-handed).
        """
        d = axes / np.linalg.norm(axes, axis=1, keepdims=True)  # (K, 3)
        count = len(d)
        helper = np.eye(3)[np.argmin(np.abs(d), axis=1)]
        e1 = cross(d, helper)
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = cross(d, e1)
        plane = np.stack([e1, e2], axis=1)  # (K, 2, 3): a basis of the plane normal to d

        if self.normals is not None:
            facing = (self.normals @ d.T) > 0  # (F, K)
            silhouette = (facing[self.facets[:, 0]] != facing[self.facets[:, 1]]).T  # (K, E)
            # Gather each direction's silhouette edges to the front (padding repeats edges).
            counts = silhouette.sum(axis=1)
            width = max(1, int(counts.max()))
            order = np.argsort(~silhouette, axis=1, kind="stable")[:, :width]
            valid = np.arange(width) < counts[:, None]  # the silhouette edges come first
            edges = self.edges[order]  # (K, S, 3)
            # The outline's vertices are the silhouette edges' ends, each once (an outline
            # vertex ends two of them): the sample points they index, gathered to the front
            # the same way, the padding repeating the first.
            on = np.zeros((count, len(self.sample)), dtype=bool)
            rows, which = np.nonzero(silhouette)
            on[rows[:, None], self.ends[which]] = True
            corners = on.sum(axis=1)
            picked = np.argsort(~on, axis=1, kind="stable")[:, :max(1, int(corners.max()))]
            picked = np.where(np.arange(picked.shape[1]) < corners[:, None], picked,
                              picked[:, :1])
            outline = self.sample[picked]  # (K, P, 3)
        else:
            edges = np.broadcast_to(self.edges, (count, *self.edges.shape))
            valid = np.ones(edges.shape[:2], dtype=bool)
            outline = np.broadcast_to(self.vertices, (count, *self.vertices.shape))
        flat_edges = np.einsum("kse,kte->kst", edges, plane)  # (K, S, 2)
        length = np.sqrt(flat_edges[..., 0] ** 2 + flat_edges[..., 1] ** 2)  # as norm(axis=2)
        valid &= length > 1e-12
        u = flat_edges / np.where(valid, length, 1.0)[:, :, None]
        flat = np.einsum("kme,kte->ktm", outline, plane)  # (K, 2, P)
        along = u @ flat  # (K, S, P)
        across = np.stack([-u[:, :, 1], u[:, :, 0]], axis=2) @ flat
        area = np.maximum(np.ptp(along, axis=2), MIN_EXTENT) * np.maximum(
            np.ptp(across, axis=2), MIN_EXTENT
        )
        area = np.where(valid, area, np.inf)
        height = np.maximum(np.ptp(d @ self.vertices.T, axis=1), MIN_EXTENT)  # (K,)
        pick = np.argmin(area, axis=1)
        rows = np.arange(count)
        volumes = area[rows, pick] * height
        best = u[rows, pick]  # (K, 2)
        # No usable edge (all points on the axis): any frame around the axis will do.
        lost = ~np.isfinite(volumes)
        best[lost] = (1.0, 0.0)
        volumes[lost] = MIN_EXTENT**2 * height[lost]
        side = np.einsum("kt,kte->ke", best, plane)
        rotations = np.stack([side, cross(d, side), d], axis=2)
        return volumes, rotations
