"""Grasp quality from contacts, as GraspIt! defines it (Ferrari & Canny's measures).

Each contact is a point contact with Coulomb friction, its cone approximated by ``edges``
forces of unit normal component; each force and its torque about the object's centre of mass
(divided by the object's largest radius from it, so forces and torques compare) make a 6D
wrench. The grasp wrench space is the convex hull of all of them (scipy's Qhull with ``QJ``):

* ``eps`` — the distance from the origin to the nearest hull facet: the smallest wrench the
  grasp resists in every direction; ``<= 0`` when the origin is outside (no force closure);
* ``vol`` — the hull's volume.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError

FRICTION = 0.5
CONE_EDGES = 8


@dataclass(frozen=True)
class GraspQuality:
    eps: float
    vol: float

    @property
    def force_closure(self) -> bool:
        return self.eps > 0


def contact_wrenches(points: np.ndarray, normals: np.ndarray, center: np.ndarray,
                     radius: float, *, friction: float = FRICTION,
                     edges: int = CONE_EDGES) -> np.ndarray:
    """Wrenches ``(C · edges, 6)`` of contacts at ``points (C, 3)`` pushing along ``normals
    (C, 3)`` (into the object), torques about ``center`` divided by ``radius``."""
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    t1 = np.cross(normals, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    angles = 2 * np.pi * np.arange(edges) / edges
    forces = (normals[:, None] + friction * (np.cos(angles)[None, :, None] * t1[:, None]
                                             + np.sin(angles)[None, :, None] * t2[:, None]))
    arms = (points - center)[:, None]
    torques = np.cross(arms, forces) / radius
    return np.concatenate([forces, torques], axis=2).reshape(-1, 6)


def grasp_quality(points, normals, center, radius, *, friction: float = FRICTION,
                  edges: int = CONE_EDGES) -> GraspQuality:
    """eps and vol of a grasp's contacts; ``(0, 0)`` when they cannot span a 6D hull."""
    points, normals = np.atleast_2d(points), np.atleast_2d(normals)
    if len(points) == 0:
        return GraspQuality(0.0, 0.0)
    wrenches = contact_wrenches(points, normals, np.asarray(center, float), float(radius),
                                friction=friction, edges=edges)
    try:
        hull = ConvexHull(wrenches, qhull_options="QJ")
    except (QhullError, ValueError):
        return GraspQuality(0.0, 0.0)
    unit = np.linalg.norm(hull.equations[:, :6], axis=1)
    distance = -hull.equations[:, 6] / unit  # origin's distance inside each facet
    return GraspQuality(float(distance.min()), float(hull.volume))
