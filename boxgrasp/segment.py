"""Scene segmentation: remove the support plane, crop to a workspace, split the rest into
objects, choose the one to plan for (step 1 of the method, after the points).

* The support plane: RANSAC over plane hypotheses from random point triples, all scored at once
  on a sample of the points; with ``up`` given, only planes within ``max_tilt_deg`` of
  horizontal count, and only points above the plane are kept. The winner is refined by least
  squares on its inliers.
* Objects: Euclidean clustering — the points are merged into cells of the clustering tolerance,
  cells closer than the tolerance are linked (scipy's cKDTree), and the connected components
  (scipy.sparse.csgraph) are the objects; clusters under ``min_cluster`` points are dropped.
* The object: the largest, the one nearest to a point (or to a pixel's ray), or all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from boxgrasp.errors import InputError


@dataclass(frozen=True)
class Plane:
    """``normal · x = offset``; ``normal (3,)`` unit, towards the side the objects are on;
    ``inliers``: how many of the RANSAC scoring sample lie on it."""

    normal: np.ndarray
    offset: float
    inliers: int

    def height(self, points: np.ndarray) -> np.ndarray:
        return points @ self.normal - self.offset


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

    def report(self) -> dict:
        return {
            "plane_points": self.plane_points, "below_plane": self.below_plane,
            "outside_workspace": self.outside_workspace, "objects": len(self.objects),
            "object_points": [len(o) for o in self.objects],
            "small_clusters": self.small_clusters,
            "small_cluster_points": self.small_cluster_points,
        }


def fit_plane(points: np.ndarray, *, up: np.ndarray | None = None, threshold: float = 0.004,
              iterations: int = 256, max_tilt_deg: float = 20.0, sample: int = 4000,
              seed: int = 0) -> Plane | None:
    """The dominant plane of ``points (N, 3)`` by RANSAC (vectorised over hypotheses);
    None when there are too few points."""
    if len(points) < 3:
        return None
    rng = np.random.default_rng(seed)
    scoring = points[rng.choice(len(points), min(sample, len(points)), replace=False)]
    triples = points[rng.integers(0, len(points), (iterations, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-12
    normals = normals[ok] / length[ok, None]
    anchors = triples[ok, 0]
    if up is not None:
        up = np.asarray(up, float) / np.linalg.norm(up)
        normals *= np.sign(normals @ up)[:, None]
        level = normals @ up >= np.cos(np.radians(max_tilt_deg))
        normals, anchors = normals[level], anchors[level]
    if not len(normals):
        return None
    offsets = np.einsum("ij,ij->i", normals, anchors)
    distance = np.abs(scoring @ normals.T - offsets)  # (sample, hypotheses)
    best = int(np.argmax((distance < threshold).sum(axis=0)))
    normal, offset = normals[best], offsets[best]
    # Least-squares refinement on the inliers of the sample (the normal of their scatter).
    inliers = scoring[distance[:, best] < threshold]
    if len(inliers) >= 3:
        center = inliers.mean(axis=0)
        centred = inliers - center
        _, vectors = np.linalg.eigh(centred.T @ centred)
        refined = vectors[:, 0] * (np.sign(vectors[:, 0] @ normal) or 1.0)
        normal, offset = refined, float(refined @ center)
    return Plane(normal, float(offset), len(inliers))


def cluster(points: np.ndarray, tolerance: float = 0.01) -> np.ndarray:
    """Euclidean-cluster labels ``(N,)``: points chained by gaps under ``tolerance`` (m) share
    a label. Works on cells of ``tolerance / 2`` so the cost follows the occupied volume."""
    if not len(points):
        return np.zeros(0, dtype=np.int64)
    cell = tolerance / 2
    grid = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    size = grid.max(axis=0) + 1
    keys = (grid[:, 0] * size[1] + grid[:, 1]) * size[2] + grid[:, 2]  # one int per cell
    cells, inverse = np.unique(keys, return_inverse=True)
    centers = np.zeros((len(cells), 3))
    for axis in range(3):
        centers[:, axis] = np.bincount(inverse, weights=points[:, axis], minlength=len(cells))
    centers /= np.bincount(inverse, minlength=len(cells))[:, None]
    # Cells whose centres lie within tolerance + a cell diagonal can hold points < tolerance apart.
    pairs = cKDTree(centers).query_pairs(tolerance + cell * np.sqrt(3), output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                       shape=(len(cells), len(cells)))
    _, labels = connected_components(graph, directed=False)
    return labels[inverse]


def segment(points: np.ndarray, *, up=None, plane_threshold: float | np.ndarray = 0.004,
            remove_plane: bool = True, workspace: tuple | None = None,
            tolerance: float = 0.01, min_cluster: int = 200, seed: int = 0) -> Segmentation:
    """Split a scene cloud into objects. ``plane_threshold`` (m) may be one value or one per
    point (stereo noise grows with the square of the depth); ``workspace`` is
    ``(lower (3,), upper (3,))`` in the points' frame. Raises :class:`InputError` when no
    object is left."""
    keep = np.ones(len(points), dtype=bool)
    plane, plane_points, below = None, 0, 0
    threshold = np.broadcast_to(np.asarray(plane_threshold, float), (len(points),))
    if remove_plane:
        plane = fit_plane(points, up=up, threshold=float(np.median(plane_threshold)), seed=seed)
        if plane is not None:
            height = plane.height(points)
            on = np.abs(height) < threshold
            plane_points = int(on.sum())
            under = (height <= -threshold) if up is not None else np.zeros_like(on)
            below = int(under.sum())
            keep &= ~on & ~under
    outside = 0
    if workspace is not None:
        lower, upper = (np.asarray(b, float) for b in workspace)
        inside = ((points >= lower) & (points <= upper)).all(axis=1)
        outside = int((keep & ~inside).sum())
        keep &= inside
    index = np.flatnonzero(keep)
    labels = cluster(points[index], tolerance)
    sizes = np.bincount(labels) if len(labels) else np.zeros(0, dtype=np.int64)
    big = np.flatnonzero(sizes >= min_cluster)
    big = big[np.argsort(-sizes[big], kind="stable")]
    objects = [index[labels == b] for b in big]
    small = np.setdiff1d(np.arange(len(sizes)), big)
    if not objects:
        raise InputError(
            f"no object left after segmentation: {plane_points} plane points, {below} below "
            f"the plane, {outside} outside the workspace, {len(small)} clusters under "
            f"min_cluster {min_cluster} points", field="points", code="nothing_left")
    return Segmentation(objects, plane, plane_points, below, outside, int(len(small)),
                        int(sizes[small].sum()))


def choose(segmentation: Segmentation, points: np.ndarray, how: str = "largest",
           near: np.ndarray | None = None) -> list[int]:
    """Which objects to plan for: ``largest`` (default), ``nearest`` (to the point ``near``),
    or ``all`` — indices into ``segmentation.objects``."""
    if how == "largest":
        return [0]
    if how == "all":
        return list(range(len(segmentation.objects)))
    if how == "nearest":
        if near is None:
            raise InputError("object selection 'nearest' needs a point", field="object.point",
                             code="missing")
        distance = [np.linalg.norm(points[o] - near, axis=1).min() for o in segmentation.objects]
        return [int(np.argmin(distance))]
    raise InputError(f"object must be largest, nearest or all; got {how!r}", field="object",
                     code="unknown_value")
