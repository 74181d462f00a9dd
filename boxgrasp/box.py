"""The oriented box and its faces: the value types of the shape approximation.

A :class:`Box` is ``center (3,)``, ``rotation (3, 3)`` whose columns are the box axes
(right-handed) and ``extents (3,)`` full side lengths, all in metres in the frame of the input
points. Faces are named by axis and sign: ``+x``, ``-x``, ``+y``, ``-y``, ``+z``, ``-z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from boxgrasp.errors import InputError
from boxgrasp.points import minus, plus, row_all

#: The smallest side length (m) a fitted box gets. Coplanar or collinear points would give a zero
#: extent; the box is padded symmetrically to this thickness instead, so volumes, normals and
#: ratios stay finite. 1 mm is thinner than any finger can resolve.
MIN_EXTENT = 1e-3

FACE_NAMES = ("+x", "-x", "+y", "-y", "+z", "-z")

#: Relative tolerance of :meth:`Box.contains` (of each half extent).
CONTAINS_TOLERANCE = 1e-9


def plane_basis(normal: np.ndarray) -> np.ndarray:
    """Two unit vectors ``(3, 2)`` (columns) spanning the plane square to the unit ``normal``
    (3,), right-handed with it: ``points @ plane_basis(normal)`` are their coordinates seen
    along it (a table's plane, a height map along ``up``)."""
    a = [float(v) for v in normal]
    b = [0.0, 0.0, 0.0]
    b[int(np.argmin(np.abs(normal)))] = 1.0
    first = np.array(_cross(a, b))  # np.cross's arithmetic, without its tens of µs a call
    first /= np.linalg.norm(first)
    second = _cross(a, first.tolist())
    return np.array([[first[0], second[0]], [first[1], second[1]], [first[2], second[2]]])


def _cross(a: list[float], b: list[float]) -> list[float]:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _face_axes() -> tuple[np.ndarray, ...]:
    """For each face in :data:`FACE_NAMES` order: its axis, its sign, and the axes its two
    sides run along (``edges[0] x edges[1]`` = the outward normal)."""
    axis = np.repeat(np.arange(3), 2)
    sign = np.tile([1, -1], 3)
    first, second = (axis + 1) % 3, (axis + 2) % 3
    flip = sign < 0
    first[flip], second[flip] = second[flip], first[flip].copy()
    return axis, sign, first, second


_FACE_AXES = _face_axes()
#: Each face's axis ``(6,)`` (the box axis along its normal) and its two sides' axes
#: ``(6, 2)``; its name, axis and sign as Python values.
FACE_AXIS = _FACE_AXES[0]
FACE_SIDES = np.stack(_FACE_AXES[2:], axis=1)
_FACE_KEYS = tuple(zip(FACE_NAMES, FACE_AXIS.tolist(), _FACE_AXES[1].tolist(), strict=True))


def _frozen(array) -> np.ndarray:
    out = np.array(array, dtype=np.float64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class Face:
    """One face of a box.

    ``normal`` points out of the box; ``edges`` are the unit directions ``(2, 3)`` of the face's
    two sides, ordered so that ``edges[0] x edges[1] == normal``; ``lengths (2,)`` are those
    sides' lengths; ``depth`` is the box's extent along the normal.
    """

    name: str
    axis: int
    sign: int
    center: np.ndarray
    normal: np.ndarray
    edges: np.ndarray
    lengths: np.ndarray
    depth: float

    @property
    def area(self) -> float:
        return float(self.lengths[0] * self.lengths[1])


def face_arrays(center: np.ndarray, rotation: np.ndarray, extents: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The six faces (:data:`FACE_NAMES` order) of a box, or of many at once (leading
    dimensions on every argument): centres and outward normals ``(..., 6, 3)``, the unit
    directions of their two sides ``(..., 6, 2, 3)`` and those sides' lengths ``(..., 6, 2)``,
    as :attr:`Box.faces` holds them."""
    axis, sign = _FACE_AXES[:2]
    axes = np.swapaxes(rotation, -1, -2)  # the box axes as rows
    normals = sign[:, None] * axes[..., axis, :]
    centers = center[..., None, :] + normals * (extents / 2)[..., axis][..., None]
    return centers, normals, axes[..., FACE_SIDES, :], extents[..., FACE_SIDES]


@dataclass(frozen=True, eq=False)
class Box:
    """An oriented box. Immutable; arrays are read-only copies."""

    center: np.ndarray
    rotation: np.ndarray
    extents: np.ndarray

    def __post_init__(self) -> None:
        center = _frozen(self.center)
        rotation = _frozen(self.rotation)
        extents = _frozen(self.extents)
        if center.shape != (3,) or rotation.shape != (3, 3) or extents.shape != (3,):
            raise InputError(
                "box needs center (3,), rotation (3, 3), extents (3,); got "
                f"{center.shape}, {rotation.shape}, {extents.shape}",
                field="box",
                code="bad_shape",
            )
        # The checks on Python floats: a box is made tens of times per plan, and numpy's calls
        # on nine numbers cost more than the arithmetic (28 against 8 µs a box).
        c, e, r = center.tolist(), extents.tolist(), rotation.tolist()
        if not all(map(math.isfinite, c + r[0] + r[1] + r[2])):
            raise InputError("box center and rotation must be finite", field="box")
        if not (all(map(math.isfinite, e)) and min(e) > 0):
            raise InputError(f"box extents must be finite and > 0, got {extents}", field="box")
        (a, b, c_), (d, e_, f), (g, h, i) = r
        gram = (a * a + d * d + g * g - 1, b * b + e_ * e_ + h * h - 1,
                c_ * c_ + f * f + i * i - 1, a * b + d * e_ + g * h, a * c_ + d * f + g * i,
                b * c_ + e_ * f + h * i)  # the columns' dot products, less the identity's
        if max(map(abs, gram)) > 1e-6:
            raise InputError("box rotation must be orthonormal", field="box")
        if a * (e_ * i - f * h) - b * (d * i - f * g) + c_ * (d * h - e_ * g) < 0:
            raise InputError("box rotation must be right-handed (det = +1)", field="box")
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "extents", extents)

    @classmethod
    def enclosing(cls, points: np.ndarray, rotation: np.ndarray) -> Box:
        """The tightest box with the axes ``rotation (3, 3)`` that encloses ``points (N, 3)``.

        Sides thinner than :data:`MIN_EXTENT` are padded symmetrically to it.
        """
        return cls.enclosing_columns(np.ascontiguousarray(np.asarray(points).T), rotation)

    @classmethod
    def enclosing_columns(cls, columns: np.ndarray, rotation: np.ndarray) -> Box:
        """:meth:`enclosing` for points given as a ``(3, N)`` array (rows reduce fastest)."""
        local = rotation.T @ columns
        return cls.from_local_bounds(local.min(axis=1), local.max(axis=1), rotation)

    @classmethod
    def from_local_bounds(cls, lower: np.ndarray, upper: np.ndarray, rotation: np.ndarray) -> Box:
        """The box spanning ``[lower, upper]`` (3,) in the frame ``rotation`` (origin at 0)."""
        extents = np.maximum(upper - lower, MIN_EXTENT)
        center = rotation @ ((lower + upper) / 2)
        return cls(center, rotation, extents)

    @cached_property
    def volume(self) -> float:
        a, b, c = self.extents.tolist()  # np.prod's product, left to right, without its call
        return a * b * c

    @cached_property
    def half_extents(self) -> np.ndarray:
        half = self.extents / 2
        half.flags.writeable = False
        return half

    @cached_property
    def corners(self) -> np.ndarray:
        """The 8 corners ``(8, 3)``; corner ``i`` has sign ``-`` or ``+`` on axis ``k`` by bit k."""
        bits = (np.arange(8)[:, None] >> np.arange(3)) & 1
        return self.to_world((bits * 2 - 1) * self.half_extents)

    @cached_property
    def faces(self) -> tuple[Face, ...]:
        """The six faces, in the order of :data:`FACE_NAMES`."""
        centers, normals, edges, lengths = face_arrays(self.center, self.rotation, self.extents)
        for array in (normals, centers, edges, lengths):
            array.flags.writeable = False  # each face's arrays are read-only views of these
        depth = self.extents[FACE_AXIS].tolist()
        # A box's faces are made for most boxes of a plan: the frozen dataclass's fields are
        # set at once (its __init__ sets each through object.__setattr__, 2.5 against 1.2 µs).
        faces = []
        for f, (name, k, side) in enumerate(_FACE_KEYS):
            face = object.__new__(Face)
            face.__dict__.update(name=name, axis=k, sign=side, center=centers[f],
                                 normal=normals[f], edges=edges[f], lengths=lengths[f],
                                 depth=depth[f])
            faces.append(face)
        return tuple(faces)

    def face(self, name: str) -> Face:
        try:
            return self.faces[FACE_NAMES.index(name)]
        except ValueError:
            raise InputError(
                f"face must be one of {', '.join(FACE_NAMES)}; got {name!r}", field="face"
            ) from None

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """Points ``(N, 3)`` in the input frame → ``(N, 3)`` in the box frame (origin at centre)."""
        return minus(np.asarray(points, dtype=np.float64), self.center) @ self.rotation

    def to_world(self, local: np.ndarray) -> np.ndarray:
        """Points ``(N, 3)`` in the box frame → ``(N, 3)`` in the input frame."""
        return plus(np.asarray(local, dtype=np.float64) @ self.rotation.T, self.center)

    def contains(self, points: np.ndarray, tolerance: float = CONTAINS_TOLERANCE) -> np.ndarray:
        """Boolean ``(N,)``: which points lie inside, within ``tolerance`` of each half extent."""
        limit = self.half_extents * (1 + tolerance)
        return (np.abs(self.to_local(points)) <= limit).all(axis=1)

    def to_dict(self) -> dict[str, list]:
        return {
            "center": self.center.tolist(),
            "rotation": self.rotation.tolist(),
            "extents": self.extents.tolist(),
        }

    def __repr__(self) -> str:
        c = np.array2string(self.center, precision=4)
        e = np.array2string(self.extents, precision=4)
        return f"Box(center={c}, extents={e}, volume={self.volume:.3g})"


def inside_boxes(points: np.ndarray, boxes: list[Box], grow: float) -> np.ndarray:
    """Boolean ``(P, K)``: which points lie inside which box grown by ``grow`` (m). One matrix
    product for all boxes."""
    rotations = np.concatenate([b.rotation for b in boxes], axis=1)  # (3, 3K)
    offsets = np.concatenate([b.center @ b.rotation for b in boxes])  # (3K,)
    local = (points @ rotations - offsets).reshape(len(points), len(boxes), 3)
    limits = np.array([b.half_extents for b in boxes]) + grow
    return row_all(np.abs(local) <= limits)


def scene_boxes(items) -> list[Box]:
    """The :class:`Box` of each of a request's ``scene_boxes`` (anything with ``center``,
    ``rotation`` and ``extents``)."""
    return [Box(b.center, np.asarray(b.rotation, float), b.extents) for b in items]
