"""Grasp hypotheses from box faces (Huebner & Kragic, IROS 2008, Section III).

Every face of every box gives four hypotheses: approach along the inward face normal, closing
direction along one of the face's edges (0°, 90°, 180°, 270°). The fingers then touch the two
faces perpendicular to the closing direction, and the hand must open as wide as the box is along
it. All hypotheses of a set of boxes are built at once, as parallel arrays.

Hand frame (``../shared/DESIGN.md``): z = approach (palm towards the object), y = closing,
x = y × z; the position is the tool centre point (TCP) between the fingertips.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from boxgrasp.box import FACE_NAMES, Box
from boxgrasp.mvbb import cross
from boxgrasp.points import row_norm

ORIENTATIONS_DEG = (0, 90, 180, 270)
#: The backup (power) pre-shape approaches until the palm touches the face, then retreats this
#: far before closing (m).
BACKUP_RETREAT = 0.01


@dataclass(frozen=True, eq=False)
class Hypotheses:
    """``H = 24 · boxes`` hypotheses; hypothesis ``h`` is box ``h // 24``, face ``(h // 4) % 6``
    (in :data:`~boxgrasp.box.FACE_NAMES` order), orientation ``h % 4``.

    Arrays: ``box, face, orientation, closing_axis (H,)`` int; ``contact (H, 2)`` int, the faces
    the fingers touch; ``approach, closing, target, position, standoff (H, 3)`` (target: the face
    centre; position: the TCP at the grasp; standoff: the TCP of the pre-grasp pose);
    ``rotation (H, 3, 3)`` the hand frame; ``width`` (what the fingers close on: the box's
    extent along the closing direction), ``opening`` (how far the hand opens for it: the width
    and a clearance each side, at most the hand's opening), ``depth`` (box extent along the
    approach), ``preshape`` (str) and ``unseen`` (the opening added where a finger's contact
    face is turned away from the camera: where the box's far side is a guess) ``(H,)``.

    :func:`join` puts sets one after the other (both pre-shapes of the same boxes: the second
    set's hypothesis ``h`` is ``24 · boxes + h`` of the first's layout).
    """

    box: np.ndarray
    face: np.ndarray
    orientation: np.ndarray
    closing_axis: np.ndarray
    contact: np.ndarray
    approach: np.ndarray
    closing: np.ndarray
    target: np.ndarray
    position: np.ndarray
    standoff: np.ndarray
    rotation: np.ndarray
    width: np.ndarray
    opening: np.ndarray
    depth: np.ndarray
    preshape: np.ndarray
    unseen: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.box)

    @property
    def orientation_deg(self) -> np.ndarray:
        return self.orientation * 90

    def take(self, which: np.ndarray, **replace: np.ndarray) -> Hypotheses:
        """Hypotheses ``which`` (indices, repeats allowed) as a set of their own (copies),
        with the arrays named in ``replace`` given instead."""
        return Hypotheses(**{name: replace[name] if name in replace else
                             None if getattr(self, name) is None else getattr(self, name)[which]
                             for name in Hypotheses.__dataclass_fields__})

    def face_name(self, h: int) -> str:
        return FACE_NAMES[int(self.face[h])]

    def quaternions(self, which: np.ndarray) -> np.ndarray:
        """Hand orientations ``(len(which), 4)`` of hypotheses ``which``, as ``[x, y, z, w]``."""
        # The hand frames are orthonormal by construction (closing, closing x approach,
        # approach): scipy need not find the nearest rotation first (10x the cost).
        return Rotation.from_matrix(self.rotation[which], assume_valid=True).as_quat().reshape(
            -1, 4)


def generate(
    boxes: Sequence[Box],
    *,
    finger_length: float,
    preshape: str | Sequence[str] = "backup",
    standoff: float = 0.1,
    max_opening: float = np.inf,
    clearance: float = 0.0,
    viewpoint=None,
    unseen: float = 0.0,
) -> Hypotheses:
    """All ``24 · len(boxes)`` hypotheses of ``boxes``, for a hand with fingers of
    ``finger_length`` (m) that opens ``max_opening`` at most, keeping ``clearance`` each side
    of what it closes on where it can, in the pre-shape ``backup`` or ``pincher``. Seen from
    ``viewpoint``, a grasp one of whose contact faces is turned away from it (more than 60°
    past square to the view: the camera saw the near side, the far one is where the box's fill
    ends) opens ``unseen`` more, for the depth one view underestimates. Several pre-shapes
    (a sequence): each one's hypotheses after the other's, as :func:`join` gives them, with the
    part that does not depend on the pre-shape worked out once.

    TCP depth below the face: ``pincher`` reaches the face's central depth (half the box's depth
    along the approach, at most the finger length); ``backup`` goes in until the palm would touch
    the face and retreats :data:`BACKUP_RETREAT` (at most the box's depth).
    """
    kinds = (preshape,) if isinstance(preshape, str) else tuple(preshape)
    for kind in kinds:
        if kind not in ("backup", "pincher"):
            raise ValueError(f"preshape must be backup or pincher, got {kind!r}")
    count = len(boxes)
    centers = np.array([b.center for b in boxes]).reshape(count, 3)
    rotations = np.array([b.rotation for b in boxes]).reshape(count, 3, 3)
    extents = np.array([b.extents for b in boxes]).reshape(count, 3)

    box, face, orientation = (a.ravel() for a in np.meshgrid(
        np.arange(count), np.arange(6), np.arange(4), indexing="ij"))
    axis = face // 2
    sign = np.where(face % 2 == 0, 1.0, -1.0)
    first, second = (axis + 1) % 3, (axis + 2) % 3
    # On a negative face the edges swap so that edges[0] x edges[1] = outward normal.
    first, second = np.where(sign > 0, first, second), np.where(sign > 0, second, first)
    closing_axis = np.where(orientation % 2 == 0, first, second)
    closing_sign = np.where(orientation < 2, 1.0, -1.0)

    frame = rotations[box]  # (H, 3, 3), columns = box axes
    rows = np.arange(len(box))
    normal = frame[rows, :, axis] * sign[:, None]
    approach = -normal
    closing = frame[rows, :, closing_axis] * closing_sign[:, None]
    half = extents[box] / 2
    depth = extents[box, axis]
    width = extents[box, closing_axis]
    target = centers[box] + normal * half[rows, axis][:, None]
    x = cross(closing, approach)
    hand = np.stack([x, closing, approach], axis=2)
    contact = np.stack([2 * closing_axis, 2 * closing_axis + 1], axis=1)
    margin = np.zeros(len(box))
    if viewpoint is not None and unseen > 0:
        # The contact faces' centres and outward normals are ±closing from the box centre.
        to_eye = np.asarray(viewpoint, float) - centers[box]
        to_eye /= np.maximum(row_norm(to_eye)[:, None], 1e-12)
        along = np.abs(np.einsum("ij,ij->i", closing, to_eye))
        margin = np.where(along > 0.5, unseen, 0.0)
    common = dict(
        box=box, face=face, orientation=orientation, closing_axis=closing_axis, contact=contact,
        approach=approach, closing=closing, target=target, rotation=hand, width=width,
        opening=np.minimum(width + 2 * clearance + margin, max_opening), depth=depth,
        unseen=margin)
    sets = []
    for kind in kinds:
        if kind == "pincher":
            reach = np.minimum(depth / 2, finger_length)
        else:
            reach = np.clip(finger_length - BACKUP_RETREAT, 0.0, depth)
        position = target + approach * reach[:, None]
        sets.append(Hypotheses(**common, position=position,
                               standoff=position - approach * standoff,
                               preshape=np.full(len(box), kind)))
    return join(sets)


def join(sets: Sequence[Hypotheses]) -> Hypotheses:
    """The hypotheses of ``sets`` one after the other, as one set."""
    if len(sets) == 1:
        return sets[0]
    return Hypotheses(**{name: np.concatenate([getattr(s, name) for s in sets])
                         for name in Hypotheses.__dataclass_fields__})
