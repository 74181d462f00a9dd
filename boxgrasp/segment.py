"""Scene segmentation: remove the support plane, crop to a workspace, split the rest into
objects, choose the one to plan for (step 1 of the method, after the points).

* The support plane: RANSAC over plane hypotheses from random point triples, all scored at once
  on a sample of the points; with ``up`` given, only planes within ``max_tilt_deg`` of
  horizontal count, and only points above the plane are kept. A plane must be able to carry
  what stands on it (:func:`fit_plane`), so an object's own points — a box's top face, a
  bowl's bottom — give no support plane. The winner is refined by least squares on its
  inliers.
* Objects: Euclidean clustering — the points are merged into cells of the clustering tolerance,
  cells that touch are linked, and the connected components (a compiled union-find) are the
  objects; clusters one above the other (their footprints overlap) are one object; clusters
  under ``min_cluster`` points are dropped.
* The object: the largest, the one nearest to a point (or to a pixel's ray), or all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from boxgrasp.box import Box, inside_boxes, plane_basis
from boxgrasp.compiled import compiled
from boxgrasp.errors import InputError
from boxgrasp.mvbb import cross
from boxgrasp.points import (
    MIN_POINTS,
    column_max,
    column_mean,
    column_min,
    greatest_at,
    least_at,
    pick,
    row_norm,
    scaled_cells,
)

#: Clusters whose footprints overlap by this share of the smaller one's are one object (see
#: :func:`merge_stacked`).
STACKED = 0.25
#: A cluster whose lowest point is more than this (m) above the support does not stand on it;
#: within :data:`ATTACHED` (m) of a cluster that does, it is a part of that one.
FLOATING = 0.02
ATTACHED = 0.03
#: Grids of at most this many cells number their occupied cells densely (see :func:`cluster`).
DENSE_CELLS = 1 << 24
#: A cluster this share of a cloud's points is an object even under ``min_cluster``: an
#: object's own points, sent alone, are not noise however few they are.
SMALL_CLOUD_SHARE = 0.05


@dataclass(frozen=True)
class Plane:
    """``normal · x = offset``; ``normal (3,)`` unit, towards the side the objects are on;
    ``inliers``: how many of the RANSAC scoring sample lie on it."""

    normal: np.ndarray
    offset: float
    inliers: int

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed heights ``(N,)`` above the plane, in the points' precision (a float32 scene
        stays float32: its depth noise is far above the rounding)."""
        return points @ self.normal.astype(points.dtype) - points.dtype.type(self.offset)


@dataclass(frozen=True)
class Segmentation:
    """Index arrays into the input points: one per object (largest first); what was removed."""

    objects: list[np.ndarray]
    plane: Plane | None
    plane_points: int
    below_plane: int
    outside_workspace: int
    small_clusters: int
    small_cluster_points: int
    #: The plane found was an object's top face, not a support (see :func:`segment`).
    top_face: bool = False
    #: Per object, the height along the plane's normal of what it stands on where that is not
    #: the plane (a tray's or a bowl's bottom: :func:`split_carried`), else None.
    supports: list[float | None] | None = None
    #: Per object, the index of the object that carries it (:func:`split_carried`), else None.
    carriers: list[int | None] | None = None

    def support_of(self, index: int) -> float | None:
        """The height (along the plane's normal) object ``index`` stands on, where it is not
        the plane; None for the plane's (or no support known)."""
        return None if self.supports is None else self.supports[index]

    def carrier_of(self, index: int) -> int | None:
        """The object that carries object ``index`` (a tray it stands in), else None."""
        return None if self.carriers is None else self.carriers[index]

    def report(self) -> dict:
        report = {
            "plane_points": self.plane_points, "below_plane": self.below_plane,
            "outside_workspace": self.outside_workspace, "objects": len(self.objects),
            "object_points": [len(o) for o in self.objects],
            "small_clusters": self.small_clusters,
            "small_cluster_points": self.small_cluster_points,
        }
        if self.top_face:
            report["plane_was_object_top"] = True
        return report


def fit_plane(points: np.ndarray, *, up=None, viewpoint=None, threshold: float = 0.004,
              iterations: int = 256, max_tilt_deg: float = 20.0, sample: int = 2000,
              candidates: int = 8, seed: int = 0) -> Plane | None:
    """The support plane of ``points (N, 3)`` by RANSAC (vectorised over hypotheses), or None.

    A plane's "above" is the side of ``up`` (only planes within ``max_tilt_deg`` of level
    count then), else the side of ``viewpoint``, else the side with more points. Of the
    ``candidates`` planes with the most inliers, the first that could carry what stands on it
    wins (:func:`_carries`): not the top face of a box seen alone (its sides hang below it),
    nor the inner bottom of a bowl (its rim reaches beyond it). The winner is refined by least
    squares on its inliers."""
    if len(points) < 3:
        return None
    rng = np.random.default_rng(seed)
    # A draw with repeats: without, numpy would shuffle all N to pick a few thousand.
    scoring = points[rng.integers(0, len(points), min(sample, len(points)))].astype(np.float64)
    triples = points[rng.integers(0, len(points), (iterations, 3))].astype(np.float64)
    normals = cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = row_norm(normals)
    ok = length > 1e-12
    normals = normals[ok] / length[ok, None]
    anchors = triples[ok, 0]
    if up is not None:
        up = np.asarray(up, float) / np.linalg.norm(up)
        normals *= np.where(normals @ up < 0, -1.0, 1.0)[:, None]
        level = normals @ up >= np.cos(np.radians(max_tilt_deg))
        normals, anchors = normals[level], anchors[level]
    elif viewpoint is not None:
        towards = np.einsum("ij,ij->i", normals, np.asarray(viewpoint, float) - anchors)
        normals *= np.where(towards < 0, -1.0, 1.0)[:, None]
    if not len(normals):
        return None
    offsets = np.einsum("ij,ij->i", normals, anchors)
    # Each hypothesis's inliers (and, for the side with more points, the points above and
    # below it) counted in one compiled pass, with no (sample, hypotheses) array: a fresh
    # array of that size costs more in page faults than the arithmetic.
    inliers, above, below = _plane_counts(np.ascontiguousarray(scoring),
                                          np.ascontiguousarray(normals), offsets, threshold)
    if up is None and viewpoint is None:  # above: the side with more points
        flip = np.where(above < below, -1.0, 1.0)
        normals, offsets = normals * flip[:, None], offsets * flip
    order = np.argsort(-inliers, kind="stable")[:candidates]
    order = order[inliers[order] >= 3]
    distance = scoring @ normals[order].T - offsets[order]  # (sample, candidates), signed
    # The first candidate is a scene's table, most often: it is tested alone. Most of the
    # others of an object's own cloud are its top faces, with its sides under them: their
    # extents and that first test of :func:`_carries` are made for all of them at once (each
    # plane's extents are its own: the same numbers either way).
    for group in (slice(0, 1), slice(1, len(order))):
        extents = _extents(scoring, distance[:, group], normals[order[group]], threshold)
        for c, best in enumerate(range(len(order))[group]):
            if _carried(extents, c, distance[:, best], threshold):
                return _refine(scoring, distance[:, best], normals[order[best]],
                               offsets[order[best]], threshold)
    return None


@compiled("UniTuple(i8[::1], 3)(f8[:, ::1], f8[:, ::1], f8[::1], f8)")
def _plane_counts(points, normals, offsets, threshold):  # pragma: no cover - see fit_plane
    """For each plane ``(K,)`` (unit ``normals``, ``offsets``): how many of ``points (S, 3)``
    lie within ``threshold`` of it, beyond it above and beyond it below."""
    count = normals.shape[0]
    inliers = np.zeros(count, dtype=np.int64)
    above = np.zeros(count, dtype=np.int64)
    below = np.zeros(count, dtype=np.int64)
    for k in range(count):
        n0, n1, n2, offset = normals[k, 0], normals[k, 1], normals[k, 2], offsets[k]
        on, up, down = 0, 0, 0
        for i in range(points.shape[0]):
            d = points[i, 0] * n0 + points[i, 1] * n1 + points[i, 2] * n2 - offset
            on += abs(d) < threshold
            up += d > threshold
            down += d < -threshold
        inliers[k], above[k], below[k] = on, up, down
    return inliers, above, below


#: The share of the points above a support plane that must stand within its extent, and the
#: most (as a share of its inliers) that may lie under it within that extent: under a real
#: table at most 0.6 % (stereo; 0.1 % from depth, household training scenes), under a level
#: slice through a lying bottle's curved side some 10 %.
CARRIED = 0.8
UNDER = 0.03
#: How much larger (in area) than what stands on it a support plane's extent must be: a table
#: reaches beyond its objects, an object's own bottom face does not.
SURROUND = 1.5


def _carries(points: np.ndarray, height: np.ndarray, normal: np.ndarray, threshold: float,
             margin: float = 0.01) -> bool:
    """Whether the plane (the points' signed ``height (N,)`` above it, ``normal`` its unit
    normal) could be what the rest stands on. A camera sees a table from above, so within the
    table's extent (its inliers' 2–98 % range in the plane, grown by ``margin``) hardly a point
    lies under it (at most :data:`UNDER` of its inliers: not a box's top face, whose sides hang
    below it, nor a level slice through an object), and what stands on it stands within that
    extent (at least :data:`CARRIED` of the points above it: not a bowl's inner bottom, whose
    rim reaches beyond it), and the table reaches beyond it (an extent :data:`SURROUND` times
    the area of theirs: not an object's own bottom face, in a cloud of all its sides)."""
    return _carried(_extents(points, height[:, None], normal[None], threshold, margin), 0,
                    height, threshold)


@dataclass
class _Extents:
    """Candidate planes' extents over the same points: each point in each plane ``flat (C, N,
    2)``, the inliers' 2–98 % range ``low, high (C, 2)``, which points lie within it grown by
    the margin ``inside (C, N)``, and whether more than :data:`UNDER` of the inliers' count
    lie under the plane there ``under (C,)``."""

    flat: np.ndarray
    low: np.ndarray
    high: np.ndarray
    inside: np.ndarray
    under: np.ndarray


def _extents(points: np.ndarray, heights: np.ndarray, normals: np.ndarray,
             threshold: float, margin: float = 0.01) -> _Extents:
    """:class:`_Extents` of ``C`` planes (the points' signed ``heights (N, C)`` above them,
    ``normals (C, 3)``), all at once, in one compiled pass (:func:`_extents_kernel`): the
    percentiles by numpy's linear rule (np.percentile's values)."""
    bases = np.array([plane_basis(n) for n in normals]).reshape(-1, 3, 2)
    flat, low, high, inside, under = _extents_kernel(
        np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(heights, dtype=float),
        bases, threshold, margin, UNDER)
    return _Extents(flat, low, high, inside, under)


@compiled("Tuple((f8[:, :, ::1], f8[:, ::1], f8[:, ::1], b1[:, ::1], b1[::1]))"
          "(f8[:, ::1], f8[:, ::1], f8[:, :, ::1], f8, f8, f8)")
def _extents_kernel(points, heights, bases, threshold, margin,
                    under_share):  # pragma: no cover - compiled; see _extents
    """:func:`_extents`: for each plane ``c``, the points in its plane basis ``bases[c]``
    (:func:`~boxgrasp.box.plane_basis`), the 2 % and 98 % points of its inliers' coordinates
    per axis (two neighbouring order statistics by selection, then numpy's linear rule: to the
    bit np.percentile's; NaN without inliers), which points lie within that range grown by
    ``margin``, and whether more than ``under_share`` of the inliers' count lie beyond the
    plane below within it."""
    n, planes = points.shape[0], bases.shape[0]
    flat = np.empty((planes, n, 2))
    low = np.full((planes, 2), np.nan)
    high = np.full((planes, 2), np.nan)
    inside = np.zeros((planes, n), dtype=np.bool_)
    under = np.zeros(planes, dtype=np.bool_)
    values = np.empty(n)
    for c in range(planes):
        f0, f1, f2 = bases[c, 0, 0], bases[c, 1, 0], bases[c, 2, 0]
        s0, s1, s2 = bases[c, 0, 1], bases[c, 1, 1], bases[c, 2, 1]
        for i in range(n):
            x, y, z = points[i, 0], points[i, 1], points[i, 2]
            flat[c, i, 0] = x * f0 + y * f1 + z * f2
            flat[c, i, 1] = x * s0 + y * s1 + z * s2
        count = 0
        for axis in range(2):
            m = 0
            for i in range(n):
                if abs(heights[i, c]) < threshold:
                    values[m] = flat[c, i, axis]
                    m += 1
            count = m
            if m == 0:
                continue
            for q in range(2):
                virtual = (m - 1) * (0.02 if q == 0 else 0.98)
                previous = min(int(np.floor(virtual)), m - 1)
                gamma = virtual - previous
                a, b = _order_pair(values, m, previous, q == 1)
                step = b - a
                value = b - step * (1 - gamma) if gamma >= 0.5 else a + step * gamma
                if q == 0:
                    low[c, axis] = value
                else:
                    high[c, axis] = value
        lo0, hi0 = low[c, 0] - margin, high[c, 0] + margin
        lo1, hi1 = low[c, 1] - margin, high[c, 1] + margin
        below = 0
        for i in range(n):
            within = (flat[c, i, 0] >= lo0 and flat[c, i, 0] <= hi0
                      and flat[c, i, 1] >= lo1 and flat[c, i, 1] <= hi1)
            inside[c, i] = within
            below += within and heights[i, c] <= -threshold
        under[c] = below > under_share * count
    return flat, low, high, inside, under


@compiled("UniTuple(f8, 2)(f8[::1], i8, i8, b1)")
def _order_pair(values, m, previous, top):  # pragma: no cover - compiled; _extents
    """The ``previous``-th smallest of ``values[:m]`` and the next one (itself when it is the
    last): ``np.partition(values[:m], previous)[previous]`` and the least after it, the two
    order statistics np.percentile's linear rule reads. From a max-heap of the
    few values past the nearer end (``top``: the largest), not a partition of all ``m``:
    the 2 % and 98 % points need some 2 % of them."""
    sign = -1.0 if top else 1.0
    t = m - 1 - previous
    size = t + 1 if top else min(previous + 2, m)
    heap = np.empty(size)
    count = 0
    for i in range(m):
        w = sign * values[i]
        if count < size:  # push, sifting up
            j = count
            count += 1
            while j > 0:
                parent = (j - 1) // 2
                if heap[parent] >= w:
                    break
                heap[j] = heap[parent]
                j = parent
            heap[j] = w
        elif w < heap[0]:  # replace the largest, sifting down
            j = 0
            while True:
                child = 2 * j + 1
                if child >= size:
                    break
                if child + 1 < size and heap[child + 1] > heap[child]:
                    child += 1
                if heap[child] <= w:
                    break
                heap[j] = heap[child]
                j = child
            heap[j] = w
    largest = heap[0]  # the heap's: order statistic size - 1 of the signed values
    second = largest
    if size >= 2:
        second = heap[1] if size == 2 or heap[1] >= heap[2] else heap[2]
    if top:
        return sign * largest, (sign * second if t >= 1 else sign * largest)
    if size == previous + 2:
        return second, largest
    return largest, largest


def _carried(extents: _Extents, c: int, height: np.ndarray, threshold: float) -> bool:
    """:func:`_carries` for candidate ``c`` of ``extents`` (its points' ``height (N,)``)."""
    if extents.under[c]:
        return False
    above = height >= threshold
    if not above.any():
        return True  # an empty table
    carried = np.percentile(extents.flat[c][above], [2, 98], axis=0)
    return bool((above & extents.inside[c]).sum() >= CARRIED * above.sum()
                and np.prod(extents.high[c] - extents.low[c])
                >= SURROUND * np.prod(np.diff(carried, axis=0)))


def _refine(points, height, normal, offset, threshold) -> Plane:
    """Least-squares refinement on the inliers (the normal of their scatter)."""
    inliers = points[np.abs(height) < threshold]
    if len(inliers) >= 3:
        center = column_mean(inliers)
        centred = inliers - center
        _, vectors = np.linalg.eigh(centred.T @ centred)
        normal = vectors[:, 0] * (np.sign(vectors[:, 0] @ normal) or 1.0)
        offset = float(normal @ center)
    return Plane(normal, float(offset), len(inliers))


def cluster(points: np.ndarray, tolerance: float = 0.01) -> np.ndarray:
    """Euclidean-cluster labels ``(N,)``: points chained by gaps under ``tolerance`` (m)
    share a label. The points fall into cubic cells of ``tolerance``; cells that touch (a
    face, an edge or a corner) are linked, and the connected components (union-find,
    :func:`_components`) are the clusters: two points closer than the tolerance always
    share a label (and points up to twice the cell's diagonal apart may), and the cost
    follows the occupied cells, not the points."""
    if not len(points):
        return np.zeros(0, dtype=np.int64)
    cell = tolerance
    grid = scaled_cells(points, column_min(points), 1 / cell) + 1  # a margin of 1
    size = column_max(grid) + 2
    keys = (grid[:, 0] * size[1] + grid[:, 1]) * size[2] + grid[:, 2]  # one int per cell
    total = int(np.prod(size))
    if total <= DENSE_CELLS:  # number the occupied cells by a dense count, without a sort
        occupied = np.bincount(keys, minlength=total) > 0
        cells = np.flatnonzero(occupied)
        inverse = (np.cumsum(occupied) - 1)[keys]
    else:
        cells, inverse = np.unique(keys, return_inverse=True)
        inverse = inverse.ravel()
    # The 13 neighbours ahead of each cell (the other 13 are behind it, seen from them); the
    # margin keeps a neighbour's key from wrapping onto another row.
    steps = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                      if (i, j, k) > (0, 0, 0)])
    offsets = (steps[:, 0] * size[1] + steps[:, 1]) * size[2] + steps[:, 2]
    ahead = cells[None, :] + offsets[:, None]  # (13, C)
    found = np.minimum(np.searchsorted(cells, ahead), len(cells) - 1)
    linked = cells[found] == ahead
    first = np.broadcast_to(np.arange(len(cells)), ahead.shape)[linked]
    return _components(len(cells), np.ascontiguousarray(first, dtype=np.int64),
                       np.ascontiguousarray(found[linked], dtype=np.int64))[inverse]


@compiled("i8[::1](i8, i8[::1], i8[::1])")
def _components(count, first, second):  # pragma: no cover - compiled; see cluster
    """Connected components of ``count`` nodes linked in pairs ``first[i], second[i]``: a
    label per node, numbered by each component's lowest node (scipy.sparse.csgraph's
    connected_components' labels), by union-find."""
    parent = np.arange(count)
    for i in range(first.shape[0]):
        a, b = first[i], second[i]
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        if a != b:
            if a < b:
                parent[b] = a
            else:
                parent[a] = b
    labels = np.empty(count, dtype=np.int64)
    next_label = 0
    for node in range(count):
        root = node
        while parent[root] != root:
            root = parent[root]
        if root == node:
            labels[node] = next_label
            next_label += 1
        else:
            labels[node] = labels[root]
    return labels


def merge_stacked(points: np.ndarray, labels: np.ndarray, normal: np.ndarray,
                  cell: float = 0.01, share: float = STACKED, floor: float | None = None,
                  lift: float = FLOATING, reach: float = ATTACHED) -> np.ndarray:
    """Cluster ``labels (N,)`` with those merged whose footprints — the cells of side ``cell``
    (m) they cover seen along ``normal`` (up) — overlap by at least ``share`` of the smaller
    one's: parts one above the other are one object (a duck's head over its body, which the
    camera sees apart where the body hides the neck), or a stack grasped as one. Not where
    one of the two floats (its lowest point more than ``lift`` above the support at height
    ``floor`` along ``normal``; default: the lowest point of all) and in every cell they share
    it is more than ``reach`` above or below the other: a shelf over the object, not a part
    of it."""
    count = int(labels.max()) + 1 if len(labels) else 0
    if count < 2:
        return labels  # one cluster (an object's own points): nothing to merge
    flat = np.floor(points @ plane_basis(normal) / cell)
    flat = (flat - column_min(flat)).astype(np.int64)
    cells = flat[:, 0] * (int(flat[:, 1].max()) + 1) + flat[:, 1]
    key = cells * count + labels
    pairs = np.unique(key)  # (cell, cluster), sorted by cell
    cell_of, label_of = np.divmod(pairs, count)
    footprint = np.bincount(label_of, minlength=count)
    # Clusters sharing a cell: consecutive pairs of the same cell, all combinations (``first``,
    # ``second``: the two pairs' rows of ``pairs``).
    starts = np.flatnonzero(np.r_[True, cell_of[1:] != cell_of[:-1]])
    sizes = np.diff(np.r_[starts, len(cell_of)])
    first, second = [], []
    for k in range(2, int(sizes.max()) + 1 if len(sizes) else 0):
        for i in range(k):
            for j in range(i + 1, k):
                rows = starts[sizes == k]
                first.append(rows + i)
                second.append(rows + j)
    if not first:
        return labels
    first, second = np.concatenate(first), np.concatenate(second)
    a, b = label_of[first], label_of[second]
    edge, which, shared = np.unique(a * count + b, return_inverse=True, return_counts=True)
    a, b = np.divmod(edge, count)
    keep = shared >= share * np.minimum(footprint[a], footprint[b])
    height = points @ normal
    lowest = least_at(labels, height, count)
    floats = lowest - (float(lowest.min()) if floor is None else floor) > lift
    if (keep & (floats[a] | floats[b])).any():
        # Each shared cell's gap between the two (negative where they overlap in height),
        # the least over the cells each pair shares.
        inverse = np.searchsorted(pairs, key)  # each point's pair
        low, high = least_at(inverse, height, len(pairs)), greatest_at(inverse, height,
                                                                      len(pairs))
        gap = np.maximum(low[second] - high[first], low[first] - high[second])
        apart = least_at(which, gap, len(edge)) > reach
        keep &= ~((floats[a] | floats[b]) & apart)
    return _components(count, np.ascontiguousarray(a[keep], dtype=np.int64),
                       np.ascontiguousarray(b[keep], dtype=np.int64))[labels]


def segment(points: np.ndarray, *, up=None, viewpoint=None,
            plane_threshold: float | np.ndarray = 0.004, remove_plane: bool = True,
            workspace: tuple | None = None, tolerance: float = 0.01, min_cluster: int = 200,
            seed: int = 0) -> Segmentation:
    """Split a scene cloud into objects. ``plane_threshold`` (m) may be one value or one per
    point (stereo noise grows with the square of the depth); ``workspace`` is
    ``(lower (3,), upper (3,))`` in the points' frame; ``up`` and ``viewpoint`` say which side
    of a plane is above (:func:`fit_plane`). A small cloud (an object's own points) keeps
    clusters down to :data:`SMALL_CLOUD_SHARE` of its points when that is under
    ``min_cluster``. Raises :class:`InputError` when no object is left."""
    keep = np.ones(len(points), dtype=bool)
    plane, plane_points, below = None, 0, 0
    threshold = np.broadcast_to(np.asarray(plane_threshold, float), (len(points),))
    if remove_plane:
        plane = fit_plane(points, up=up, viewpoint=viewpoint,
                          threshold=float(np.median(plane_threshold)), seed=seed)
        if plane is not None:
            height = plane.height(points)
            on = np.abs(height) < threshold
            under = height <= -threshold  # nothing stands under its support
            plane_points, below = int(on.sum()), int(under.sum())
            keep &= ~on & ~under
    outside = 0
    inside = np.ones(len(points), dtype=bool)
    if workspace is not None:
        lower, upper = (np.asarray(b, float) for b in workspace)
        inside = ((points >= lower) & (points <= upper)).all(axis=1)
        outside = int((keep & ~inside).sum())
        keep &= inside
    least = min(min_cluster, max(MIN_POINTS, math.ceil(SMALL_CLOUD_SHARE * len(points))))
    normal = plane.normal if plane is not None else up
    floor = plane.offset if plane is not None else None  # the support's height along normal
    objects, small, sizes = _objects(points, keep, tolerance, normal, least, floor)
    top_face = False
    if (not objects and plane is not None and below
            and _extent(points[on], plane.normal).min() <= TOP_FACE):
        # Nothing stands on the plane, yet points hang under it, and it is no wider than an
        # object: an object's own cloud whose top face is its largest plane (a book lying
        # flat), not a table. The plane and what hangs under it are the object; no support.
        found = _objects(points, (on | under) & inside, tolerance, plane.normal, least)
        if found[0]:
            (objects, small, sizes), top_face, plane = found, True, None
    supports = carriers = None
    if objects and plane is not None:
        objects, supports, carriers = split_carried(points, objects, plane.normal,
                                                    plane.offset, float(np.median(threshold)),
                                                    tolerance, least)
    if not objects:
        raise InputError(
            f"no object left after segmentation: {plane_points} plane points, {below} below "
            f"the plane, {outside} outside the workspace, {len(small)} clusters under "
            f"min_cluster {least} points", field="points", code="nothing_left")
    return Segmentation(objects, plane, plane_points, below, outside, int(len(small)),
                        int(sizes[small].sum()), top_face, supports, carriers)


#: A plane no wider than this (m, its smaller extent) with points hanging under it and nothing
#: on it may be an object's top face rather than a support.
TOP_FACE = 0.3


def _extent(points: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """The 2–98 % extents (2,) of ``points`` in the plane of ``normal``."""
    low, high = np.percentile(points @ plane_basis(normal), [2, 98], axis=0)
    return high - low


#: A level layer this low in a cluster (m over its lowest point), this wide (m, its smaller
#: 2–98 % extent) and this share of its points may carry what else is in the cluster (a
#: tray's or a bowl's bottom): see :func:`split_carried`.
CARRIER_DEPTH = 0.03
CARRIER_WIDTH = 0.12
CARRIER_SHARE = 0.1
#: What it carries is an object of its own where its footprint's larger extent is at most this
#: share of the layer's smaller one (a tray's walls, as wide as the layer, stay the tray's).
CARRIED_SIZE = 0.9


def split_carried(points: np.ndarray, objects: list[np.ndarray], normal: np.ndarray,
                  floor: float, threshold: float, tolerance: float, least: int
                  ) -> tuple[list[np.ndarray], list[float | None], list[int | None]]:
    """Objects standing on another one rather than on the support: in each cluster, a level
    layer low in it (:data:`CARRIER_DEPTH`), wide (:data:`CARRIER_WIDTH`) and a share of its
    points (:data:`CARRIER_SHARE`) — a tray's or a bowl's bottom — and, clustered again above
    it, the parts much smaller than the layer (:data:`CARRIED_SIZE`) that the rest above it
    stands around (:func:`_surrounded`: a tray's walls, a bowl's): each of those is an
    object of its own standing on the layer (its support height, returned per object), and
    the rest (the layer, the tray's walls) stays one object, an obstacle to the others. A
    part on a bare layer is not split (a clamp's screw over its jaw; a board's cup too). A
    book's top face leaves its sides, a plate's its rim, a bowl's bottom its walls: as wide as
    the layer, nothing is split. Returns the objects (largest first), each one's support
    height along ``normal`` (None: the plane's, at ``floor``) and the index of the object
    that carries it (None: none)."""
    out: list[tuple[np.ndarray, float | None, int]] = []  # (points, support, group)
    basis = plane_basis(normal)
    for members in objects:
        height = points[members] @ normal
        low = float(height.min())
        layer = _carrier_level(height, low, threshold)
        split = None
        if layer is not None and layer - floor > threshold:
            on = np.abs(height - layer) < threshold
            flat = points[members] @ basis
            extent = (np.percentile(flat[on], 98, axis=0) - np.percentile(flat[on], 2, axis=0)
                      if on.sum() >= max(3, CARRIER_SHARE * len(members)) else np.zeros(2))
            if extent.min() >= CARRIER_WIDTH:
                above = np.flatnonzero(height >= layer + threshold)
                if len(above) >= least:
                    labels = cluster(points[members[above]], tolerance)
                    labels = merge_stacked(points[members[above]], labels, normal, floor=layer)
                    sizes = np.bincount(labels)
                    small = [label for label in np.flatnonzero(sizes >= least)
                             if np.ptp(flat[above[labels == label]], axis=0).max()
                             <= CARRIED_SIZE * extent.min()]
                    # The rest above the layer (a tray's walls) must stand around each part:
                    # a part on a bare layer is the same object's (a clamp's jaw and screw).
                    rim = above[~np.isin(labels, small)]
                    parts = [above[labels == label] for label in small
                             if _surrounded(flat[above[labels == label]], flat[rim])]
                    if parts:
                        split = parts
        if split is None:
            out.append((members, None, -1))
            continue
        taken = np.zeros(len(members), dtype=bool)
        group = len(out)  # the carrier's place in ``out``, before the sort
        out.append((members, None, -1))  # the carrier, its points set below
        for part in split:
            taken[part] = True
            out.append((members[part], layer, group))
        out[group] = (members[~taken], None, -1)
    order = sorted(range(len(out)), key=lambda k: -len(out[k][0]))
    where = {k: rank for rank, k in enumerate(order)}
    return ([out[k][0] for k in order], [out[k][1] for k in order],
            [where[out[k][2]] if out[k][2] >= 0 else None for k in order])


#: A part is surrounded where the points around it fill this many of :data:`RIM_SECTORS`
#: sectors about its centre (seen along up), each with :data:`RIM_POINTS` points at least.
RIM_SECTORS = 8
RIM_FILLED = 6
RIM_POINTS = 5


def _surrounded(part: np.ndarray, around: np.ndarray) -> bool:
    """Whether the points ``around (M, 2)`` stand around ``part (P, 2)`` (in-plane
    coordinates): they fill :data:`RIM_FILLED` of :data:`RIM_SECTORS` sectors about the
    part's centre, beyond its own extent."""
    if len(around) < RIM_FILLED * RIM_POINTS:
        return False
    offset = around - column_mean(part)
    reach = np.ptp(part, axis=0).max() / 2
    out = offset[np.hypot(offset[:, 0], offset[:, 1]) > reach]
    sector = np.floor((np.arctan2(out[:, 1], out[:, 0]) + np.pi) / (2 * np.pi)
                      * RIM_SECTORS).astype(np.int64) % RIM_SECTORS
    return int((np.bincount(sector, minlength=RIM_SECTORS) >= RIM_POINTS).sum()) >= RIM_FILLED


def _carrier_level(height: np.ndarray, low: float, threshold: float) -> float | None:
    """The height of the most populated level within :data:`CARRIER_DEPTH` of ``low`` (bins of
    twice ``threshold``), the median of its points; None without points there."""
    near = height[height <= low + CARRIER_DEPTH]
    if not len(near):
        return None
    width = 2 * threshold
    bins = np.floor((near - low) / width).astype(np.int64)
    best = int(np.argmax(np.bincount(bins)))
    return float(np.median(near[bins == best]))


def merge_floating(points: np.ndarray, labels: np.ndarray, normal: np.ndarray,
                   floor: float | None, least: int, lift: float = FLOATING,
                   reach: float = ATTACHED) -> np.ndarray:
    """Cluster ``labels (N,)`` with each cluster (of at least ``least`` points) that floats —
    its lowest point more than ``lift`` above the support at height ``floor`` along
    ``normal`` (default: the lowest point of all) — joined to the nearest cluster that stands
    on the support and comes within ``reach`` of it. Nothing rests in the air: a pitcher's or
    a mug's handle that the camera sees apart from the body (the gap where the handle meets
    it is hidden) is the body's, and its grasp is the object's, not an obstacle's."""
    count = int(labels.max()) + 1 if len(labels) else 0
    if count < 2:
        return labels  # one cluster: none floats beside another
    height = points @ normal
    lowest = least_at(labels, height, count)
    sizes = np.bincount(labels, minlength=count)
    base = float(lowest.min()) if floor is None else floor
    floating = (lowest - base > lift) & (sizes >= least)
    standing = ~floating & (sizes >= least)
    if not floating.any() or not standing.any():
        return labels
    grounded = np.flatnonzero(standing[labels])
    tree = cKDTree(points[grounded])
    out = labels.copy()
    for part in np.flatnonzero(floating):
        mine = labels == part
        distance, nearest = tree.query(points[mine], distance_upper_bound=reach)
        if np.isfinite(distance).any():
            out[mine] = labels[grounded[nearest[int(np.argmin(distance))]]]
    return out


def _objects(points: np.ndarray, keep: np.ndarray, tolerance: float, normal, least: int,
             floor: float | None = None):
    """The clusters of the ``keep`` points of at least ``least`` points (index arrays, largest
    first), the labels of the smaller ones and every cluster's size. With ``normal`` (up),
    clusters one above the other (:func:`merge_stacked`) and parts that float beside one
    that stands on the support at height ``floor`` (:func:`merge_floating`) are joined (not a
    shelf over an object: see :func:`merge_stacked`)."""
    index = np.flatnonzero(keep)
    points = pick(points, index)
    labels = cluster(points, tolerance)
    if normal is not None:
        normal = np.asarray(normal, float)
        labels = merge_stacked(points, labels, normal, floor=floor)
        labels = merge_floating(points, labels, normal, floor, least)
    sizes = np.bincount(labels) if len(labels) else np.zeros(0, dtype=np.int64)
    big = np.flatnonzero(sizes >= least)
    big = big[np.argsort(-sizes[big], kind="stable")]
    small = np.ones(len(sizes), dtype=bool)
    small[big] = False  # the other labels, ascending (np.setdiff1d's, without its sort)
    return [index[labels == b] for b in big], np.flatnonzero(small), sizes


#: The most (point, box) pairs :func:`furniture` tests at once.
WITHIN_PAIRS = 1 << 20


def furniture(segmentation: Segmentation, points: np.ndarray, boxes: list[Box] = (),
              margin: float = 0.01) -> list[int]:
    """The objects (indices, ascending) that are furniture rather than what a robot picks:
    one that carries another (a tray another stands in: :func:`split_carried`), or one whose
    points lie at least half within ``margin`` (m) of one of ``boxes`` (the furniture the
    robot knows, a shelf it sends as a scene box; only those whose bounding sphere reaches
    the object's bounds are tested). From the points alone a shelf on its legs and a toy on
    its wheels look the same; what the robot knows tells them apart."""
    objects = segmentation.objects
    if len(objects) < 2:
        return []
    carriers = {c for k in range(len(objects)) if (c := segmentation.carrier_of(k)) is not None}
    out = []
    for i, members in enumerate(objects):
        if i in carriers:
            out.append(i)
            continue
        if not boxes:
            continue
        mine = points[members]
        low, high = column_min(mine), column_max(mine)
        near = [b for b in boxes if np.linalg.norm(np.clip(b.center, low, high) - b.center)
                <= np.linalg.norm(b.half_extents) + margin]
        if not near:
            continue
        step = max(1, WITHIN_PAIRS // len(near))
        within = sum(int(inside_boxes(mine[k:k + step], near, margin).any(axis=1).sum())
                     for k in range(0, len(mine), step))
        if 2 * within >= len(mine):
            out.append(i)
    return out


def choose(segmentation: Segmentation, points: np.ndarray, how: str = "largest",
           near: np.ndarray | None = None, passed: list[int] | None = None) -> list[int]:
    """Which objects to plan for: ``largest`` (default: the largest that is not furniture,
    ``passed``, by default :func:`furniture`; the largest of all where every one is),
    ``nearest`` (to the point ``near``), or ``all`` — indices into
    ``segmentation.objects``."""
    if how == "largest":
        skip = set(furniture(segmentation, points) if passed is None else passed)
        return [next((i for i in range(len(segmentation.objects)) if i not in skip), 0)]
    if how == "all":
        return list(range(len(segmentation.objects)))
    if how == "nearest":
        if near is None:
            raise InputError("segmentation.object 'nearest' needs segmentation.object_point",
                             field="segmentation.object_point",
                             code="missing")
        distance = [np.linalg.norm(points[o] - near, axis=1).min() for o in segmentation.objects]
        return [int(np.argmin(distance))]
    raise InputError(f"object must be largest, nearest or all; got {how!r}", field="object",
                     code="unknown_value")
