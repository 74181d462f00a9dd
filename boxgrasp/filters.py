"""Heuristic selection of grasp hypotheses (Huebner & Kragic, IROS 2008, Section III-A to III-C,
and beyond the paper: the support plane, an approach cone and hand collisions).

Every filter is independent: it looks at all hypotheses and returns a :class:`Verdict` — which
ones it removes, a machine code for each, and a sentence with the numbers that decided it. The
pipeline (:func:`select`) then applies them in :data:`ORDER`; a removed hypothesis is blamed on
the first filter in that order that removes it, and the later ones are listed as ``also``.

The order is that of the paper's worked example (Section IV-C: "72 hypotheses → 24 after task →
12 after occlusion/blocking → 8 after visibility"): task, size, occlusion, blocking, visibility,
then ours.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from boxgrasp.box import FACE_NAMES, Box
from boxgrasp.errors import InputError
from boxgrasp.hypotheses import Hypotheses
from boxgrasp.schema import Filters, Hand

ORDER = ("task", "size", "occlusion", "blocking", "visibility", "support", "approach_cone",
         "collision")
#: Samples per side of the grid a face is tested for cover with (occlusion).
FACE_SAMPLES = 7


@dataclass
class Verdict:
    """What one filter says: ``removed (H,)`` bool, and for each removed hypothesis its code and
    reason. ``detail`` carries numbers for the explanation when nothing is left."""

    removed: np.ndarray
    codes: dict[int, str] = field(default_factory=dict)
    reasons: dict[int, str] = field(default_factory=dict)
    detail: dict = field(default_factory=dict)


@dataclass
class Context:
    """Everything the filters look at besides the hypotheses."""

    boxes: list[Box]
    hand: Hand
    settings: Filters
    viewpoint: np.ndarray
    up: np.ndarray | None
    support_height: float | None
    obstacles: list[Box]  # other objects' boxes


# --- task -> box -------------------------------------------------------------------------------

def order_boxes(criterion: str | int, boxes: Sequence[Box], centroid: np.ndarray,
                viewpoint: np.ndarray, up: np.ndarray | None) -> list[int]:
    """Box indices ordered by a task's criterion (best first), so a plan can fall back to the
    next box. ``outermost``/``innermost``: distance of the box centre from the object's
    centroid; ``top``/``bottom``: height of the centre along ``up`` (required);
    ``nearest``: distance of the centre from the viewpoint; an int: that box, then the rest."""
    count = len(boxes)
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
        distance = np.linalg.norm(centers - centroid, axis=1)
        key = -distance if criterion == "outermost" else distance
    elif criterion == "nearest":
        key = np.linalg.norm(centers - viewpoint, axis=1)
    elif criterion in ("largest", "smallest"):
        key = -volume if criterion == "largest" else volume
    else:
        raise InputError(f"unknown box criterion {criterion!r}", field="box", code="unknown_value")
    return [int(i) for i in np.lexsort((np.arange(count), key))]


# --- the filters -------------------------------------------------------------------------------

def size(h: Hypotheses, ctx: Context) -> Verdict:
    """The opening the face needs along the closing direction, plus clearance, must lie within
    the hand's range."""
    clearance = ctx.settings.size.clearance
    need = h.width + 2 * clearance
    wide = need > ctx.hand.max_opening
    narrow = h.width < ctx.hand.min_opening
    verdict = Verdict(wide | narrow, detail={"smallest_need": float(need.min()) if len(h) else 0})
    for i in np.flatnonzero(wide):
        verdict.codes[i] = "too_wide"
        verdict.reasons[i] = (f"face extent {h.width[i]:.3f} m along closing (+{2 * clearance:.3f}"
                              f" m clearance) exceeds max opening {ctx.hand.max_opening:.3f} m")
    for i in np.flatnonzero(narrow & ~wide):
        verdict.codes[i] = "too_narrow"
        verdict.reasons[i] = (f"face extent {h.width[i]:.3f} m along closing is below min "
                              f"opening {ctx.hand.min_opening:.3f} m")
    return verdict


def _face_cover(ctx: Context) -> np.ndarray:
    """Fraction ``(B, 6)`` of each face covered by another box (or an obstacle): the share of a
    grid of sample points on the face that lie inside another box grown by the tolerance."""
    boxes, tolerance = ctx.boxes, ctx.settings.occlusion.tolerance
    others = boxes + ctx.obstacles
    n = FACE_SAMPLES
    s = (np.arange(n) + 0.5) / n - 0.5
    u, v = (a.ravel() for a in np.meshgrid(s, s, indexing="ij"))
    cover = np.zeros((len(boxes), 6))
    if len(others) < 2:
        return cover
    centers = np.array([b.center for b in others])
    rotations = np.array([b.rotation for b in others])
    limits = np.array([b.half_extents for b in others]) + tolerance
    for b, box in enumerate(boxes):
        samples = []
        for face in box.faces:
            points = (face.center + np.outer(u * face.lengths[0], face.edges[0])
                      + np.outer(v * face.lengths[1], face.edges[1]))
            samples.append(points)
        points = np.concatenate(samples)  # (6 n², 3)
        local = np.einsum("kji,pkj->pki", rotations, points[:, None, :] - centers[None])
        inside = (np.abs(local) <= limits[None]).all(axis=2)  # (6 n², K)
        inside[:, b] = False  # a box does not cover itself
        cover[b] = inside.any(axis=1).reshape(6, n * n).mean(axis=1)
    return cover


def occlusion(h: Hypotheses, ctx: Context, cover: np.ndarray) -> Verdict:
    """A face covered by another box (touching or inside it) cannot be approached: all four of
    its hypotheses go (paper III-C: the duck head's bottom face)."""
    limit = ctx.settings.occlusion.max_covered
    covered = cover[h.box, h.face]
    verdict = Verdict(covered > limit, detail={"least_cover": float(covered.min()) if len(h)
                                               else 0.0, "limit": limit})
    for i in np.flatnonzero(verdict.removed):
        verdict.codes[i] = "face_occluded"
        verdict.reasons[i] = (f"face {FACE_NAMES[h.face[i]]} of box {h.box[i]} is "
                              f"{covered[i]:.0%} covered by another box (limit {limit:.0%})")
    return verdict


def blocking(h: Hypotheses, ctx: Context, cover: np.ndarray) -> Verdict:
    """The faces the fingers would touch in this orientation must not be covered (III-C)."""
    limit = ctx.settings.occlusion.max_covered
    contact_cover = cover[h.box[:, None], h.contact]  # (H, 2)
    blocked = (contact_cover > limit).any(axis=1)
    verdict = Verdict(blocked)
    for i in np.flatnonzero(blocked):
        j = int(np.argmax(contact_cover[i]))
        verdict.codes[i] = "fingers_blocked"
        verdict.reasons[i] = (f"a finger would touch face {FACE_NAMES[h.contact[i, j]]} of box "
                              f"{h.box[i]}, {contact_cover[i, j]:.0%} covered by another box")
    return verdict


def visibility(h: Hypotheses, ctx: Context) -> Verdict:
    """The face must be turned towards the camera (and the end effector's viewpoint, if given):
    a face the camera did not see is a guess (paper III-B)."""
    settings = ctx.settings.visibility
    normal = -h.approach
    views = [("camera", ctx.viewpoint)]
    if settings.effector_viewpoint is not None:
        views.append(("end effector", np.asarray(settings.effector_viewpoint, float)))
    removed = np.zeros(len(h), dtype=bool)
    verdict = Verdict(removed)
    best = -1.0
    for name, point in views:
        ray = point - h.target
        cos = np.einsum("ij,ij->i", normal, ray) / np.maximum(np.linalg.norm(ray, axis=1), 1e-12)
        best = max(best, float(cos.max()) if len(h) else -1.0)
        away = (cos <= settings.min_cos) & ~removed
        for i in np.flatnonzero(away):
            verdict.codes[i] = "face_not_visible"
            verdict.reasons[i] = (
                f"face {FACE_NAMES[h.face[i]]} of box {h.box[i]} is turned away from the {name}"
                f" ({np.degrees(np.arccos(np.clip(cos[i], -1, 1))):.0f}° between its normal and"
                f" the view ray; visible below {np.degrees(np.arccos(settings.min_cos)):.0f}°)")
        removed |= away
    verdict.removed = removed
    verdict.detail = {"best_cos": best, "min_cos": settings.min_cos}
    return verdict


def _finger_boxes(h: Hypotheses, hand: Hand, clearance: float) -> tuple[np.ndarray, ...]:
    """Centres ``(H, 3, 3)``, half extents ``(H, 3, 3)`` and rotations ``(H, 3, 3, 3)`` of the
    palm and the two fingers (parts on axis 1), fingers opened ``clearance`` beyond the width."""
    y, z = h.rotation[:, :, 1], h.rotation[:, :, 2]
    w = hand.finger_width
    offset = (h.width / 2 + clearance + w / 2)[:, None]
    finger_center = h.position - z * (hand.finger_length / 2)
    palm_center = h.position - z * (hand.finger_length + hand.palm_depth / 2)
    centers = np.stack([palm_center, finger_center + y * offset, finger_center - y * offset],
                       axis=1)
    finger = [w / 2, w / 2, hand.finger_length / 2]
    palm = [w, hand.palm_width / 2, hand.palm_depth / 2]
    half = np.broadcast_to(np.array([palm, finger, finger]), (len(h), 3, 3)).copy()
    rotations = np.broadcast_to(h.rotation[:, None], (len(h), 3, 3, 3))
    return centers, half, rotations


def support(h: Hypotheses, ctx: Context) -> Verdict:
    """With ``up`` known: no approach from below the support plane, and no fingertip below it
    (the paper's hand would go into the table)."""
    removed = np.zeros(len(h), dtype=bool)
    verdict = Verdict(removed)
    if ctx.up is None or ctx.support_height is None:
        return verdict
    settings = ctx.settings.support
    upward = h.approach @ ctx.up
    below = upward > settings.max_upward_cos
    centers, half, rotations = _finger_boxes(h, ctx.hand, ctx.settings.size.clearance)
    # Lowest point of each finger box along up: centre minus its support radius.
    radius = np.einsum("hpj,hpj->hp", np.abs(np.einsum("hpij,i->hpj", rotations, ctx.up)), half)
    lowest = (np.einsum("hpi,i->hp", centers, ctx.up) - radius)[:, 1:].min(axis=1)
    floor = ctx.support_height + settings.clearance
    deep = lowest < floor
    for i in np.flatnonzero(below):
        verdict.codes[i] = "approach_from_below"
        degrees = np.degrees(np.arcsin(np.clip(upward[i], -1, 1)))
        verdict.reasons[i] = (f"approach points {degrees:.0f}° upward, from below the support "
                              "plane")
    for i in np.flatnonzero(deep & ~below):
        verdict.codes[i] = "fingers_below_support"
        verdict.reasons[i] = (f"a fingertip would reach {floor - lowest[i]:.3f} m below the support"
                              f" plane (+{settings.clearance:.3f} m clearance)")
    verdict.removed = below | deep
    verdict.detail = {"highest_margin": float((lowest - floor)[~below].max())
                      if (~below).any() else None}
    return verdict


def approach_cone(h: Hypotheses, ctx: Context) -> Verdict:
    """Optional: only approaches within ``max_angle_deg`` of a direction (default: top-down)."""
    settings = ctx.settings.approach_cone
    removed = np.zeros(len(h), dtype=bool)
    verdict = Verdict(removed)
    if not settings.enabled:
        return verdict
    if settings.direction is not None:
        axis = np.asarray(settings.direction, float)
    elif ctx.up is not None:
        axis = -ctx.up
    else:
        raise InputError("the approach cone needs a direction or `up`",
                         field="filters.approach_cone.direction", code="missing")
    axis = axis / np.linalg.norm(axis)
    angle = np.degrees(np.arccos(np.clip(h.approach @ axis, -1, 1)))
    verdict.removed = angle > settings.max_angle_deg
    verdict.detail = {"closest_deg": float(angle.min()) if len(h) else None,
                      "max_deg": settings.max_angle_deg}
    for i in np.flatnonzero(verdict.removed):
        verdict.codes[i] = "outside_approach_cone"
        verdict.reasons[i] = (f"approach is {angle[i]:.0f}° from the allowed direction "
                              f"(cone {settings.max_angle_deg:.0f}°)")
    return verdict


def _obb_overlap(ca, ha, ra, cb, hb, rb) -> np.ndarray:
    """Separating-axis test of box pairs: centres ``(..., 3)``, half extents ``(..., 3)``,
    rotations ``(..., 3, 3)`` (columns = axes), broadcast together. True where they intersect."""
    rel = np.einsum("...ji,...jk->...ik", ra, rb)  # B's axes in A's frame
    t = np.einsum("...ji,...j->...i", ra, cb - ca)  # B's centre in A's frame
    absr = np.abs(rel) + 1e-9
    sep = (np.abs(t) > ha + np.einsum("...ij,...j->...i", absr, hb)).any(axis=-1)
    tb = np.einsum("...ji,...j->...i", rel, t)
    sep |= (np.abs(tb) > np.einsum("...ji,...j->...i", absr, ha) + hb).any(axis=-1)
    for i in range(3):
        for j in range(3):
            i1, i2 = (i + 1) % 3, (i + 2) % 3
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            lhs = np.abs(t[..., i2] * rel[..., i1, j] - t[..., i1] * rel[..., i2, j])
            rhs = (ha[..., i1] * absr[..., i2, j] + ha[..., i2] * absr[..., i1, j]
                   + hb[..., j1] * absr[..., i, j2] + hb[..., j2] * absr[..., i, j1])
            sep |= lhs > rhs
    return ~sep


def collision(h: Hypotheses, ctx: Context) -> Verdict:
    """The hand at the grasp (palm and fingers as boxes, fingers opened past the width) must not
    intersect the object's other boxes or other objects' boxes."""
    removed = np.zeros(len(h), dtype=bool)
    verdict = Verdict(removed)
    others = ctx.boxes + ctx.obstacles
    if not others or not len(h):
        return verdict
    clearance = ctx.settings.collision.clearance
    centers, half, rotations = _finger_boxes(h, ctx.hand, ctx.settings.size.clearance)
    oc = np.array([b.center for b in others])
    oh = np.array([b.half_extents for b in others]) + clearance
    orot = np.array([b.rotation for b in others])
    hit = _obb_overlap(centers[:, :, None], half[:, :, None], rotations[:, :, None],
                       oc[None, None], oh[None, None], orot[None, None])  # (H, 3, K)
    own = np.zeros((len(h), len(others)), dtype=bool)
    own[np.arange(len(h)), h.box] = True  # the target box is what the hand is meant to touch
    hit[:, 1:, :] &= ~own[:, None, :]
    hit[:, 0, :] &= ~own  # the palm stays outside the target face by construction
    names = ("palm", "a finger", "a finger")
    for i in np.flatnonzero(hit.any(axis=(1, 2))):
        part, k = np.argwhere(hit[i])[0]
        what = f"box {k}" if k < len(ctx.boxes) else f"scene box {k - len(ctx.boxes)}"
        verdict.codes[i] = "hand_collision"
        verdict.reasons[i] = f"{names[part]} would intersect {what} at the grasp pose"
    verdict.removed = hit.any(axis=(1, 2))
    return verdict


def run_all(h: Hypotheses, ctx: Context) -> tuple[dict[str, Verdict], dict[str, float]]:
    """Every filter but the task filter, on all hypotheses (a disabled one removes nothing).
    Returns the verdicts and each filter's time in ms."""
    s = ctx.settings
    cover = _face_cover(ctx) if (s.occlusion.enabled or s.blocking.enabled) else None
    filters = {
        "size": (s.size.enabled, lambda: size(h, ctx)),
        "occlusion": (s.occlusion.enabled, lambda: occlusion(h, ctx, cover)),
        "blocking": (s.blocking.enabled, lambda: blocking(h, ctx, cover)),
        "visibility": (s.visibility.enabled, lambda: visibility(h, ctx)),
        "support": (s.support.enabled, lambda: support(h, ctx)),
        "approach_cone": (s.approach_cone.enabled, lambda: approach_cone(h, ctx)),
        "collision": (s.collision.enabled, lambda: collision(h, ctx)),
    }
    verdicts, ms = {}, {}
    for name, (enabled, run) in filters.items():
        start = time.perf_counter()
        verdicts[name] = run() if enabled else Verdict(np.zeros(len(h), dtype=bool))
        ms[name] = (time.perf_counter() - start) * 1e3
    return verdicts, ms
