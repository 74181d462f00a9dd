"""Synthetic objects with known part structure, as point clouds, for the decomposition tests.

An object is a union of primitives (boxes, cylinders, ellipsoids). Its cloud is the surface of the
union: each primitive's surface is sampled by area and the samples inside another primitive are
removed. Every shape also returns its parts' bounding boxes, the ground truth the tests compare to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from boxgrasp import Box


@dataclass(frozen=True)
class Cuboid:
    box: Box

    def area(self) -> float:
        a, b, c = self.box.extents
        return 2 * (a * b + b * c + a * c)

    def sample(self, n: int, rng) -> np.ndarray:
        ext = self.box.extents
        areas = np.array([ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[1]])
        axis = rng.choice(3, size=n, p=areas / areas.sum())
        local = rng.uniform(-0.5, 0.5, (n, 3))
        local[np.arange(n), axis] = rng.choice([-0.5, 0.5], size=n)
        return self.box.to_world(local * ext)

    def inside(self, points: np.ndarray) -> np.ndarray:
        return (np.abs(self.box.to_local(points)) < self.box.half_extents - 1e-9).all(axis=1)

    def bounds(self) -> Box:
        return self.box


@dataclass(frozen=True)
class Cylinder:
    """Axis along the frame's z; ``height`` full length."""

    center: np.ndarray
    rotation: np.ndarray
    radius: float
    height: float

    def area(self) -> float:
        return 2 * np.pi * self.radius * self.height + 2 * np.pi * self.radius**2

    def sample(self, n: int, rng) -> np.ndarray:
        side = 2 * np.pi * self.radius * self.height
        caps = 2 * np.pi * self.radius**2
        on_side = rng.random(n) < side / (side + caps)
        angle = rng.uniform(0, 2 * np.pi, n)
        radius = np.where(on_side, self.radius, self.radius * np.sqrt(rng.random(n)))
        z = np.where(
            on_side,
            rng.uniform(-0.5, 0.5, n) * self.height,
            rng.choice([-0.5, 0.5], n) * self.height,
        )
        local = np.stack([radius * np.cos(angle), radius * np.sin(angle), z], axis=1)
        return local @ self.rotation.T + self.center

    def inside(self, points: np.ndarray) -> np.ndarray:
        local = (points - self.center) @ self.rotation
        return (np.hypot(local[:, 0], local[:, 1]) < self.radius - 1e-9) & (
            np.abs(local[:, 2]) < self.height / 2 - 1e-9
        )

    def bounds(self) -> Box:
        d = 2 * self.radius
        return Box(self.center, self.rotation, [d, d, self.height])


@dataclass(frozen=True)
class Ellipsoid:
    center: np.ndarray
    rotation: np.ndarray
    radii: np.ndarray

    def area(self) -> float:
        a, b, c = self.radii  # Knud Thomsen's approximation
        p = 1.6075
        return 4 * np.pi * (((a * b) ** p + (a * c) ** p + (b * c) ** p) / 3) ** (1 / p)

    def sample(self, n: int, rng) -> np.ndarray:
        # Rejection sampling for a uniform density on the surface.
        out = []
        radii = np.asarray(self.radii)
        while sum(len(o) for o in out) < n:
            u = rng.normal(size=(2 * n, 3))
            u /= np.linalg.norm(u, axis=1, keepdims=True)
            scale = np.linalg.norm(u / radii * radii.prod(), axis=1)
            keep = rng.random(2 * n) < scale / scale.max()
            out.append(u[keep] * radii)
        local = np.concatenate(out)[:n]
        return local @ self.rotation.T + self.center

    def inside(self, points: np.ndarray) -> np.ndarray:
        local = (points - self.center) @ self.rotation / self.radii
        return (local**2).sum(axis=1) < 1 - 1e-9

    def bounds(self) -> Box:
        return Box(self.center, self.rotation, 2 * np.asarray(self.radii))


def cuboid(center, extents, rotation=None) -> Cuboid:
    return Cuboid(Box(center, np.eye(3) if rotation is None else rotation, extents))


def union_surface(parts, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """``n``-ish points on the surface of the union of ``parts`` (area-weighted), and the index
    of the part each point lies on."""
    areas = np.array([p.area() for p in parts])
    counts = np.maximum(1, np.round(n * areas / areas.sum()).astype(int))
    clouds, labels = [], []
    for i, (part, count) in enumerate(zip(parts, counts, strict=True)):
        cloud = part.sample(int(count), rng)
        for j, other in enumerate(parts):
            if j != i:
                cloud = cloud[~other.inside(cloud)]
        clouds.append(cloud)
        labels.append(np.full(len(cloud), i))
    return np.concatenate(clouds), np.concatenate(labels)


def shape(name: str):
    """The primitives of a named test object (metres, z up, resting on z = 0)."""
    eye = np.eye(3)
    if name == "box":
        return [cuboid([0, 0, 0.03], [0.12, 0.07, 0.06])]
    if name == "L":
        return [
            cuboid([0.0, 0, 0.02], [0.20, 0.05, 0.04]),
            cuboid([-0.08, 0, 0.10], [0.04, 0.05, 0.12]),
        ]
    if name == "T":
        return [
            cuboid([0, 0, 0.16], [0.22, 0.05, 0.04]),
            cuboid([0, 0, 0.07], [0.04, 0.05, 0.14]),
        ]
    if name == "table":
        legs = [
            cuboid([sx * 0.18, sy * 0.13, 0.14], [0.03, 0.03, 0.28])
            for sx in (-1, 1)
            for sy in (-1, 1)
        ]
        return [cuboid([0, 0, 0.29], [0.40, 0.30, 0.02]), *legs]
    if name == "mug":
        return [
            Cylinder(np.array([0, 0, 0.05]), eye, 0.04, 0.10),
            cuboid([0.055, 0, 0.085], [0.03, 0.012, 0.012]),
            cuboid([0.055, 0, 0.015], [0.03, 0.012, 0.012]),
            cuboid([0.064, 0, 0.05], [0.012, 0.012, 0.082]),
        ]
    if name == "duck":  # a body, and a head on a short neck
        return [
            Ellipsoid(np.array([0, 0, 0.035]), eye, np.array([0.07, 0.045, 0.035])),
            Ellipsoid(np.array([0.045, 0, 0.1]), eye, np.array([0.03, 0.025, 0.027])),
            Cylinder(np.array([0.045, 0, 0.068]), eye, 0.014, 0.03),
        ]
    raise KeyError(name)


def ground_truth(name: str) -> list[Box]:
    """The boxes a good decomposition of ``name`` should find, one per intended part."""
    parts = shape(name)
    if name == "mug":  # the handle's three bars are one part
        rest, _ = union_surface(parts[1:], 2000, np.random.default_rng(0))
        return [parts[0].bounds(), Box.enclosing(rest, np.eye(3))]
    return [p.bounds() for p in parts]


def part_labels(name: str, labels: np.ndarray) -> np.ndarray:
    """Primitive labels → intended-part labels (the mug's handle bars are one part)."""
    if name == "mug":  # the handle's three bars are one part
        return np.minimum(labels, 1)
    return labels


def cloud(
    name: str,
    n: int = 6000,
    *,
    seed: int = 0,
    noise: float = 0.0,
    outliers: int = 0,
    rotation: np.ndarray | None = None,
    labels: bool = False,
):
    """The surface cloud of a named object: ``noise`` is the Gaussian sigma (m); ``outliers``
    adds a tight cluster of that many points 0.3 m away from the object, at the end of the
    array. With ``labels``, also the intended part of each point (-1 for the outliers)."""
    rng = np.random.default_rng(seed)
    points, label = union_surface(shape(name), n, rng)
    label = part_labels(name, label)
    if noise:
        points = points + rng.normal(scale=noise, size=points.shape)
    if outliers:
        far = points.mean(axis=0) + np.array([0.3, 0.2, 0.1])
        points = np.concatenate([points, far + rng.normal(scale=0.004, size=(outliers, 3))])
        label = np.concatenate([label, np.full(outliers, -1)])
    if rotation is not None:
        points = points @ rotation.T
    return (points, label) if labels else points


def random_rotation(rng) -> np.ndarray:
    return Rotation.random(random_state=rng).as_matrix()


def box_iou(a: Box, b: Box, samples: int = 20000, seed: int = 0) -> float:
    """Monte-Carlo intersection over union of two oriented boxes."""
    rng = np.random.default_rng(seed)
    in_a = a.to_world(rng.uniform(-0.5, 0.5, (samples, 3)) * a.extents)
    in_b = b.to_world(rng.uniform(-0.5, 0.5, (samples, 3)) * b.extents)
    inter = 0.5 * (a.volume * b.contains(in_a).mean() + b.volume * a.contains(in_b).mean())
    return float(inter / (a.volume + b.volume - inter))
