"""Heuristic selection of grasp hypotheses (Huebner & Kragic, IROS 2008, Section III-A to III-C,
and beyond the paper: the support plane, an approach cone and hand collisions).

Every filter is independent: it looks at all hypotheses and returns a :class:`Verdict` — which
ones it removes, a machine code for each, and a sentence with the numbers that decided it. The
pipeline (:func:`select`) then applies them in :data:`ORDER`; a removed hypothesis is blamed on
the first filter in that order that removes it, and the later ones are listed as ``also``.

The order is that of the paper's worked example (Section IV-C: "72 hypotheses → 24 after task →
12 after occlusion/blocking → 8 after visibility"): task, size, occlusion, blocking, visibility,
then ours; last the learned model's force-closure threshold (``quality``, in
:mod:`boxgrasp.plan`, which holds the model).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Iterator, MutableMapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from boxgrasp.box import FACE_NAMES, Box, face_arrays, inside_boxes, scene_boxes
from boxgrasp.compiled import compiled
from boxgrasp.errors import InputError
from boxgrasp.hypotheses import Hypotheses
from boxgrasp.points import (
    column_max,
    column_min,
    floor_cells,
    least_at,
    row_any,
    row_max,
    row_min,
    row_norm,
)
from boxgrasp.schema import CollisionFilter, Filters, Hand, PlanRequest

ORDER = ("task", "size", "occlusion", "blocking", "visibility", "support", "approach_cone",
         "collision", "quality")
#: Samples per side of the grid a face is tested for cover with (occlusion).
FACE_SAMPLES = 7


class Reasons(MutableMapping):
    """Each removed hypothesis's reason by its index, a sentence written when it is read: a
    filter gives one writer for many hypotheses (:meth:`Verdict.explain`). Most removed
    hypotheses are removed by an earlier filter too, and the plan says only the first one's
    reason; the others are never written."""

    def __init__(self) -> None:
        self._entries: dict[int, str | Callable[[int], str]] = {}

    def __getitem__(self, i: int) -> str:
        entry = self._entries[i]
        return entry if isinstance(entry, str) else entry(i)

    text = __getitem__  # hypothesis i's reason, as a bound method to call many times

    def __setitem__(self, i: int, reason: str) -> None:
        self._entries[i] = reason

    def __delitem__(self, i: int) -> None:
        del self._entries[i]

    def __iter__(self) -> Iterator[int]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def write(self, indices: list[int], writer: Callable[[int], str]) -> None:
        self._entries.update(dict.fromkeys(indices, writer))


class Listed:
    """An array's values as Python numbers, for the reasons written from it: converted once,
    when the first is read (numpy's scalars cost some 0.5 µs more each to index and format,
    and a plan reads hundreds of reasons)."""

    __slots__ = ("_array", "_values")

    def __init__(self, array: np.ndarray) -> None:
        self._array, self._values = array, None

    def __getitem__(self, i: int):
        if self._values is None:
            self._values = self._array.tolist()
        return self._values[i]


@dataclass
class Verdict:
    """What one filter says: ``removed (H,)`` bool, and for each removed hypothesis its code and
    reason."""

    removed: np.ndarray
    codes: dict[int, str] = field(default_factory=dict)
    reasons: Reasons = field(default_factory=Reasons)

    def explain(self, which: np.ndarray, code: str, writer: Callable[[int], str]) -> None:
        """Hypotheses ``which`` (indices or a bool mask) are removed for ``code``;
        ``writer(i)`` writes hypothesis ``i``'s reason when it is read."""
        indices = (np.flatnonzero(which) if which.dtype == bool else which).tolist()
        self.codes.update(dict.fromkeys(indices, code))
        self.reasons.write(indices, writer)


@dataclass
class Context:
    """Everything the filters look at besides the hypotheses. ``points``: the object's own
    points (observed and filled behind; None: the boxes stand for the object, as in the
    paper); ``parents``: for each box, the box it was cut from (an edge part,
    :func:`boxgrasp.plan.candidates`), -1 for the decomposition's parts and the whole."""

    boxes: list[Box]
    hand: Hand
    settings: Filters
    viewpoint: np.ndarray
    up: np.ndarray | None
    support_height: float | None
    obstacles: list[Box]  # other objects' boxes
    whole: int | None = None  # the index in `boxes` of the box around the whole object
    points: np.ndarray | None = None
    parents: np.ndarray | None = None
    _hand_parts: tuple | None = None
    #: What :func:`clear_hand` found: each hypothesis's grip (m of material between the
    #: fingers at its pose), whether the object's own points stop the hand short of one, and
    #: of those, whether they do before it can come in at all (in the hand at its stand-off,
    #: or on the way back to the stand-off it would be given).
    grip: np.ndarray | None = None
    stopped: np.ndarray | None = None
    blocked: np.ndarray | None = None
    _widen_args: tuple | None = None
    #: :func:`_nudged`'s answer for the hypotheses :meth:`would_widen` asked about (their
    #: rows, the answer): the selection made again with ``widen: always`` moves the same
    #: hands the same way, and takes it instead of trying them again.
    nudged: tuple | None = None

    @classmethod
    def of(cls, boxes: list[Box], request: PlanRequest, whole: int | None = None, *,
           points: np.ndarray | None = None, parents: np.ndarray | None = None) -> Context:
        """The context of a request's selection over ``boxes`` (``whole``: the index of the
        whole object's box): its viewpoint, ``up`` (unit), support height, hand, filter
        settings and other objects' boxes; the object's ``points`` are kept at most
        :data:`OBJECT_POINTS` of them (a grid of :data:`POINT_SPACING`)."""
        up = request.unit_up()
        obstacles = scene_boxes(request.scene_boxes)
        return cls(boxes, request.hand, request.filters, np.asarray(request.viewpoint, float),
                   up, request.filters.support.height, obstacles, whole,
                   None if points is None else thin_out(points), parents)

    def ignored(self) -> np.ndarray:
        """``(B, B + O)`` bool: which of ``boxes + obstacles`` a hypothesis on box ``b`` may
        touch — its own box; the whole-object box and the parts inside it (and the whole's
        edge parts, like the whole); an edge part and the box it was cut from, and the other
        edge parts of that box."""
        count = len(self.boxes)
        ignore = np.zeros((count, count + len(self.obstacles)), dtype=bool)
        ignore[np.arange(count), np.arange(count)] = True
        parents = np.full(count, -1) if self.parents is None else np.asarray(self.parents)
        like_whole = np.zeros(count, dtype=bool)
        if self.whole is not None:
            like_whole[self.whole] = True
            like_whole |= parents == self.whole
        ignore[like_whole, :count] = True
        ignore[:count, :count][:, like_whole] = True
        family = np.where(parents >= 0, parents, np.arange(count))  # an edge part's source
        ignore[:count, :count] |= family[:, None] == family[None, :]
        return ignore

    def would_widen(self) -> bool:
        """Whether a hand :func:`clear_hand` left stopped on the object short of a grip (with
        ``widen: fallback``) grips opened wider: at every step, which grips is not monotonic
        in the opening (a finger that clears a rim's slope at 2/5 can land on the next wall
        at 3/5)."""
        if self._widen_args is None:
            return False
        rows, stuck, planned, need, points, floor = self._widen_args
        self.nudged = (rows, _nudged(stuck, np.arange(len(stuck)), planned, need, points,
                                     floor, self))
        return bool(self.nudged[1][0].any())

    def short_of_a_grip(self, need: np.ndarray, shallow: np.ndarray) -> bool:
        """Whether a hand :func:`clear_hand` brought in got less than its grip ``need (H,)``
        but at least ``shallow (H,)``, or stopped on the object short of a grip (opened
        wider or moved, it may get that)."""
        if self.grip is None:
            return False
        with np.errstate(invalid="ignore"):  # NaN: not brought in
            between = (self.grip >= shallow - 1e-9) & (self.grip < need - 1e-9)
        return self._widen_args is not None or bool(between.any())

    def hand_parts(self, h: Hypotheses) -> tuple[np.ndarray, ...]:
        """The hand's palm and fingers at every hypothesis (see :func:`_finger_boxes`), once."""
        if self._hand_parts is None:
            self._hand_parts = _finger_boxes(h, self.hand,
                                             self.settings.collision.palm_clearance)
        return self._hand_parts


#: The object's points the hand is tested against: thinned to a grid of this spacing (m), at
#: most this many (an even stride of them beyond).
POINT_SPACING = 0.004
OBJECT_POINTS = 3000


def thin_out(points: np.ndarray, spacing: float = POINT_SPACING,
             most: int = OBJECT_POINTS) -> np.ndarray:
    """One point ``(M, 3)`` per occupied cell of a grid of ``spacing`` over ``points (N, 3)``
    (the first in each), at most ``most`` of them: the shape, not the sensor's density."""
    cells = floor_cells(points, column_min(points), spacing)
    size = column_max(cells) + 1
    keys = (cells[:, 0] * size[1] + cells[:, 1]) * size[2] + cells[:, 2]
    count, total = len(points), int(np.prod(size))
    if total <= 8 * count + 1_000_000:  # a table of the cells: no sort of every key
        table = least_at(keys, np.arange(count, dtype=np.float64), total)  # exact integers
        first = table[table < count].astype(np.int64)
    else:
        first = np.unique(keys, return_index=True)[1]
    kept = points[np.sort(first)]
    return kept[:: max(1, -(-len(kept) // most))].astype(np.float32)


# --- task -> box -------------------------------------------------------------------------------

def order_boxes(criterion: str | int, boxes: Sequence[Box], centroid: np.ndarray,
                viewpoint: np.ndarray, up: np.ndarray | None, whole: int | None = None
                ) -> list[int]:
    """Box indices ordered by a task's criterion (best first), so a plan can fall back to the
    next box. ``outermost``/``innermost``: distance of the box centre from the object's
    centroid; ``top``/``bottom``: height of the centre along ``up`` (required);
    ``nearest``: distance of the centre from the viewpoint; ``whole``: the box around the whole
    object (``whole``, or the only box), then the parts, largest first; ``any``: every box is
    the task's (:func:`task`), listed largest first; an int: that box, then the rest."""
    count = len(boxes)
    if criterion == "any":
        criterion = "largest"
    if criterion == "whole":
        first = whole if whole is not None else 0
        rest = order_boxes("largest", boxes, centroid, viewpoint, up)
        return [first] + [i for i in rest if i != first]
    if isinstance(criterion, int) and not isinstance(criterion, bool):
        if not 0 <= criterion < count:
            raise InputError(f"box {criterion} does not exist: the decomposition has {count} "
                             f"boxes (0..{count - 1})", field="box", code="out_of_range")
        return [criterion] + [i for i in range(count) if i != criterion]
    centers = np.array([b.center for b in boxes])
    volume = np.array([b.volume for b in boxes])
    if criterion in ("top", "bottom"):
        if up is None:
            raise InputError(f"box criterion {criterion!r} needs `up`", field="up",
                             code="missing")
        height = centers @ up
        key = -height if criterion == "top" else height
    elif criterion in ("outermost", "innermost"):
        distance = row_norm(centers - centroid)
        key = -distance if criterion == "outermost" else distance
    elif criterion == "nearest":
        key = row_norm(centers - viewpoint)
    elif criterion in ("largest", "smallest"):
        key = -volume if criterion == "largest" else volume
    else:
        raise InputError(f"unknown box criterion {criterion!r}", field="box", code="unknown_value")
    return [int(i) for i in np.lexsort((np.arange(count), key))]


# --- the filters -------------------------------------------------------------------------------

def size(h: Hypotheses, ctx: Context) -> Verdict:
    """The opening the face needs along the closing direction, plus at least
    ``min_clearance`` each side, must lie within the hand's range (the hand opens
    ``clearance`` past the face where it can, more where a contact face was not seen:
    :attr:`Hypotheses.opening`)."""
    least = ctx.settings.size.min_clearance
    need = h.width + 2 * least
    wide = need > ctx.hand.max_opening + 1e-12
    narrow = h.width < ctx.hand.min_opening
    verdict = Verdict(wide | narrow)
    hand = ctx.hand
    # The sentences' fixed ends written once: most rejections are the size filter's.
    over = (f" m along closing (+{2 * least:.3f} m clearance at least) exceeds max opening "
            f"{hand.max_opening:.3f} m")
    under = f" m along closing is below min opening {hand.min_opening:.3f} m"
    width = Listed(h.width)
    verdict.explain(wide, "too_wide", lambda i: f"face extent {width[i]:.3f}{over}")
    verdict.explain(narrow & ~wide, "too_narrow", lambda i: f"face extent {width[i]:.3f}{under}")
    return verdict


def _face_cover(ctx: Context) -> np.ndarray:
    """Fraction ``(B, 6)`` of each face covered by another box (or an obstacle): the share of a
    grid of sample points on the face that lie inside another box grown by the tolerance."""
    boxes = ctx.boxes
    others = boxes + ctx.obstacles
    if len(others) < 2:
        return np.zeros((len(boxes), 6))
    n = FACE_SAMPLES
    u, v = _face_grid(n)
    # Only pairs of boxes whose bounding spheres meet can cover each other.
    tolerance = ctx.settings.occlusion.tolerance
    centers = np.array([b.center for b in others])
    radius = np.array([np.linalg.norm(b.half_extents) for b in others]) + tolerance
    gaps = row_norm((centers[:, None] - centers[None]).reshape(-1, 3)).reshape(len(others), -1)
    near = gaps <= radius[:, None] + radius
    near = near[: len(boxes)] & ~ctx.ignored()
    cover = np.zeros((len(boxes), 6))
    which = np.flatnonzero(near.any(axis=1))
    if not len(which):
        return cover
    # The sample points of every face of the boxes that have a neighbour, tested at once
    # against every box that is one's neighbour (only its own count), in chunks of boxes that
    # keep the test within COVER_PAIRS (sample point, box) pairs however many obstacles come.
    # Every face of those boxes at once, from their frames (not each box's Face objects).
    origin, _, edges, lengths = face_arrays(*(np.array([getattr(boxes[b], name) for b in which])
                                             for name in ("center", "rotation", "extents")))
    origin = origin.reshape(-1, 3)  # (6 W, 3)
    first = (edges[:, :, 0] * lengths[:, :, 0, None]).reshape(-1, 3)
    second = (edges[:, :, 1] * lengths[:, :, 1, None]).reshape(-1, 3)
    samples = (origin[:, None] + u[None, :, None] * first[:, None]
               + v[None, :, None] * second[:, None]).reshape(len(which), -1, 3)  # (W, 6 n², 3)
    per_box = samples.shape[1]
    chunk = max(1, COVER_PAIRS // (per_box * int(near[which].any(axis=0).sum())))
    for start in range(0, len(which), chunk):
        rows = which[start:start + chunk]
        columns = np.flatnonzero(near[rows].any(axis=0))
        inside = inside_boxes(samples[start:start + chunk].reshape(-1, 3),
                               [others[k] for k in columns], tolerance)
        inside = (inside.reshape(len(rows), per_box, -1) & near[rows][:, None, columns])
        cover[rows] = row_any(inside).reshape(len(rows), 6, n * n).mean(axis=2)
    return cover


@functools.cache
def _face_grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``n x n`` sample grid of a face, as coordinates ``(n²,)`` each along its two sides
    (fractions of them, from the face's centre), read-only."""
    s = (np.arange(n) + 0.5) / n - 0.5
    u, v = (a.ravel() for a in np.meshgrid(s, s, indexing="ij"))
    u.flags.writeable = v.flags.writeable = False
    return u, v


#: At most about this many (sample point, box) pairs :func:`_face_cover` tests at once.
COVER_PAIRS = 1 << 20


def occlusion(h: Hypotheses, ctx: Context, cover: np.ndarray) -> Verdict:
    """A face covered by another box (touching or inside it) cannot be approached: all four of
    its hypotheses go (paper III-C: the duck head's bottom face)."""
    limit = ctx.settings.occlusion.max_covered
    covered = cover[h.box, h.face]
    verdict = Verdict(covered > limit)
    face, box, share = Listed(h.face), Listed(h.box), Listed(covered)
    tail = f" covered by another box (limit {limit:.0%})"
    verdict.explain(verdict.removed, "face_occluded", lambda i: (
        f"face {FACE_NAMES[face[i]]} of box {box[i]} is {share[i]:.0%}{tail}"))
    return verdict


def blocking(h: Hypotheses, ctx: Context, cover: np.ndarray) -> Verdict:
    """The faces the fingers would touch in this orientation must not be covered (III-C)."""
    limit = ctx.settings.occlusion.max_covered
    contact_cover = cover[h.box[:, None], h.contact]  # (H, 2)
    blocked = (contact_cover > limit).any(axis=1)
    verdict = Verdict(blocked)
    finger = np.argmax(contact_cover, axis=1)
    rows = np.arange(len(h))
    touched, share = Listed(h.contact[rows, finger]), Listed(contact_cover[rows, finger])
    box = Listed(h.box)
    verdict.explain(blocked, "fingers_blocked", lambda i: (
        f"a finger would touch face {FACE_NAMES[touched[i]]} of box {box[i]}, "
        f"{share[i]:.0%} covered by another box"))
    return verdict


def view_cos(h: Hypotheses, ctx: Context) -> dict[str, np.ndarray]:
    """For each view the visibility filter checks (the camera, and the end effector's
    viewpoint if given), the cosine ``(H,)`` between each hypothesis's face normal and the
    ray from its target to that view."""
    views = {"camera": ctx.viewpoint}
    if ctx.settings.visibility.effector_viewpoint is not None:
        views["end effector"] = np.asarray(ctx.settings.visibility.effector_viewpoint, float)
    cos = {}
    for name, point in views.items():
        ray = point - h.target
        cos[name] = (np.einsum("ij,ij->i", -h.approach, ray)
                     / np.maximum(row_norm(ray), 1e-12))
    return cos


def visibility(h: Hypotheses, ctx: Context) -> Verdict:
    """The face must be turned towards the camera (and the end effector's viewpoint, if given):
    a face the camera did not see is a guess (paper III-B). When that leaves no grasp, the plan
    is made again allowing faces seen edge-on (``edge_on_cos``; see
    :func:`boxgrasp.plan.select`)."""
    settings = ctx.settings.visibility
    removed = np.zeros(len(h), dtype=bool)
    verdict = Verdict(removed)
    limit = np.degrees(np.arccos(settings.min_cos))
    face, box = Listed(h.face), Listed(h.box)
    for name, cos in view_cos(h, ctx).items():
        away = (cos <= settings.min_cos) & ~removed
        angle = Listed(np.degrees(np.arccos(np.clip(cos, -1, 1))))
        tail = f"° between its normal and the view ray; visible below {limit:.0f}°)"
        verdict.explain(away, "face_not_visible", lambda i, name=name, angle=angle, tail=tail: (
            f"face {FACE_NAMES[face[i]]} of box {box[i]} is turned away from the {name} "
            f"({angle[i]:.0f}{tail}"))
        removed |= away
    verdict.removed = removed
    return verdict


def _finger_boxes(h: Hypotheses, hand: Hand,
                  palm_clearance: float = 0.0) -> tuple[np.ndarray, ...]:
    """Centres ``(H, 3, 3)``, half extents ``(H, 3, 3)`` and rotations ``(H, 3, 3, 3)`` of the
    palm and the two fingers (parts on axis 1), the fingers opened to the hypothesis's
    :attr:`~boxgrasp.hypotheses.Hypotheses.opening` (the palm as :func:`_hand_frame_parts`
    grows it by ``palm_clearance``)."""
    local, half = _hand_frame_parts(h, hand, palm_clearance)
    centers = h.position[:, None] + np.einsum("hij,hpj->hpi", h.rotation, local)
    rotations = np.broadcast_to(h.rotation[:, None], (len(h), 3, 3, 3))
    return centers, half, rotations


def swept_parts(h: Hypotheses, centers: np.ndarray, half: np.ndarray,
                rotations: np.ndarray, back: np.ndarray | None = None
                ) -> tuple[np.ndarray, ...]:
    """The palm and fingers (as from :func:`_finger_boxes`) swept along the approach from the
    stand-off to the grasp: each part's box lengthened along the approach (its z axis, the
    hand's) by the way in and centred half of it back, so that one box test covers every pose
    on the way in, the stand-off's and the grasp's included. ``back (H, 3)``: the way in,
    grasp less stand-off (default each hypothesis's own)."""
    back = h.position - h.standoff if back is None else back
    way = row_norm(back)  # (H,)
    swept_centers = centers - 0.5 * back[:, None, :]
    swept_half = half.copy()
    swept_half[:, :, 2] += 0.5 * way[:, None]
    return swept_centers, swept_half, rotations


#: Where the hand clears other objects' boxes at its grasp but not on its whole way in (a
#: shelf over the object), the stand-off is brought in to these fractions of its distance,
#: the farthest that clears winning (a robot's pre-grasp this close still comes in along the
#: approach).
STANDOFF_FRACTIONS = (0.5, 0.25)


def _hand_frame_parts(h: Hypotheses, hand: Hand,
                      palm_clearance: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The palm's and the fingers' centres ``(H, 3, 3)`` in the hand frame (from the tool
    centre point; x, y = closing, z = approach) and their half extents ``(H, 3, 3)``; the
    palm reaching ``palm_clearance`` (``filters.collision.palm_clearance``) farther towards
    the fingertips than its face, so that it stops and collides that far short of the
    object."""
    w = hand.finger_width
    offset = h.opening / 2 + w / 2
    local = np.zeros((len(h), 3, 3))
    local[:, 0, 2] = -(hand.finger_length + hand.palm_depth / 2) + palm_clearance / 2
    local[:, 1, 1], local[:, 2, 1] = offset, -offset
    local[:, 1:, 2] = -hand.finger_length / 2
    finger = [w / 2, w / 2, hand.finger_length / 2]
    palm = [hand.palm_thickness / 2, hand.palm_width / 2,
            (hand.palm_depth + palm_clearance) / 2]
    half = np.broadcast_to(np.array([palm, finger, finger]), (len(h), 3, 3)).copy()
    return local, half


#: The least depth (m) a raised hypothesis keeps its fingers on the object (see below): the
#: collision filter's default ``min_grip``.
MIN_GRIP = CollisionFilter.model_fields["min_grip"].default
#: A box thinner than twice :data:`MIN_GRIP` along the approach is gripped by half its depth;
#: by a pincher, which plans to close on that half, by this fraction of its depth (80 % of the
#: half). The box reaches up to the highest of its noisy points, so the material a pincher's
#: fingers find below it is always a little less than the half: a bar at the half itself
#: turned down every pincher on such a box. A backup goes in to the box's whole depth, and one
#: stopped short of its half was stopped by something.
THIN_GRIP = 0.4


def grip_needed(h: Hypotheses, least: float = MIN_GRIP) -> np.ndarray:
    """The material ``(H,)`` (m along the approach) each hypothesis's fingers must have
    between them to grip: ``least`` (``filters.collision.min_grip``), less on a thin box (see
    :data:`MIN_GRIP` and :data:`THIN_GRIP`)."""
    share = np.where(h.preshape == "pincher", THIN_GRIP, 0.5)
    return np.minimum(least, share * h.depth)


def lowest_point(centers, half, rotations, up: np.ndarray) -> np.ndarray:
    """The lowest point along ``up`` ``(P,)`` of each hand pose's palm and fingers (parts as
    from :func:`_finger_boxes`)."""
    radius = np.einsum("hpj,hpj->hp", np.abs(np.einsum("hpij,i->hpj", rotations, up)), half)
    return row_min(np.einsum("hpi,i->hp", centers, up) - radius)


#: Lifts (side grasps, along ``up``) and withdrawals (clear of an obstacle) tried per
#: hypothesis, as fractions (0, 1] of the most that keeps its grip (see :func:`clear_hand`).
SHIFT_STEPS = 6
#: Its fractions (0, 1] of the most, as an array (read-only), the least first.
_STEPS = np.linspace(0, 1, SHIFT_STEPS)[1:]
_STEPS.flags.writeable = False
#: How far (m) the hand stops short of the first point of the object in its way.
STOP_SHORT = 0.002


def _collides(centers, half, rotations, boxes: list[Box], clearance: float,
              ignore: np.ndarray) -> np.ndarray:
    """Which of ``P`` hand poses (parts on axis 1, as from :func:`_finger_boxes`) intersect
    which of ``boxes`` grown by ``clearance``, ``(P, parts, K)``; ``ignore (P, K)``: the boxes
    each pose is meant to touch (see :meth:`Context.ignored`)."""
    hit = np.zeros(centers.shape[:2] + (len(boxes),), dtype=bool)
    if not boxes or not len(centers):
        return hit
    oc = np.array([b.center for b in boxes])
    oh = np.array([b.half_extents for b in boxes]) + clearance
    orot = np.array([b.rotation for b in boxes])
    # Bounding spheres first: only pairs not ignored that may touch get the separating-axis
    # test.
    flat = centers.reshape(-1, 3)
    squared = (np.einsum("ij,ij->i", flat, flat)[:, None] + np.einsum("ij,ij->i", oc, oc)[None]
               - 2 * flat @ oc.T)  # (P · parts, K) squared centre distances
    reach = np.sqrt(np.einsum("ij,ij->i", half.reshape(-1, 3), half.reshape(-1, 3)))[:, None] \
        + np.sqrt(np.einsum("ij,ij->i", oh, oh))[None]
    near = (squared <= reach ** 2).reshape(hit.shape) & ~ignore[:, None, :]
    pose, part, other = np.nonzero(near)
    hit[pose, part, other] = _obb_overlap(centers[pose, part], half[pose, part],
                                          rotations[pose, part], oc[other], oh[other],
                                          orot[other])
    return hit


def clear_hand(h: Hypotheses, ctx: Context, which: np.ndarray | None = None) -> int:
    """Bring the hand of each hypothesis ``which (H,)`` (default all) to where it can grasp.

    From its stand-off, the hand (palm and fingers opened to the hypothesis's opening) comes in
    along the approach until the palm or a finger would meet a point of the object (the
    object's own points, :attr:`Context.points`; without them, points on the faces of its
    boxes) or the support plane, or until it reaches the planned grasp, whichever is first
    (the stand-off then moves with it, so the way back to it must hold no point either, nor
    the hand at the stand-off: such a hand does not come in); it
    grasps there when at least :data:`MIN_GRIP` of the object (less on a thin box:
    :func:`grip_needed`) lies between its fingers — the rim of a cup, whose inner finger
    goes down into it, or a part the planned depth would have pushed the fingers into. A side
    grasp that gets less (a low object: the palm, deeper than the fingers are wide, meets the
    table first) is tried lifted along ``up``, the least lift that grips winning. A pose that
    meets another object's box is withdrawn along the approach, as far as its grip allows. One
    the object stopped short is, with ``widen`` (``always``; ``fallback``: only for an empty
    plan, see :func:`boxgrasp.plan.select`), tried opened wider (:func:`_widened`), then moved
    along its face (:func:`_slid`). What stays short of a grip is left for the support
    filter (the plane stopped it: left at the planned pose) or the collision filter (the
    object did: :attr:`Context.stopped`). Changes ``h`` in place; returns how many moved."""
    s = ctx.settings
    rows = np.arange(len(h)) if which is None else np.flatnonzero(which)
    ctx.grip = np.full(len(h), np.nan)
    ctx.stopped = np.zeros(len(h), dtype=bool)
    ctx.blocked = np.zeros(len(h), dtype=bool)
    floor = None
    if s.support.enabled and ctx.up is not None and ctx.support_height is not None:
        floor = ctx.support_height + s.support.clearance
    points = _object_points(ctx) if s.collision.enabled else np.zeros((0, 3), np.float32)
    if not len(rows) or (floor is None and not len(points) and not ctx.obstacles):
        return 0
    local, half = _hand_frame_parts(h, ctx.hand, s.collision.palm_clearance)
    planned = np.einsum("ij,ij->i", h.position - h.standoff, h.approach)
    need = grip_needed(h, s.collision.min_grip)
    advance, grip, by_floor = _reach(h, rows, np.zeros((len(rows), 3)), local, half, planned,
                                     points, floor, ctx)
    good = grip >= need[rows] - 1e-9
    offset = np.zeros((len(rows), 3))
    if ctx.up is not None and (~good).any():
        lifted, lift_offset, lift_advance, lift_grip = _lifted(h, rows[~good], local, half,
                                                               planned, need, points, floor,
                                                               ctx)
        bad = np.flatnonzero(~good)
        offset[bad[lifted]] = lift_offset[lifted]
        advance[bad[lifted]] = lift_advance[lifted]
        grip[bad[lifted]] = lift_grip[lifted]
        good[bad[lifted]] = True
    ctx._widen_args = None
    bad = np.flatnonzero(~good & ~by_floor)  # stopped on the object short of a grip
    if len(bad) and s.collision.widen == "fallback":
        # Kept (as they are before this moves them) for the question plan.select's fallback
        # asks of an empty plan: would one of them grip opened wider?
        stuck = rows[bad]
        ctx._widen_args = (stuck, h.take(stuck), planned[stuck], need[stuck], points, floor)
    elif len(bad) and s.collision.widen == "always":
        known = ctx.nudged is not None and np.array_equal(ctx.nudged[0], rows[bad])
        nudged, moved_by, opened, nudged_advance, nudged_grip = (
            ctx.nudged[1] if known else _nudged(h, rows[bad], planned, need, points, floor, ctx))
        fixed = bad[nudged]
        h.opening[rows[fixed]] = opened[nudged]  # not lifted: those that were grip already
        offset[fixed] = moved_by[nudged]
        advance[fixed] = nudged_advance[nudged]
        grip[fixed] = nudged_grip[nudged]
        good[fixed] = True
    # Short of a grip: the plane stopped it (left as planned, for the support filter) or the
    # object did (stopped there, for the collision filter).
    keep = ~good & by_floor
    advance[keep] = planned[rows[keep]]
    # A hand the object keeps from coming in at all stays as planned (it is not moved to -inf).
    walled = ~good & ~by_floor & ~np.isfinite(advance)
    advance[walled] = planned[rows[walled]]
    ctx.stopped[rows[~good & ~by_floor]] = True
    ctx.blocked[rows[walled]] = True
    moved = advance < planned[rows] - 1e-9
    shift = offset + h.approach[rows] * (advance - planned[rows])[:, None]
    h.position[rows] += shift
    h.standoff[rows] += shift
    ctx.grip[rows] = grip
    ctx._hand_parts = None
    moved |= np.abs(offset).sum(axis=1) > 0
    if ctx.obstacles and s.collision.enabled:
        moved[good] |= _withdraw_from_obstacles(h, rows[good], need, ctx)
    return int(moved.sum())


def _object_points(ctx: Context) -> np.ndarray:
    """The object's points the hand must not run into: :attr:`Context.points`, or — without
    them — points on the faces of the decomposition's parts (not the whole box nor edge parts,
    which only repeat them), at :data:`POINT_SPACING`."""
    if ctx.points is not None:
        return ctx.points
    parents = np.full(len(ctx.boxes), -1) if ctx.parents is None else np.asarray(ctx.parents)
    samples = []
    for b, box in enumerate(ctx.boxes):
        if b == ctx.whole or parents[b] >= 0:
            continue
        for face in box.faces:
            counts = np.maximum(np.ceil(face.lengths / POINT_SPACING).astype(int), 1) + 1
            u, v = np.meshgrid(np.linspace(-0.5, 0.5, counts[0]),
                               np.linspace(-0.5, 0.5, counts[1]), indexing="ij")
            samples.append(face.center + u.reshape(-1, 1) * face.edges[0] * face.lengths[0]
                           + v.reshape(-1, 1) * face.edges[1] * face.lengths[1])
    return np.concatenate(samples).astype(np.float32) if samples else np.zeros((0, 3),
                                                                              np.float32)


def _reach(h: Hypotheses, rows: np.ndarray, offset: np.ndarray, local: np.ndarray,
           half: np.ndarray, planned: np.ndarray, points: np.ndarray, floor: float | None,
           ctx: Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For hypotheses ``rows`` (their stand-off moved by ``offset (R, 3)``): how far the hand
    comes in along the approach (at most as ``planned``; stopped :data:`STOP_SHORT` before
    the first of ``points`` in its way, and above ``floor`` along ``up``; -inf when a point
    is in the hand at the stand-off, or on the way back to the stand-off it will be given,
    ``planned`` behind where it stops), the grip there (m of material between the fingers,
    measured from the fingertips back) and whether the floor, not a point, was what stopped
    it; each ``(R,)``."""
    frames = h.rotation[rows]  # columns x, y (closing), z (approach)
    origin = h.standoff[rows] + offset
    limit = planned[rows].copy()
    if floor is not None:
        lowest = _lowest(frames, origin, local[rows], half[rows], ctx.up)
        down = -(h.approach[rows] @ ctx.up)
        with np.errstate(divide="ignore", invalid="ignore"):
            to_floor = np.where(down > 1e-9, (lowest - floor) / down,
                                np.where(lowest >= floor, np.inf, -np.inf))
    else:
        to_floor = np.full(len(rows), np.inf)
    advance = np.minimum(limit, to_floor)
    grip = np.zeros(len(rows))
    if len(points):
        # The hands of one face at a time (one approach), each group against the points in
        # the box around what its hands sweep (about a tenth of the object's, on one view).
        key = h.box[rows] * 6 + h.face[rows]
        advance, grip = _reach_grouped(frames, origin, local[rows], half[rows],
                                       h.opening[rows], advance, points, ctx.hand, key)
        # A hand stopped short keeps its stand-off ``planned`` behind where it stops
        # (clear_hand moves both), so the way back there must be clear too: from that
        # stand-off it must come in again as far as the one it had (the rest of the way was
        # tested), or it does not come in at all.
        short = np.flatnonzero(np.isfinite(advance) & (advance < planned[rows] - 1e-9))
        if len(short):
            way = planned[rows][short] - advance[short]
            back = origin[short] - h.approach[rows][short] * way[:, None]
            again, _ = _reach_grouped(frames[short], back, local[rows][short],
                                      half[rows][short], h.opening[rows][short], way, points,
                                      ctx.hand, key[short])
            walled = short[again < way - REACH_AGAIN]
            advance[walled], grip[walled] = -np.inf, 0.0
    by_floor = (to_floor <= advance + STOP_SHORT + 1e-9) & (to_floor < np.inf)
    grip = np.where(np.isfinite(advance), np.clip(grip, 0, None), 0.0)
    return advance, grip, by_floor


#: How much short (m) of its planned approach a hand may come in again from the stand-off
#: it is moved back to and still reach where it stopped (float32's rounding of the points).
REACH_AGAIN = 1e-5


def _reach_grouped(frames, origin, local, half, opening, advance, points, hand, key):
    """:func:`_reach_points` for hands grouped by ``key (R,)`` (one approach: a box's face),
    each group against the points in the box around what its hands sweep (about a tenth of
    the object's, on one view)."""
    low, high = _swept_bounds(frames, origin, local, half, opening, advance, hand)
    order = np.argsort(key, kind="stable")
    starts = np.concatenate([[0], np.flatnonzero(np.diff(key[order])) + 1, [len(key)]])
    groups = (order, starts, np.minimum.reduceat(low[order], starts[:-1]),
              np.maximum.reduceat(high[order], starts[:-1]))
    return _reach_points(frames, origin, local, half, opening, advance, points, hand, groups)


def _lowest(frames: np.ndarray, origin: np.ndarray, local: np.ndarray, half: np.ndarray,
            up: np.ndarray) -> np.ndarray:
    """The lowest point along ``up`` ``(R,)`` of each hand at ``frames (R, 3, 3)`` and
    ``origin (R, 3)``, its parts ``local``, ``half (R, parts, 3)`` in the hand's frame."""
    world = origin[:, None] + np.einsum("rij,rpj->rpi", frames, local)
    radius = np.einsum("rpj,rpj->rp", np.abs(np.einsum("rij,i->rj", frames, up))[:, None], half)
    return row_min(world @ up - radius)


def _swept_bounds(frames, origin, local, half, opening, advance, hand):
    """World-frame bounds ``(R, 3)`` each of everything :func:`_reach_points` looks at for
    each hand, padded by :data:`SWEPT_PAD`: its palm and fingers from the stand-off ``origin``
    up to ``advance`` along the approach and :data:`STOP_SHORT` beyond (a point farther on
    leaves the advance as it is), and the space between the fingers a finger length back
    from any depth it may stop at (a point stops a part no farther back than the part is
    deep). A point outside changes neither the advance nor the grip. A hand that cannot
    come in (``advance`` -inf) sees nothing: its bounds are empty."""
    reach = np.abs(local) + half  # (R, parts, 3)
    across = np.maximum(row_max(reach[:, :, 0]), hand.finger_width / 2)
    closing = np.maximum(row_max(reach[:, :, 1]), opening / 2)
    finite = np.isfinite(advance)
    depth = np.where(finite, advance, 0.0)
    tip = np.minimum(depth, -2 * row_max(half[:, :, 2]) - STOP_SHORT)
    back = np.minimum(row_min(local[:, :, 2] - half[:, :, 2]), tip - hand.finger_length)
    front = depth + row_max(local[:, :, 2] + half[:, :, 2]) + STOP_SHORT
    zeros = np.zeros(len(advance))
    centre = np.stack([zeros, zeros, (back + front) / 2], axis=1)
    extent = np.stack([across, closing, (front - back) / 2], axis=1) + SWEPT_PAD
    middle = origin + np.einsum("rij,rj->ri", frames, centre)
    radius = np.einsum("rij,rj->ri", np.abs(frames), extent)
    low, high = middle - radius, middle + radius
    low[~finite], high[~finite] = np.inf, -np.inf
    return low, high


#: Padding (m) of :func:`_swept_bounds`: far beyond the float32 rounding of the reach test.
SWEPT_PAD = 1e-3


def _reach_points(frames: np.ndarray, origin: np.ndarray, local: np.ndarray, half: np.ndarray,
                  opening: np.ndarray, advance: np.ndarray, points: np.ndarray, hand,
                  groups=None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_reach` against the object's ``points (M, 3)`` for hands at ``frames (R, 3, 3)``
    and ``origin (R, 3)`` (parts ``local``, ``half (R, 3, 3)``) opened to ``opening (R,)``
    and come in at most ``advance (R,)``: the advance the points leave and the grip there.
    ``groups`` ``(order (R,), starts (G + 1,), low, high (G, 3))``: the hands ``order[starts[g]:
    starts[g + 1]]`` look only at the points within ``low[g]``..``high[g]`` (the bounds of
    everything they sweep, :func:`_swept_bounds`); default: every hand at every point. A
    hand with a point in it at the stand-off does not come in (advance -inf)."""
    count = len(frames)
    if groups is None:
        groups = (np.arange(count), np.array([0, count]), np.full((1, 3), -np.inf),
                  np.full((1, 3), np.inf))
    order, starts, low, high = groups
    # In float32, as the points are: the frames, and each frame's offset of the stand-off.
    axes = frames.astype(np.float32)
    shift = np.einsum("rik,ri->rk", axes, origin).astype(np.float32)
    advance, third = _reach_kernel(
        axes, shift, local[:, :2].astype(np.float32), half[:, :2].astype(np.float32),
        (opening / 2).astype(np.float32), np.asarray(advance, dtype=float),
        np.ascontiguousarray(points, dtype=np.float32), order.astype(np.int64),
        starts.astype(np.int64), low.astype(np.float32), high.astype(np.float32),
        np.float32(hand.finger_width / 2), np.float32(hand.finger_length), STOP_SHORT)
    return advance, np.where(np.isfinite(third), advance - third, 0.0)


def _lifted(h: Hypotheses, rows: np.ndarray, local: np.ndarray, half: np.ndarray, planned,
            need, points, floor, ctx: Context):
    """Side grasps among ``rows`` tried lifted along ``up`` by :data:`SHIFT_STEPS` fractions of
    the most that leaves the fingers on the face: which grip (the least lift), their offset,
    advance and grip ``(R,)`` each. (``local``, ``half``: every hypothesis's hand parts.)"""
    lift_dir = ctx.up - (h.approach[rows] @ ctx.up)[:, None] * h.approach[rows]
    norm = row_norm(lift_dir)
    side = norm > 0.7  # approach within 45° of horizontal
    lift_dir = lift_dir / np.maximum(norm, 1e-12)[:, None]
    face_half = _box_half_along(h, rows, lift_dir, ctx)
    most = np.where(side, np.clip(face_half + ctx.hand.finger_width / 2
                                  - np.minimum(MIN_GRIP, face_half), 0, None), 0.0)
    tried = side & (most > 0)
    if floor is not None and tried.any():
        # Those that cannot come in even lifted the most (the palm of a low object's side
        # grasp) do not grip at any lift: not tried (a need of nothing would be met anyway).
        tried &= ~(_under_the_plane(h, rows, lift_dir * most[:, None], local, half, floor,
                                    ctx.up) & (need[rows] > 1e-9))
    steps = _STEPS
    shift = lift_dir[:, None] * (most[:, None] * steps)[:, :, None]  # (R, S, 3)
    opening = np.repeat(h.opening[rows][:, None], len(steps), axis=1)  # as they are
    ok, pick, advance, grip = _first_grip(h, rows, tried, opening, shift, planned, need,
                                          points, floor, ctx)
    return ok, shift[pick], advance, grip


def _under_the_plane(h: Hypotheses, rows: np.ndarray, lift: np.ndarray, local: np.ndarray,
                     half: np.ndarray, floor: float, up: np.ndarray) -> np.ndarray:
    """Which hands ``rows (R,)`` come in without coming down and are still under ``floor``
    at their stand-off moved by ``lift (R, 3)`` (along ``up`` or level), and so at any part
    of that lift: :func:`_reach` gives them no advance and no grip ``(R,)``. The margins leave
    every hand near either bound to the reach test itself."""
    lowest = _lowest(h.rotation[rows], h.standoff[rows], local[rows], half[rows], up)
    level = -(h.approach[rows] @ up) <= 1e-9 - 1e-12  # _reach's `down > 1e-9` fails
    return level & (lowest + lift @ up < floor - 1e-9)


def _box_half_along(h: Hypotheses, rows: np.ndarray, directions: np.ndarray,
                    ctx: Context) -> np.ndarray:
    """Half the extent ``(R,)`` of the box of each hypothesis ``rows`` along ``directions
    (R, 3)`` (unit)."""
    which = h.box[rows]  # each box's arrays once, then a row's by its box
    extents = np.array([box.half_extents for box in ctx.boxes]).reshape(-1, 3)[which]
    frames = np.array([box.rotation for box in ctx.boxes]).reshape(-1, 3, 3)[which]
    return np.einsum("ik,ik->i", np.abs(np.einsum("ij,ijk->ik", directions, frames)), extents)


def _nudged(h: Hypotheses, rows: np.ndarray, planned, need, points, floor, ctx: Context):
    """Hypotheses ``rows`` that stopped on the object short of a grip, tried opened wider (the
    inner finger of a rim or an edge goes down beside the wall instead of onto the slope next
    to it, :func:`_widened`) and, those that still do not grip, moved along their face (a
    finger goes down beside what stopped it, :func:`_slid`); ``h`` is not changed. Which
    grip, their stand-off offset, opening, advance and grip ``(R,)`` each."""
    ok, opening, advance, grip = _widened(h, rows, planned, need, points, floor, ctx)
    offset = np.zeros((len(rows), 3))
    rest = np.flatnonzero(~ok)
    if len(rest):
        slid, offset[rest], opening[rest], advance[rest], grip[rest] = _slid(
            h, rows[rest], planned, need, points, floor, ctx)
        ok[rest] = slid
    return ok, offset, opening, advance, grip


def _widened(h: Hypotheses, rows: np.ndarray, planned, need, points, floor, ctx: Context):
    """Hypotheses ``rows`` tried opened wider, by :data:`SHIFT_STEPS` fractions of what the
    hand has left up to its ``max_opening`` (``h`` is not changed): which grip (the least
    widening), their opening, advance and grip ``(R,)`` each."""
    spare = np.clip(ctx.hand.max_opening - h.opening[rows], 0, None)
    steps = _STEPS
    wider = h.opening[rows][:, None] + spare[:, None] * steps  # (R, S)
    ok, pick, advance, grip = _first_grip(h, rows, spare > 1e-6, wider, None, planned, need,
                                          points, floor, ctx)
    return ok, wider[pick], advance, grip


def _slid(h: Hypotheses, rows: np.ndarray, planned, need, points, floor, ctx: Context):
    """Hypotheses ``rows`` tried moved along their face, across the closing (the hand's x),
    by :data:`SHIFT_STEPS` fractions each way of what keeps the finger pads on the face, at
    the opening they have and at ``max_opening`` (``h`` is not changed): a finger stopped by a
    part that joins the face's middle (a frame's bar where its stem meets it, a handle's root)
    goes down beside it. Which grip (the least move, then the fitted opening before the wide
    one), their stand-off offset, opening, advance and grip ``(R,)`` each."""
    across = h.rotation[rows][:, :, 0]  # the hand's x: along the face, square to the closing
    most = np.clip(_box_half_along(h, rows, across, ctx) - ctx.hand.finger_width / 2, 0, None)
    steps = _STEPS
    # The tries of a row in order of preference: each step out, both ways, fitted then wide.
    fraction = np.repeat(steps, 4) * np.tile([1, -1, 1, -1], len(steps))
    wide = np.tile([False, False, True, True], len(steps))
    offset = across[:, None] * (most[:, None] * fraction)[:, :, None]  # (R, S, 3)
    opening = np.where(wide, np.maximum(ctx.hand.max_opening, h.opening[rows][:, None]),
                       h.opening[rows][:, None])  # (R, S)
    ok, pick, advance, grip = _first_grip(h, rows, most > 1e-6, opening, offset, planned, need,
                                          points, floor, ctx)
    return ok, offset[pick], opening[pick], advance, grip


def _first_grip(h: Hypotheses, rows: np.ndarray, tried: np.ndarray, opening: np.ndarray,
                offset: np.ndarray | None, planned, need, points, floor, ctx: Context):
    """Hypotheses ``rows`` tried (those ``tried (R,)``) at each of ``S`` changed poses:
    ``opening (R, S)``, the stand-off moved by ``offset (R, S, 3)`` (None: not moved). Which
    grip at one of them, the first that does ``(R,)`` (as an index pair into ``(R, S)``;
    0 where none does), and the advance and grip there ``(R,)``."""
    count = opening.shape[1]
    advance, grip = np.zeros(opening.shape), np.zeros(opening.shape)
    ok = np.zeros(opening.shape, dtype=bool)
    tried = np.flatnonzero(tried)
    if len(tried):
        repeated = np.repeat(rows[tried], count)
        changed = h.take(repeated, opening=opening[tried].ravel())
        local, half = _hand_frame_parts(changed, ctx.hand,
                                        ctx.settings.collision.palm_clearance)
        these = np.arange(len(repeated))
        moved = (np.zeros((len(these), 3)) if offset is None
                 else offset[tried].reshape(-1, 3))
        reached, gripped, _ = _reach(changed, these, moved, local, half, planned[repeated],
                                     points, floor, ctx)
        advance[tried], grip[tried] = reached.reshape(-1, count), gripped.reshape(-1, count)
        ok[tried] = (gripped >= need[repeated] - 1e-9).reshape(-1, count)
    pick = (np.arange(len(rows)), np.argmax(ok, axis=1))  # the first that grips
    return ok.any(axis=1), pick, advance[pick], grip[pick]


def _withdraw_from_obstacles(h: Hypotheses, rows: np.ndarray, need: np.ndarray,
                             ctx: Context) -> np.ndarray:
    """Hypotheses ``rows`` whose hand meets another object's box at the grasp or on its way
    in from the stand-off (:func:`swept_parts`), withdrawn along the approach by
    :data:`SHIFT_STEPS` fractions of the grip they can spare, the least that clears winning
    (the stand-off moves back with the grasp, and its way in is tested from there); those
    that clear at the grasp but no withdrawal clears on the way in get their stand-off
    brought in (:data:`STANDOFF_FRACTIONS`); returns which of ``rows`` moved."""
    moved = np.zeros(len(rows), dtype=bool)
    centers, half, rotations = swept_parts(h, *ctx.hand_parts(h))
    clearance = ctx.settings.collision.clearance
    none = np.zeros((len(h), len(ctx.obstacles)), dtype=bool)
    hit = obstacle_hits(h, rows, ctx).any(axis=(1, 2))
    stuck = rows[hit]
    if not len(stuck):
        return moved
    spare = np.clip(ctx.grip[stuck] - need[stuck], 0, None)
    steps = _STEPS
    back = -h.approach[stuck][:, None] * (spare[:, None] * steps)[:, :, None]  # (C, S, 3)
    repeated = np.repeat(stuck, len(steps))
    clear = ~_collides(centers[repeated] + back.reshape(-1, 1, 3), half[repeated],
                       rotations[repeated], ctx.obstacles, clearance,
                       none[repeated]).any(axis=(1, 2)).reshape(len(stuck), len(steps))
    fixed = clear.any(axis=1)
    best = np.argmax(clear, axis=1)
    offset = back[np.flatnonzero(fixed), best[fixed]]
    h.position[stuck[fixed]] += offset
    h.standoff[stuck[fixed]] += offset
    ctx.grip[stuck[fixed]] -= spare[fixed] * steps[best[fixed]]
    ctx._hand_parts = None
    moved[np.flatnonzero(hit)[fixed]] = True
    # Clear at the grasp, not on the way in: the stand-off brought in (the way between is
    # the way in already tested against the object's own points).
    still = np.flatnonzero(hit)[~fixed]  # positions in ``rows``
    if len(still):
        which = rows[still]
        at_grasp = np.zeros((len(which), 3))  # no way in: the hand at its grasp alone
        open_ = ~obstacle_hits(h, which, ctx, at_grasp).any(axis=(1, 2))
        for fraction in STANDOFF_FRACTIONS:
            near = which[open_]
            if not len(near):
                break
            way = (h.position[near] - h.standoff[near]) * fraction
            clear = ~obstacle_hits(h, near, ctx, way).any(axis=(1, 2))
            h.standoff[near[clear]] = h.position[near[clear]] - way[clear]
            done = np.flatnonzero(open_)[clear]
            moved[still[done]] = True
            open_[done] = False
    return moved


def obstacle_hits(h: Hypotheses, which: np.ndarray, ctx: Context,
                  back: np.ndarray | None = None) -> np.ndarray:
    """``(len(which), 3, K)`` bool: which part of the hand (palm, fingers) of each of the
    hypotheses ``which``, at its pose now and swept along its way in from the stand-off
    (:func:`swept_parts`; ``back (len(which), 3)`` another way in, zeros for the grasp pose
    alone), meets which of the :attr:`Context.obstacles` (other objects' boxes) grown by the
    collision filter's clearance."""
    which = np.asarray(which, int)
    centers, half, rotations = (part[which] for part in ctx.hand_parts(h))
    back = h.position[which] - h.standoff[which] if back is None else back
    return _collides(*swept_parts(h, centers, half, rotations, back), ctx.obstacles,
                     ctx.settings.collision.clearance,
                     np.zeros((len(which), len(ctx.obstacles)), dtype=bool))


def support(h: Hypotheses, ctx: Context) -> Verdict:
    """With ``up`` known: no approach from below the support plane, and no part of the hand
    below it (the paper's hand would go into the table). Hypotheses that only go too deep are
    first moved clear (:func:`clear_hand`)."""
    removed = np.zeros(len(h), dtype=bool)
    verdict = Verdict(removed)
    if ctx.up is None or ctx.support_height is None:
        return verdict
    settings = ctx.settings.support
    upward = h.approach @ ctx.up
    below = upward > settings.max_upward_cos + 1e-9  # a level approach is not from below
    lowest = lowest_point(*ctx.hand_parts(h), ctx.up)
    floor = ctx.support_height + settings.clearance
    deep = lowest < floor - 1e-6  # a hand stopped at the floor is on it, not under it
    degrees = Listed(np.degrees(np.arcsin(np.clip(upward, -1, 1))))
    least = ctx.settings.collision.min_grip  # what clear_hand withdraws the hand to
    verdict.explain(below, "approach_from_below", lambda i: (
        f"approach points {degrees[i]:.0f}° upward, from below the support plane"))
    under = Listed(floor - lowest)
    tail = (f" m below the support plane (+{settings.clearance:.3f} m clearance), even "
            f"withdrawn to {least:.3f} m of grip")
    verdict.explain(deep & ~below, "fingers_below_support", lambda i: (
        f"the hand would reach {under[i]:.3f}{tail}"))
    verdict.removed = below | deep
    return verdict


def cone_angles(approach: np.ndarray, ctx: Context) -> np.ndarray:
    """Angles (degrees) between approach directions ``(H, 3)`` and the cone's axis."""
    settings = ctx.settings.approach_cone
    if settings.direction is not None:
        axis = np.asarray(settings.direction, float)
    elif ctx.up is not None:
        axis = -ctx.up
    else:
        raise InputError("the approach cone needs a direction or `up`",
                         field="filters.approach_cone.direction", code="missing")
    axis = axis / np.linalg.norm(axis)
    return np.degrees(np.arccos(np.clip(approach @ axis, -1, 1)))


def approach_cone(h: Hypotheses, ctx: Context) -> Verdict:
    """Optional: only approaches within ``max_angle_deg`` of a direction (default: top-down)."""
    settings = ctx.settings.approach_cone
    removed = np.zeros(len(h), dtype=bool)
    verdict = Verdict(removed)
    if not settings.enabled:
        return verdict
    angle = cone_angles(h.approach, ctx)
    verdict.removed = angle > settings.max_angle_deg
    degrees = Listed(angle)
    verdict.explain(verdict.removed, "outside_approach_cone", lambda i: (
        f"approach is {degrees[i]:.0f}° from the allowed direction "
        f"(cone {settings.max_angle_deg:.0f}°)"))
    return verdict


def _obb_overlap(ca, ha, ra, cb, hb, rb) -> np.ndarray:
    """Separating-axis test of box pairs, flat: centres ``(P, 3)``, half extents ``(P, 3)``,
    rotations ``(P, 3, 3)`` (columns = axes). True where the pair intersects."""
    rel = np.matmul(ra.transpose(0, 2, 1), rb)  # B's axes in A's frame
    t = np.matmul(ra.transpose(0, 2, 1), (cb - ca)[:, :, None])[:, :, 0]  # B's centre in A's
    absr = np.abs(rel) + 1e-9
    sep = (np.abs(t) > ha + np.matmul(absr, hb[:, :, None])[:, :, 0]).any(axis=1)
    tb = np.matmul(rel.transpose(0, 2, 1), t[:, :, None])[:, :, 0]
    sep |= (np.abs(tb) > np.matmul(absr.transpose(0, 2, 1), ha[:, :, None])[:, :, 0]
            + hb).any(axis=1)
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            lhs = np.abs(t[:, i2] * rel[:, i1, j] - t[:, i1] * rel[:, i2, j])
            rhs = (ha[:, i1] * absr[:, i2, j] + ha[:, i2] * absr[:, i1, j]
                   + hb[:, j1] * absr[:, i, j2] + hb[:, j2] * absr[:, i, j1])
            sep |= lhs > rhs
    return ~sep


def collision(h: Hypotheses, ctx: Context, which: np.ndarray | None = None) -> Verdict:
    """The hand (palm and fingers as boxes, fingers opened to the hypothesis's opening) must
    get to a grip without running into the object itself (:func:`clear_hand`: its points, or
    its parts' faces) and must not intersect another object's box at the grasp pose or on
    its way in from the stand-off (:func:`swept_parts`).
    ``which (H,)`` bool: the hypotheses to test (default all; :func:`run_all` tests those the
    pose-free filters keep)."""
    removed = np.zeros(len(h), dtype=bool)
    verdict = Verdict(removed)
    if not len(h):
        return verdict
    rows = np.arange(len(h)) if which is None else np.flatnonzero(which)
    if ctx.stopped is not None:
        need, grip = grip_needed(h, ctx.settings.collision.min_grip), ctx.grip
        stopped = rows[ctx.stopped[rows]]
        removed[stopped] = True
        grip, need = Listed(grip), Listed(need)
        blocked = ctx.blocked  # set with ctx.stopped, by clear_hand
        verdict.explain(stopped[~blocked[stopped]], "object_in_the_way", lambda i: (
            f"the hand meets the object itself with {max(grip[i], 0.0):.3f} m of it between "
            f"the fingers; a grip needs {need[i]:.3f} m"))
        verdict.explain(stopped[blocked[stopped]], "object_in_the_way", lambda i: (
            "the hand would start in the object itself: its points are in the palm or a "
            "finger at the stand-off, or on the way back to it"))
    if ctx.obstacles:
        hit = obstacle_hits(h, rows, ctx)
        names = ("palm", "a finger", "a finger")
        least = ctx.settings.collision.min_grip
        met = np.flatnonzero(hit.any(axis=(1, 2)) & ~removed[rows])
        removed[rows[met]] = True
        row = dict(zip(rows[met].tolist(), met.tolist(), strict=True))

        def reason(i: int) -> str:
            part, box = np.argwhere(hit[row[i]])[0]  # the first part, and the first box it meets
            near = STANDOFF_FRACTIONS[-1] * float(np.linalg.norm(h.position[i] - h.standoff[i]))
            return (f"{names[part]} would intersect scene box {box} (another object) at the "
                    f"grasp pose or on the way in from the stand-off, even withdrawn to "
                    f"{least:.3f} m of grip or with the stand-off brought in to {near:.3f} m")

        verdict.explain(rows[met], "hand_collision", reason)
    verdict.removed = removed
    return verdict


def run_all(h: Hypotheses, ctx: Context) -> tuple[dict[str, Verdict], dict[str, float]]:
    """Every filter but the task filter, on all hypotheses (a disabled one removes nothing).
    The filters that do not depend on where the hand is run first; :func:`clear_hand` then
    moves the hypotheses they keep, and collision tests only those (a removed one stays where
    it was planned: the support verdict listed for it is that of that pose, and collision is
    not listed). Returns the verdicts and each filter's time in ms."""
    s = ctx.settings
    cover = _face_cover(ctx) if (s.occlusion.enabled or s.blocking.enabled) else None
    pose_free = {
        "size": (s.size.enabled, lambda: size(h, ctx)),
        "occlusion": (s.occlusion.enabled, lambda: occlusion(h, ctx, cover)),
        "blocking": (s.blocking.enabled, lambda: blocking(h, ctx, cover)),
        "visibility": (s.visibility.enabled, lambda: visibility(h, ctx)),
        "approach_cone": (s.approach_cone.enabled, lambda: approach_cone(h, ctx)),
    }
    verdicts, ms = {}, {}

    def run(name: str, enabled: bool, filter_) -> None:
        start = time.perf_counter()
        verdicts[name] = filter_() if enabled else Verdict(np.zeros(len(h), dtype=bool))
        ms[name] = (time.perf_counter() - start) * 1e3

    for name, (enabled, filter_) in pose_free.items():
        run(name, enabled, filter_)
    kept = ~np.logical_or.reduce([v.removed for v in verdicts.values()])
    start = time.perf_counter()
    clear_hand(h, ctx, kept)
    moving_ms = (time.perf_counter() - start) * 1e3
    run("support", s.support.enabled, lambda: support(h, ctx))
    ms["support"] += moving_ms  # the support stage's time includes moving hands clear
    run("collision", s.collision.enabled, lambda: collision(h, ctx, kept))
    return {name: verdicts[name] for name in ORDER if name in verdicts}, ms


# --- the task filter, with fallback ------------------------------------------------------------

@dataclass
class Selection:
    """The task filter's answer over every other filter's verdict: ``kept (H,)`` the
    survivors, ``chosen`` the task's box (``order``: the boxes in the criterion's order),
    ``stages`` ``(name, kept, removed)`` in
    :data:`ORDER`, ``blame (H,)`` the filter each removed hypothesis is blamed on ("" for
    survivors), and ``seen`` the hypotheses each filter saw."""

    kept: np.ndarray
    chosen: int
    order: list[int]
    stages: list[tuple[str, int, int]]
    blame: np.ndarray
    seen: dict[str, np.ndarray]


def task(h: Hypotheses, verdicts: dict[str, Verdict], order: list[int],
         every: bool = False) -> Selection:
    """The task filter with fallback: the first box in the criterion's ``order`` whose
    hypotheses survive the other filters is the task's box; counts and blame follow
    :data:`ORDER` (a hypothesis is blamed on the first filter that removes it). With
    ``every`` (the criterion ``any``) every box is the task's: the filter removes nothing, and
    ``chosen`` is the first box in ``order`` that keeps a hypothesis. When no box keeps one,
    either way, the first box's are counted and explained, and the others' blamed on their
    own filters."""
    removed_any = np.logical_or.reduce([v.removed for v in verdicts.values()])
    survivor = next((b for b in order if (~removed_any & (h.box == b)).any()), None)
    chosen = order[0] if survivor is None else survivor
    current = (np.ones(len(h), dtype=bool) if every and survivor is not None
               else h.box == chosen)
    stages = [("task", int(current.sum()), int((~current).sum()))]
    seen = {}
    blame = np.full(len(h), "", dtype=object)
    # Another box's hypotheses are the task's to remove only when the task's box keeps some:
    # when no box does, each is blamed on the filter that removed it, as in the task's box.
    rest = ~current if survivor is None else np.zeros(len(h), dtype=bool)
    blame[~current & ~rest] = "task"
    for name in ORDER[1:]:
        seen[name] = np.flatnonzero(current)
        hit = current & verdicts[name].removed
        blame[hit] = name
        current = current & ~hit
        stages.append((name, int(current.sum()), int(hit.sum())))
        other = rest & verdicts[name].removed
        blame[other] = name
        rest &= ~other
    return Selection(current, chosen, order, stages, blame, seen)


# --- Compiled loops (boxgrasp.compiled) -----------------------------------------------------


@compiled("Tuple((f8[::1], f4[::1]))(f4[:, :, ::1], f4[:, ::1], f4[:, :, ::1], f4[:, :, ::1], "
          "f4[::1], f8[::1], f4[:, ::1], i8[::1], i8[::1], f4[:, ::1], f4[:, ::1], f4, f4, f8)")
def _reach_kernel(axes, shift, parts, sizes, opening, advance, points, order, starts, low,
                  high, pad, finger, stop_short):  # pragma: no cover - compiled; _reach_points
    """For each hand ``r`` (in ``order``, a group of them at a time, each group looking at
    the points within its bounds ``low``..``high``): each point in its frame (``axes[r]``'s
    columns x, y = closing, z = approach; the stand-off at ``shift[r]`` in it), in float32.
    The palm (part 0, centred on x and y) and the fingers (part 1, centred on x, mirrored in
    y) stop at the nearest point ahead of them within their cross-section: the advance is at
    most ``stop_short`` before it; a hand with a point in its palm or a finger at the
    stand-off does not come in (advance -inf). At that advance, the material between the
    fingers (within
    the pad's half width ``pad`` across, the half opening along the closing, from the tips a
    finger length back) begins at its third-nearest point (past two stray points; inf:
    fewer than three)."""
    total = points.shape[0]
    out = advance.copy()
    third = np.full(axes.shape[0], np.inf, dtype=np.float32)
    near = np.empty((total, 3), dtype=np.float32)
    z = np.empty(total, dtype=np.float32)
    ax = np.empty(total, dtype=np.float32)
    ay = np.empty(total, dtype=np.float32)
    inf = np.float32(np.inf)
    for g in range(len(starts) - 1):
        found = 0
        for m in range(total):  # the points within the group's bounds, in order
            inside = True
            for k in range(3):
                inside &= low[g, k] <= points[m, k] <= high[g, k]
            if inside:
                for k in range(3):
                    near[found, k] = points[m, k]
                found += 1
        for i in range(starts[g], starts[g + 1]):
            r = order[i]
            # This hand's numbers as scalars (the stores below might alias its arrays).
            a00, a10, a20, s0 = axes[r, 0, 0], axes[r, 1, 0], axes[r, 2, 0], shift[r, 0]
            a01, a11, a21, s1 = axes[r, 0, 1], axes[r, 1, 1], axes[r, 2, 1], shift[r, 1]
            a02, a12, a22, s2 = axes[r, 0, 2], axes[r, 1, 2], axes[r, 2, 2], shift[r, 2]
            palm_x, palm_y = sizes[r, 0, 0], sizes[r, 0, 1]
            palm_z = parts[r, 0, 2] - sizes[r, 0, 2]
            finger_x, finger_y, finger_c = sizes[r, 1, 0], sizes[r, 1, 1], parts[r, 1, 1]
            finger_z = parts[r, 1, 2] - sizes[r, 1, 2]
            nearest_palm, nearest_finger = inf, inf
            for m in range(found):
                p0, p1, p2 = near[m, 0], near[m, 1], near[m, 2]
                x = abs(a00 * p0 + a10 * p1 + a20 * p2 - s0)
                y = abs(a01 * p0 + a11 * p1 + a21 * p2 - s1)
                zm = a02 * p0 + a12 * p1 + a22 * p2 - s2
                ax[m], ay[m], z[m] = x, y, zm
                if x <= palm_x and y <= palm_y and zm >= palm_z:
                    nearest_palm = min(nearest_palm, zm)
                if x <= finger_x and abs(y - finger_c) <= finger_y and zm >= finger_z:
                    nearest_finger = min(nearest_finger, zm)
            # The gap of the nearest point ahead to each part's front (float32, as the points).
            gap = min(np.float64(nearest_palm - (parts[r, 0, 2] + sizes[r, 0, 2])),
                      np.float64(nearest_finger - (parts[r, 1, 2] + sizes[r, 1, 2])))
            if gap < 0.0:  # a point in a part at the stand-off: no coming in from there
                out[r] = -np.inf
                continue
            out[r] = min(out[r], gap - stop_short)
            tips = np.float32(out[r])
            back = tips - finger
            half_open = opening[r]
            first, second, last = inf, inf, inf  # the three nearest between the fingers
            for m in range(found):
                zm = z[m]
                if ax[m] <= pad and ay[m] <= half_open and zm <= tips and zm >= back:
                    if zm < first:
                        first, second, last = zm, first, second
                    elif zm < second:
                        second, last = zm, second
                    elif zm < last:
                        last = zm
            third[r] = last
    return out, third
