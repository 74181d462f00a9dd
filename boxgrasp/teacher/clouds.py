"""Point clouds of meshes as a camera sees them: the fixtures of the tests and benchmarks, and
the raw material of the teacher's scenes.

Meshes come from ``pybullet_data`` (duck, mug, teddy, bunny, and the 1000 ``random_urdfs``
objects); they are loaded with trimesh at their URDF's size and turned so that their up
axis is +z. :func:`surface_points` samples a mesh's surface by area; :func:`single_view` keeps the
samples a pinhole camera sees (a z-buffer over a fine pixel grid), like one depth image would.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np

#: The named meshes: the pybullet_data URDF whose visual mesh and mesh scale (its size in
#: metres, as ``loadURDF`` gives it) the name stands for, or for the bunny, which has no URDF
#: there, its mesh and a scale; and the rotation (x-axis degrees) that turns the mesh z-up.
CATALOGUE: dict[str, tuple[str, float | None, float]] = {
    "duck": ("duck_vhacd.urdf", None, 90.0),  # an 8 cm toy duck; the mesh's up axis is +y
    # The same mesh at the size of the papers' example, a 14 cm duck of 86,000 points: the
    # fixture of the method's tests, speed benchmarks and shipped sample, never an object of
    # a grasp figure (no scene list names it; the teacher and the client grasp ``duck``).
    "paper_duck": ("duck.obj", 0.085, 90.0),
    "mug": ("objects/mug.urdf", None, 0.0),
    "teddy": ("teddy_vhacd.urdf", None, 90.0),  # teddy_large.urdf is the same mesh at 3 m
    "bunny": ("bunny.obj", 0.08, 90.0),  # a 16 cm bunny
}


def data_path() -> str:
    import pybullet_data

    return pybullet_data.getDataPath()


@cache
def catalogue_mesh(name: str) -> tuple[str, float, float]:
    """``(mesh file relative to pybullet_data, scale to metres, tilt)`` of a catalogue name
    (:data:`CATALOGUE`; a URDF's first visual mesh at its own scale), or of a mesh path
    (scale 1, no tilt)."""
    import xml.etree.ElementTree as ET

    file, scale, tilt = CATALOGUE.get(name, (name, 1.0, 0.0))
    if scale is None:
        mesh = ET.parse(os.path.join(data_path(), file)).find(".//visual/geometry/mesh")
        scales = {float(v) for v in mesh.get("scale", "1 1 1").split()}
        if len(scales) != 1:
            raise ValueError(f"{file}: a mesh scale that is not the same on every axis")
        file, scale = os.path.join(os.path.dirname(file), mesh.get("filename")), scales.pop()
    return file, scale, tilt


@lru_cache(maxsize=32)
def load_mesh(name: str):
    """A catalogue mesh (``duck``, ``mug``, ``teddy``, ``bunny``) or a path relative to
    pybullet_data, as a trimesh in metres, z up, resting on z = 0 and centred in x and y."""
    import trimesh

    file, scale, tilt = catalogue_mesh(name)
    mesh = trimesh.load(os.path.join(data_path(), file), force="mesh", process=False)
    mesh.apply_scale(scale)
    if tilt:
        mesh.apply_transform(trimesh.transformations.rotation_matrix(np.radians(tilt), [1, 0, 0]))
    low, high = mesh.bounds
    mesh.apply_translation([-(low[0] + high[0]) / 2, -(low[1] + high[1]) / 2, -low[2]])
    return mesh


def surface_points(mesh, count: int, seed: int = 0) -> np.ndarray:
    """``(count, 3)`` points on the mesh surface, uniform by area."""
    rng = np.random.default_rng(seed)
    triangles = mesh.triangles  # (F, 3, 3)
    area = mesh.area_faces
    face = rng.choice(len(area), size=count, p=area / area.sum())
    u, v = rng.random((2, count))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    a, b, c = triangles[face, 0], triangles[face, 1], triangles[face, 2]
    return a + u[:, None] * (b - a) + v[:, None] * (c - a)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera at ``position`` looking at ``target``; image y points down, the optical
    axis is +z of the camera frame. ``pixel`` is the angular size of a pixel (radians)."""

    position: np.ndarray
    target: np.ndarray
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    pixel: float = 0.0015

    @property
    def rotation(self) -> np.ndarray:
        """Columns: the camera's x (right), y (down), z (forward) in the world frame."""
        forward = np.asarray(self.target, float) - np.asarray(self.position, float)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, self.up)
        if np.linalg.norm(right) < 1e-9:
            right = np.cross(forward, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        return np.stack([right, down, forward], axis=1)


def single_view(points: np.ndarray, camera: Camera, tolerance: float = 0.002) -> np.ndarray:
    """Boolean mask ``(N,)`` of the surface ``points (N, 3)`` visible from ``camera``.

    Each point falls in a pixel; a point is visible when it is within ``tolerance`` (m) of the
    nearest point in its pixel (a z-buffer).
    """
    local = (points - np.asarray(camera.position, float)) @ camera.rotation
    depth = local[:, 2]
    front = depth > 1e-6
    u = np.floor(local[:, 0] / np.where(front, depth, 1) / camera.pixel).astype(np.int64)
    v = np.floor(local[:, 1] / np.where(front, depth, 1) / camera.pixel).astype(np.int64)
    u -= u.min()
    v -= v.min()
    pixel = u * (v.max() + 1) + v
    nearest = np.full(pixel.max() + 1, np.inf)
    np.minimum.at(nearest, pixel[front], depth[front])
    return front & (depth <= nearest[pixel] + tolerance)


def view_cloud(
    name: str,
    count: int = 86_000,
    *,
    camera_position=(0.35, -0.25, 0.35),
    noise: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """About ``count`` points of mesh ``name`` as seen from ``camera_position`` (looking at the
    object's centre), with optional Gaussian depth noise of sigma ``noise`` (m)."""
    mesh = load_mesh(name)
    target = mesh.bounds.mean(axis=0)
    camera = Camera(np.asarray(camera_position, float), target)
    # Sample densely enough that the visible part holds about `count` points.
    samples = surface_points(mesh, 4 * count, seed)
    visible = samples[single_view(samples, camera)]
    rng = np.random.default_rng(seed + 1)
    if len(visible) > count:
        visible = visible[rng.choice(len(visible), count, replace=False)]
    if noise:
        ray = visible - camera.position
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        visible = visible + ray * rng.normal(scale=noise, size=(len(visible), 1))
    return visible
