"""Steps 5 and 6 of the method: projection grids, the learned quality and the ranking
(Huebner & Kragic, IROS 2008, Section III-D).

The hypotheses the heuristic filters keep get their boxes' 15 × 15 projection grids
(:mod:`boxgrasp.projection`) and the shipped network's scores (:func:`boxgrasp.quality.shipped`),
box by box in the task's order until one box keeps a hypothesis past the **quality** filter:
as in the paper, a predicted force-closure probability under 0.5 removes it. When that leaves
no box anything, the task's first box answers below the threshold and the plan says so
(``filters.quality.fallback``, on by default: a robot needs an answer; off, the paper's rule
gives an empty plan; ``Plan.quality_rule`` says which answered). The
survivors are ranked by the predicted lift-and-shake ``success`` (the paper's ``vol`` on
request, ``rank_by``); for a parallel jaw a backup pre-grasp ranks no higher than its pincher
twin (``pincher_first``), one whose fingers would close on a flank that narrows across their
pads comes after those that would not (``taper_last``, :func:`pad_taper`), so does one whose
pads would close on a ridge the object narrows behind towards the palm (``flare_last``,
:func:`pad_flare`), and a pre-grasp's 180° twin comes after every distinct one
(``twins_last``).

The paper's network reads one face of one box (its grid and dimensions); a part's grasp also
depends on where it sits on the whole object (a blob held by one arm's tip, a grasp far from
the centroid, a low side grasp). Every plan computes :data:`CONTEXT` for the scored
hypotheses; a model trained with them (``train --context``) reads them after the 228.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from boxgrasp.compiled import compiled
from boxgrasp.decompose import Part
from boxgrasp.errors import InputError
from boxgrasp.filters import Context, Verdict
from boxgrasp.hypotheses import Hypotheses
from boxgrasp.mvbb import cross
from boxgrasp.points import column_max, column_mean, column_min, pick, row_norm
from boxgrasp.projection import CELLS, EMPTY, face_grids, features
from boxgrasp.quality import QualityModel, shipped, taught_with
from boxgrasp.schema import TAPER_LIMIT, HandType, PlanRequest

GEOMETRIC_VERSION = "geometric-1"


def model_version(hand: str = "parallel_jaw") -> str:
    """The version of the ranking model a plan for ``hand`` (a hand type) uses by default."""
    return version(shipped(hand))


def model_versions(hand: str = "parallel_jaw") -> dict[str, str]:
    """The model a plan for ``hand`` uses, and the hand whose grasps taught it (a hand with no
    model of its own borrows the parallel jaw's: ``model_taught_with`` says so)."""
    return {"model": model_version(hand), "model_taught_with": taught_with(hand) or "none"}


def version(model: QualityModel | None) -> str:
    return model.version if model is not None else GEOMETRIC_VERSION


#: What a hypothesis's feature rows do not show (the grid sees one face of one box): where the
#: grasp sits on the whole object, for models trained with them (``train --context``). In
#: metres, in the hand's frame: the object's centroid from the grasp position along the
#: approach (signed: + is deeper), across the closing direction and along it (unsigned: a
#: parallel jaw's 180° twin is the same grasp); the grasp target's height over the support;
#: the approach's cosine with ``up``; the material the fingers close on at the pose the hand
#: reaches (:attr:`~boxgrasp.filters.Context.grip`); the whole object's extents, largest first;
#: 1 where the hypothesis's box is an edge part cut from another box (a rim or an edge band,
#: :attr:`~boxgrasp.schema.BoxOut.parent`), else 0; for a parallel jaw, how fast the object
#: narrows across the finger pads (:func:`pad_taper`; 0 for other hands). New entries go
#: last: a model reads its own by name (:meth:`~boxgrasp.quality.QualityModel.inputs`), so
#: one trained with fewer reads a newer planner's rows.
CONTEXT = ("centroid_along", "centroid_side", "centroid_closing", "height", "approach_up",
           "grip", "object_0", "object_1", "object_2", "edge_part", "taper")


def context_features(h: Hypotheses, which: np.ndarray, ctx: Context) -> np.ndarray:
    """:data:`CONTEXT` rows ``(len(which), len(CONTEXT))`` for the hypotheses ``which``."""
    which = np.asarray(which, int)
    points = ctx.points if ctx.points is not None and len(ctx.points) else np.array(
        [b.center for b in ctx.boxes])
    centroid = column_mean(points)
    offset = centroid - h.position[which]
    approach, closing = h.approach[which], h.closing[which]
    side = cross(approach, closing)  # np.cross's arithmetic, without its overhead
    up = ctx.up if ctx.up is not None else np.array([0.0, 0.0, 1.0])
    support = ctx.support_height if ctx.support_height is not None else float(
        (points @ up).min())
    grip = (np.zeros(len(which)) if ctx.grip is None
            else np.nan_to_num(ctx.grip[which], nan=0.0))
    whole = (ctx.boxes[ctx.whole].extents if ctx.whole is not None
             else column_max(points) - column_min(points))
    extents = np.broadcast_to(np.sort(np.asarray(whole, float))[::-1], (len(which), 3))
    edge = (np.zeros(len(which)) if ctx.parents is None
            else (np.asarray(ctx.parents)[h.box[which]] >= 0).astype(float))
    taper = (pad_taper(h, which, ctx.points, ctx.hand)
             if ctx.hand.type == HandType.parallel_jaw and ctx.points is not None
             and len(ctx.points) else np.zeros(len(which)))
    return np.column_stack([
        np.einsum("ij,ij->i", offset, approach),
        np.abs(np.einsum("ij,ij->i", offset, side)),
        np.abs(np.einsum("ij,ij->i", offset, closing)),
        h.target[which] @ up - support,
        approach @ up,
        grip,
        extents,
        edge,
        taper,
    ])


@dataclass
class Scored:
    """What the learned step knows of the hypotheses it scored: their indices
    (``candidates``), feature rows and scores in that order, each box's grids, the boxes the
    fallback relaxed the threshold for (None: it did not), the model and its time."""

    model: QualityModel | None
    candidates: np.ndarray
    rows: np.ndarray
    learned: dict[str, np.ndarray]
    grids: dict[int, np.ndarray] = field(default_factory=dict)
    #: :data:`CONTEXT` rows of the candidates (computed for every plan: the teacher stores
    #: them, and a model trained with them reads them).
    context: np.ndarray = field(default_factory=lambda: np.zeros((0, len(CONTEXT))))
    relaxed: list[int] | None = None
    ms: float = 0.0

    def position(self, count: int) -> np.ndarray:
        """``(count,)``: each hypothesis's row among the candidates, -1 where it has none."""
        at = np.full(count, -1)
        at[self.candidates] = np.arange(len(self.candidates))
        return at


def score(h: Hypotheses, verdicts: dict[str, Verdict], order: list[int], parts: list[Part],
          points: np.ndarray, request: PlanRequest, ctx: Context, every: bool = False
          ) -> Scored:
    """Grids, features and learned scores of the hypotheses no filter removed, box by box in
    the task's ``order`` until one keeps a hypothesis past the quality filter (the task falls
    back to the next box when that filter empties the first; later boxes are not needed) —
    every box with ``every`` (the criterion ``any``), whose grasps are ranked together. When
    no scored hypothesis passes the threshold, the fallback lets the first box's through
    (every box's with ``every``). Adds the ``quality`` verdict to ``verdicts``."""
    kept = ~np.logical_or.reduce([v.removed for v in verdicts.values()])
    model = model_of(request)
    verdict = verdicts["quality"] = Verdict(np.zeros(len(h), dtype=bool))
    # The scores by name arrive with the first box scored; with none, the model's names with
    # no rows (one network pass on nothing, some 0.2 ms, only then).
    scored = Scored(model, np.zeros(0, int), np.zeros((0, request.projection_cells ** 2 + 3)),
                    {})
    boxes = [part.box for part in parts]
    members = {b: np.flatnonzero(kept & (h.box == b)) for b in order}
    pending = [b for b in order if len(members[b])]
    # ``every`` scores every box in one pass (one call of the context and the model for all);
    # otherwise box by box, until one keeps a hypothesis.
    for group in [pending] if every and pending else [[b] for b in pending]:
        for b in group:
            scored.grids[b] = face_grids(boxes[b], pick(points, parts[b].indices),
                                         request.projection_cells)
        which = np.concatenate([members[b] for b in group])
        block = features(h, which, scored.grids, boxes)
        start = time.perf_counter()
        around = context_features(h, which, ctx)
        learned = _learned(model, block, around, which, verdict, request, h.preshape[which])
        scored.ms += (time.perf_counter() - start) * 1e3
        scored.candidates = np.concatenate([scored.candidates, which])
        scored.rows = np.concatenate([scored.rows, block])
        scored.context = np.concatenate([scored.context, around])
        scored.learned = learned if not scored.learned else {
            k: np.concatenate([v, learned[k]]) for k, v in scored.learned.items()}
        if not every and not verdict.removed[which].all():
            break
    if not len(scored.candidates):
        scored.learned = _learned(model, scored.rows, scored.context, scored.candidates, verdict,
                                  request, h.preshape[:0])
    if (request.filters.quality.fallback and len(scored.candidates)
            and verdict.removed[scored.candidates].all()):
        # The first box the heuristics keep, or every box they keep.
        relaxed = scored.candidates if every else scored.candidates[
            h.box[scored.candidates] == h.box[scored.candidates[0]]]
        scored.relaxed = sorted(set(h.box[relaxed].tolist()), key=order.index)
        verdict.removed[relaxed] = False
    return scored


def model_of(request: PlanRequest) -> QualityModel | None:
    """The learned model a request's plan is ranked with: the one shipped for its hand,
    when the projection grids are the size it reads."""
    return shipped(request.hand.type) if request.projection_cells == CELLS else None


def _learned(model: QualityModel | None, rows: np.ndarray, around: np.ndarray,
             which: np.ndarray, verdict: Verdict, request: PlanRequest, preshape: np.ndarray
             ) -> dict[str, np.ndarray]:
    """The model's scores of the hypotheses ``which`` (feature ``rows``, :data:`CONTEXT`
    rows ``around``, read by a model trained with them; each row its hypothesis's
    ``preshape``); the quality filter's
    ``verdict`` marks those whose force closure is below the threshold, where the box's
    dimensions lie within the model's training data (``in_domain``)."""
    if model is None:
        return {}
    learned = model.predict(rows, preshape, context=around, names=CONTEXT)
    known = model.in_domain(rows)
    learned["in_domain"] = known.astype(float)
    settings = request.filters.quality
    if settings.enabled:
        # The model judges only boxes like those it was trained on; elsewhere it would guess.
        closure = learned["force_closure"]
        low = (closure < settings.min_force_closure) & known
        verdict.removed[which[low]] = True
        value = dict(zip(which[low].tolist(), closure[low], strict=True))
        verdict.explain(which[low], "low_force_closure", lambda i: (
            f"predicted force-closure probability {value[i]:.2f} is below "
            f"{settings.min_force_closure:.2f}"))
    return learned


@dataclass
class Ranked:
    """The survivors in rank order: hypothesis indices ``(R,)``, their scores by name, their
    feature rows ``(R, F)``."""

    hypotheses: np.ndarray
    scores: dict[str, np.ndarray]
    rows: np.ndarray
    context: np.ndarray


def rank(h: Hypotheses, survivors: np.ndarray, scored: Scored, ctx: Context,
         request: PlanRequest) -> Ranked:
    """The ``survivors`` (hypothesis indices, all scored) ranked by ``rank_by`` (default: the
    model's vol, or the geometric score without a model), twins last for a parallel jaw, cut
    to ``max_results``."""
    at = scored.position(len(h))[survivors]
    scores = geometric_scores(h, survivors, scored.grids, ctx)
    scores.update({k: v[at] for k, v in scored.learned.items()})
    model = scored.model
    # The lift-and-shake success where the model predicts it (what a robot wants held; on
    # the household validation scenes its first choice beat a random offered hypothesis,
    # vol's did not clearly), else the paper's vol, else the geometric score.
    key = str(request.rank_by) if request.rank_by else (
        "success" if "success" in scores else "vol" if model else "geometric")
    if key not in scores:
        why = ("no model is shipped" if model is None and request.projection_cells == CELLS
               else f"the model reads {CELLS}x{CELLS} grids" if model is None
               else f"the model {model.version} has no {key} output")
        raise InputError(f"rank_by {key!r} needs the learned model: {why}", field="rank_by",
                         code="unavailable")
    jaw = request.hand.type == HandType.parallel_jaw
    twins = pincher_twins(h, survivors) if jaw else None
    order = (pincher_first(h, survivors, scores[key], twins) if jaw and request.pincher_first
             else None)
    best = np.argsort(-scores[key], kind="stable") if order is None else order
    if jaw and ctx.points is not None and len(ctx.points):
        scores["taper"] = scored.context[at, CONTEXT.index("taper")]
        steep = np.zeros(len(survivors), dtype=bool)
        if request.taper_last:
            steep |= scores["taper"] > TAPER_LIMIT
        scores["flare"], contact = pad_flare(h, survivors, ctx.points, ctx.hand)
        if request.flare_last:
            steep |= (scores["flare"] > TAPER_LIMIT) & (contact <= FLARE_BIN + 1e-9)
        if steep.any():
            # A backup closes on the flank its pincher twin would (the same line, deeper):
            # it goes last when its twin does, and stays no higher than the twin.
            which, twin = twins
            steep[which] |= steep[twin]
            best = np.concatenate([best[~steep[best]], best[steep[best]]])
    if request.twins_last and jaw:
        best = twins_last(h, survivors, best)
    best = best[: request.max_results]
    return Ranked(survivors[best], {k: v[best] for k, v in scores.items()},
                  scored.rows[at[best]], scored.context[at[best]])


def pincher_first(h: Hypotheses, survivors: np.ndarray, key: np.ndarray,
                  twins: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray | None:
    """The ``survivors``' ranking (positions, best first) by ``key (S,)``, each backup
    pre-grasp whose pincher twin (the same box, face and orientation) also survives ranked by
    the lower of the two keys and, at equal keys, after the twin; None where no backup has a
    surviving twin. The teacher executed both pre-shapes of 16,440 hypotheses: the backup
    held where the pincher did not in 1.3 %, the pincher where the backup did not in 9.8 %
    (``bench/results/household.md``, "The pincher before its backup twin"). ``twins``:
    :func:`pincher_twins` of the survivors, where the caller has them."""
    which, twin = pincher_twins(h, survivors) if twins is None else twins
    if not len(which):
        return None
    lowered = np.asarray(key, float).copy()
    lowered[which] = np.minimum(lowered[which], lowered[twin])
    backup = h.preshape[survivors] == "backup"
    return np.lexsort((backup, -lowered))  # by key, then pincher first; stable otherwise


def pincher_twins(h: Hypotheses, survivors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The backups among ``survivors`` whose pincher twin (the same box, face and
    orientation) also survives, and those twins: positions in ``survivors``, ``(P,)`` each."""
    preshape = h.preshape[survivors]
    backup, pincher = preshape == "backup", preshape == "pincher"
    if not backup.any() or not pincher.any():
        return np.zeros(0, int), np.zeros(0, int)
    pose = (h.box[survivors] * 6 + h.face[survivors]) * 4 + h.orientation[survivors]
    twins = np.flatnonzero(pincher)[np.argsort(pose[pincher], kind="stable")]
    found = np.minimum(np.searchsorted(pose[twins], pose[backup]), len(twins) - 1)
    paired = pose[twins[found]] == pose[backup]
    return np.flatnonzero(backup)[paired], twins[found[paired]]


#: :func:`pad_taper`'s bins: 5 across the pad (centres a quarter of its width apart, from one
#: edge to the other) in 3 bands along the fingers, as fractions of the finger length from
#: the fingertips (+: beyond them) back to the palm.
TAPER_BANDS = (0.1, -0.3, -0.6, -1.0)


def pad_taper(h: Hypotheses, which: np.ndarray, points: np.ndarray, hand) -> np.ndarray:
    """``(len(which),)``: how fast the object narrows across each parallel-jaw hypothesis's
    finger pads, at the pose the hand reaches. The object's ``points`` between the open
    fingers (within the opening along the closing direction, from a tenth of a finger length
    beyond the fingertips back to the palm) are binned across the pads
    (:data:`TAPER_BANDS`); in each band along the fingers, the width they span along the
    closing direction is fitted as a line across the pad, and the steepest band's slope
    (metres of width per metre across; 0 with fewer than two bins holding points) is the
    taper. Two flat pads closing on a flank that narrows across them push the object along
    it with a force that grows with this slope: past about twice the friction coefficient
    it squeezes out between the fingers, as a pinched seed does."""
    which = np.asarray(which, int)
    if not len(which):
        return np.zeros(0)
    return _taper_kernel(np.ascontiguousarray(h.rotation[which], dtype=np.float32),
                         np.ascontiguousarray(h.position[which], dtype=np.float32),
                         (h.opening[which] / 2).astype(np.float32),
                         np.ascontiguousarray(points, dtype=np.float32),
                         np.float32(hand.finger_width), np.float32(hand.finger_length),
                         np.asarray(TAPER_BANDS, dtype=np.float32))


@compiled("f8[::1](f4[:, :, ::1], f4[:, ::1], f4[::1], f4[:, ::1], f4, f4, f4[::1])")
def _taper_kernel(axes, position, half_open, points, pad, finger, bands
                  ):  # pragma: no cover - compiled; pad_taper
    """:func:`pad_taper` for hands at ``axes (R, 3, 3)`` (columns x across the pads, y the
    closing direction, z the approach) and TCP ``position (R, 3)``, opened ``2 * half_open``;
    the pads ``pad`` wide, the fingers ``finger`` long. A 180° twin (x and y turned over at
    the same pose: the same pads) is measured once. Each hand looks only at the points within
    the world bounds of its pad region, and all of them only at those within the bounds of
    every region."""
    count, total, depth = axes.shape[0], points.shape[0], len(bands) - 1
    out = np.zeros(count)
    same = np.arange(count)  # the first hand with the same pads
    for r in range(count):
        for q in range(r):
            if same[q] != q:
                continue
            alike = abs(half_open[r] - half_open[q]) <= 1e-7
            parallel = np.float32(0.0)
            for i in range(3):
                alike &= abs(position[r, i] - position[q, i]) <= 1e-7
                alike &= abs(axes[r, i, 2] - axes[q, i, 2]) <= 1e-6
                parallel += axes[r, i, 1] * axes[q, i, 1]
            if alike and abs(parallel) >= 1 - 1e-6:
                same[r] = q
                break
    # Each region's bounds: the box (across, along the closing, along the approach) around
    # the pads, in the world.
    low = np.empty((count, 3), dtype=np.float32)
    high = np.empty((count, 3), dtype=np.float32)
    span = (bands[0] - bands[-1]) / 2 * finger
    middle = (bands[0] + bands[-1]) / 2 * finger
    every_low = np.full(3, np.inf, dtype=np.float32)
    every_high = np.full(3, -np.inf, dtype=np.float32)
    for r in range(count):
        if same[r] != r:
            continue
        for i in range(3):
            centre = position[r, i] + axes[r, i, 2] * middle
            radius = (abs(axes[r, i, 0]) * np.float32(0.625) * pad
                      + abs(axes[r, i, 1]) * half_open[r] + abs(axes[r, i, 2]) * span)
            low[r, i], high[r, i] = centre - radius, centre + radius
            every_low[i] = min(every_low[i], low[r, i])
            every_high[i] = max(every_high[i], high[r, i])
    near = np.empty((total, 3), dtype=np.float32)
    found = 0
    for m in range(total):
        inside = True
        for i in range(3):
            inside &= every_low[i] <= points[m, i] <= every_high[i]
        if inside:
            for i in range(3):
                near[found, i] = points[m, i]
            found += 1
    step = pad / 4
    hi = np.empty((depth, 5), dtype=np.float32)
    lo = np.empty((depth, 5), dtype=np.float32)
    n = np.empty((depth, 5), dtype=np.int64)
    for r in range(count):
        if same[r] != r:
            out[r] = out[same[r]]
            continue
        hi[:] = -np.inf
        lo[:] = np.inf
        n[:] = 0
        l0, l1, l2, h0, h1, h2 = low[r, 0], low[r, 1], low[r, 2], high[r, 0], high[r, 1], high[r, 2]
        c0, c1, c2 = position[r, 0], position[r, 1], position[r, 2]
        a00, a10, a20 = axes[r, 0, 0], axes[r, 1, 0], axes[r, 2, 0]
        a01, a11, a21 = axes[r, 0, 1], axes[r, 1, 1], axes[r, 2, 1]
        a02, a12, a22 = axes[r, 0, 2], axes[r, 1, 2], axes[r, 2, 2]
        for m in range(found):
            p0, p1, p2 = near[m, 0], near[m, 1], near[m, 2]
            if p0 < l0 or p0 > h0 or p1 < l1 or p1 > h1 or p2 < l2 or p2 > h2:
                continue
            d0, d1, d2 = p0 - c0, p1 - c1, p2 - c2
            k = int(np.floor((a00 * d0 + a10 * d1 + a20 * d2) / step + np.float32(2.5)))
            if k < 0 or k > 4:
                continue
            y = a01 * d0 + a11 * d1 + a21 * d2
            if abs(y) > half_open[r]:
                continue
            z = (a02 * d0 + a12 * d1 + a22 * d2) / finger
            for b in range(depth):
                if bands[b + 1] < z <= bands[b] or (b == depth - 1 and z == bands[b + 1]):
                    hi[b, k] = max(hi[b, k], y)
                    lo[b, k] = min(lo[b, k], y)
                    n[b, k] += 1
                    break
        steepest = 0.0
        for b in range(depth):
            used, sx, sw, sxx, sxw = 0, 0.0, 0.0, 0.0, 0.0
            for k in range(5):
                if n[b, k] >= 2:
                    s = (k - 2) * np.float64(step)
                    w = np.float64(hi[b, k]) - np.float64(lo[b, k])
                    used += 1
                    sx += s
                    sw += w
                    sxx += s * s
                    sxw += s * w
            if used >= 2:
                spread = sxx - sx * sx / used
                if spread > 0:
                    steepest = max(steepest, abs((sxw - sx * sw / used) / spread))
        out[r] = steepest
    return out


#: :func:`pad_flare`'s bins along the fingers (m), from :data:`FLARE_BEYOND` beyond the
#: fingertips back a finger length; the contact is within :data:`FLARE_CONTACT` of the widest
#: bin, and the flare is measured over up to :data:`FLARE_BEHIND` bins behind it.
FLARE_BIN = 0.004
FLARE_BEYOND = 0.004
FLARE_CONTACT = 0.002
FLARE_BEHIND = 3


def pad_flare(h: Hypotheses, which: np.ndarray, points: np.ndarray,
              hand) -> tuple[np.ndarray, np.ndarray]:
    """``(flare, contact)``, each ``(len(which),)``: how fast the object narrows towards the
    palm behind where each parallel-jaw hypothesis's pads close, and how long that contact is
    along the fingers (m). The object's ``points`` between the open pads (within 0.625 of the
    pad width across, the opening along the closing direction) are binned every
    :data:`FLARE_BIN` along the fingers, from :data:`FLARE_BEYOND` beyond the fingertips back
    a finger length; the pads close on the bins within :data:`FLARE_CONTACT` of the widest
    (the contact), and the flare is the width lost from there to the farthest bin with
    points up to :data:`FLARE_BEHIND` bins towards the palm, per metre (0 where no bin
    behind holds points: the object ends there). A short contact with the object narrowing
    behind it — a bottle's body under its shoulder, a ball's cap — is a ridge the squeeze
    pushes out past the fingertips (``flare_last``; ``bench/pad_profile.py``)."""
    which = np.asarray(which, int)
    if not len(which):
        return np.zeros(0), np.zeros(0)
    return _flare_kernel(np.ascontiguousarray(h.rotation[which], dtype=np.float32),
                         np.ascontiguousarray(h.position[which], dtype=np.float32),
                         (h.opening[which] / 2).astype(np.float32),
                         np.ascontiguousarray(points, dtype=np.float32),
                         np.float32(hand.finger_width), np.float32(hand.finger_length))


#: :func:`_flare_kernel`'s grid: cells of at least this size (m), at most this many per axis.
FLARE_CELL = 0.01
FLARE_CELLS = 64


@compiled("UniTuple(f8[::1], 2)(f4[:, :, ::1], f4[:, ::1], f4[::1], f4[:, ::1], f4, f4)")
def _flare_kernel(axes, position, half_open, points, pad,
                  finger):  # pragma: no cover - compiled; pad_flare
    """:func:`pad_flare` for hands at ``axes (R, 3, 3)`` (columns x across the pads, y the
    closing direction, z the approach) and TCP ``position (R, 3)``, opened ``2 *
    half_open``; the pads ``pad`` wide, the fingers ``finger`` long. The points are sorted
    into a grid of cells (:data:`FLARE_CELL`) once; each hand looks only at the cells its
    region's world bounds meet, so a plan of many survivors in a large cloud visits each
    point a few times, not once per survivor."""
    count, total = axes.shape[0], points.shape[0]
    step, beyond = np.float32(FLARE_BIN), np.float32(FLARE_BEYOND)
    bins = int(np.ceil((beyond + finger) / step - 1e-6))
    flare, contact = np.zeros(count), np.zeros(count)
    if total == 0:
        return flare, contact
    # The grid: each point's cell, the points in cell order, where each cell starts.
    low = np.empty(3, dtype=np.float32)
    size = np.empty(3, dtype=np.float32)
    cells = np.empty(3, dtype=np.int64)
    for i in range(3):
        low[i], high = points[0, i], points[0, i]
        for m in range(total):
            low[i] = min(low[i], points[m, i])
            high = max(high, points[m, i])
        size[i] = max(np.float32(FLARE_CELL), (high - low[i]) / np.float32(FLARE_CELLS))
        cells[i] = min(int((high - low[i]) / size[i]) + 1, FLARE_CELLS + 1)
    cell = np.empty(total, dtype=np.int64)
    starts = np.zeros(cells[0] * cells[1] * cells[2] + 1, dtype=np.int64)
    for m in range(total):
        c = 0
        for i in range(3):
            k = min(int((points[m, i] - low[i]) / size[i]), cells[i] - 1)
            c = c * cells[i] + k
        cell[m] = c
        starts[c + 1] += 1
    for c in range(len(starts) - 1):
        starts[c + 1] += starts[c]
    order = np.empty(total, dtype=np.int64)
    filled = starts[:-1].copy()
    for m in range(total):
        order[filled[cell[m]]] = m
        filled[cell[m]] += 1
    hi = np.empty(bins, dtype=np.float32)
    lo = np.empty(bins, dtype=np.float32)
    n = np.empty(bins, dtype=np.int64)
    across = np.float32(0.625) * pad
    middle = (beyond - finger) / 2
    span = (beyond + finger) / 2
    first_cell = np.empty(3, dtype=np.int64)
    last_cell = np.empty(3, dtype=np.int64)
    for r in range(count):
        hi[:] = -np.inf
        lo[:] = np.inf
        n[:] = 0
        for i in range(3):  # the region's world bounds, in cells
            centre = position[r, i] + axes[r, i, 2] * middle
            radius = (abs(axes[r, i, 0]) * across + abs(axes[r, i, 1]) * half_open[r]
                      + abs(axes[r, i, 2]) * span + np.float32(1e-4))  # past rounding
            first_cell[i] = max(int(np.floor((centre - radius - low[i]) / size[i])), 0)
            last_cell[i] = min(int(np.floor((centre + radius - low[i]) / size[i])),
                               cells[i] - 1)
        for c0 in range(first_cell[0], last_cell[0] + 1):
            for c1 in range(first_cell[1], last_cell[1] + 1):
                for c2 in range(first_cell[2], last_cell[2] + 1):
                    c = (c0 * cells[1] + c1) * cells[2] + c2
                    for q in range(starts[c], starts[c + 1]):
                        m = order[q]
                        d0 = points[m, 0] - position[r, 0]
                        d1 = points[m, 1] - position[r, 1]
                        d2 = points[m, 2] - position[r, 2]
                        z = axes[r, 0, 2] * d0 + axes[r, 1, 2] * d1 + axes[r, 2, 2] * d2
                        if z > beyond or z < -finger:
                            continue
                        x = axes[r, 0, 0] * d0 + axes[r, 1, 0] * d1 + axes[r, 2, 0] * d2
                        if abs(x) > across:
                            continue
                        y = axes[r, 0, 1] * d0 + axes[r, 1, 1] * d1 + axes[r, 2, 1] * d2
                        if abs(y) > half_open[r]:
                            continue
                        k = min(max(int(np.floor((beyond - z) / step)), 0), bins - 1)
                        hi[k] = max(hi[k], y)
                        lo[k] = min(lo[k], y)
                        n[k] += 1
        top = -1.0
        for k in range(bins):
            if n[k] >= 2:
                top = max(top, np.float64(hi[k]) - np.float64(lo[k]))
        if top < 0:
            continue
        first, last = bins, -1
        for k in range(bins):
            if n[k] >= 2 and np.float64(hi[k]) - np.float64(lo[k]) >= top - FLARE_CONTACT:
                first, last = min(first, k), max(last, k)
        contact[r] = (last - first + 1) * FLARE_BIN
        for j in range(min(last + FLARE_BEHIND, bins - 1), last, -1):
            if n[j] >= 2:
                width = np.float64(hi[j]) - np.float64(lo[j])
                flare[r] = (top - width) / ((j - last) * FLARE_BIN)
                break
    return flare, contact


def twins_last(h: Hypotheses, survivors: np.ndarray, best: np.ndarray) -> np.ndarray:
    """``best`` (positions in ``survivors``, ranked) with every hypothesis whose twin ranks
    higher moved after all the others, each part in its rank order. Twins share a box, a face
    and a closing line: the 180° turn (orientation ``(k + 2) % 4``), and the same grasp in the
    other pre-shape — a retry is a different grasp, not the same one turned, deeper or
    shallower."""
    hypothesis = survivors[best]
    pair = (h.box[hypothesis] * 6 + h.face[hypothesis]) * 2 + h.orientation[hypothesis] % 2
    _, first = np.unique(pair, return_index=True)  # the better of each pair
    lead = np.zeros(len(best), dtype=bool)
    lead[first] = True
    return np.concatenate([best[lead], best[~lead]])


def geometric_scores(h: Hypotheses, which: np.ndarray, grids: dict[int, np.ndarray],
                     ctx: Context) -> dict[str, np.ndarray]:
    """The ranking without a learned model, each term in [0, 1]:

    * ``view``: cosine between the face normal and the direction to the camera (seen faces are
      measured, unseen ones inferred);
    * ``fit``: opening left over, ``1 - (width + 2·min_clearance) / max_opening``;
    * ``fill``: share of the face's projection-grid cells that hold points (data behind it);
    * ``geometric = fill · (0.5 + 0.5·view) · (0.5 + 0.5·fit)``.
    """
    if not len(which):
        return {k: np.zeros(0) for k in ("geometric", "view", "fit", "fill")}
    normal = -h.approach[which]
    ray = ctx.viewpoint - h.target[which]
    view = np.clip(np.einsum("ij,ij->i", normal, ray) / row_norm(ray), 0, 1)
    need = h.width[which] + 2 * ctx.settings.size.min_clearance
    fit = np.clip(1 - need / ctx.hand.max_opening, 0, 1)
    # Each scored box's six shares once (exact: counts of cells over the cells), then each
    # hypothesis's face's.
    shares = {b: (grid < EMPTY).mean(axis=(1, 2)).tolist() for b, grid in grids.items()}
    fill = np.array([shares[b][f] for b, f in zip(h.box[which].tolist(), h.face[which].tolist(),
                                                  strict=True)])
    return {"geometric": fill * (0.5 + 0.5 * view) * (0.5 + 0.5 * fit), "view": view,
            "fit": fit, "fill": fill}
