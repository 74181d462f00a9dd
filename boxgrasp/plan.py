"""``plan()``: an observation in, ranked pre-grasps out, with the reason behind every rejection.

One call per step of the method (``../shared/DESIGN.md``), the same for every input — a cloud,
a depth image, a stereo pair:

1. points → scene → object (:mod:`boxgrasp.scene`);
2. boxes: fit-and-split (:mod:`boxgrasp.decompose`), and the whole object's box;
3. hypotheses from the box faces (:mod:`boxgrasp.hypotheses`);
4. the heuristic filters (:mod:`boxgrasp.filters`);
5–6. projection grids, the learned quality and the ranking (:mod:`boxgrasp.ranking`);
7. the answer (:mod:`boxgrasp.answer`).

:func:`prepare` runs steps 1–2 once per chosen object; :meth:`Prepared.select` runs 3–7, so the
teacher can select many times (pre-shapes, boxes, filters) from one decomposition.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from boxgrasp import answer, ranking, scene
from boxgrasp.box import Box
from boxgrasp.decompose import Decomposition, Part, fit_and_split
from boxgrasp.errors import InputError
from boxgrasp.filters import Context, grip_needed, order_boxes, run_all, task, view_cos
from boxgrasp.hypotheses import generate
from boxgrasp.points import MIN_POINTS, column_mean, pick
from boxgrasp.ranking import model_version
from boxgrasp.schema import MIN_EDGE_BAND, Calibration, Plan, PlanRequest

__all__ = ["Prepared", "model_version", "parse_request", "plan", "plan_images", "prepare"]


def parse_request(request: PlanRequest | Mapping | None = None, **options) -> PlanRequest:
    """A :class:`PlanRequest` from a model, a mapping and/or keyword options; pydantic's
    validation errors become one :class:`InputError` naming the first bad field."""
    if isinstance(request, PlanRequest) and not options:
        return request
    data = dict(request.model_dump(exclude_unset=True) if isinstance(request, PlanRequest)
                else (request or {}))
    data.update(options)
    try:
        return PlanRequest.model_validate(data)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "request"
        raise InputError(f"{where}: {first['msg']}", field=where, code="invalid") from None


def plan(points=None, request: PlanRequest | Mapping | None = None, **options) -> Plan:
    """Plan pre-grasps for ``points`` — ``(N, 3)``, or ``(H, W, 3)`` organized with NaN holes —
    or the request's own points: the whole camera cloud or an object's own points.

    ``request`` is a :class:`~boxgrasp.schema.PlanRequest`, a dict of its fields, or keyword
    options (``plan(points, task="show", up=[0, 0, 1])``). With ``segmentation.object="all"``
    the plans of further objects are in ``objects``. Raises
    :class:`~boxgrasp.errors.InputError` for bad input.
    """
    return _joined(prepare(points, request, **options))


def plan_images(*, left: np.ndarray | None = None, right: np.ndarray | None = None,
                depth: np.ndarray | None = None, calibration: Calibration | Mapping,
                request: PlanRequest | Mapping | None = None, **options) -> Plan:
    """:func:`plan` from a stereo pair (``left``, ``right``: ``(H, W)`` or ``(H, W, 3)``
    uint8) or a depth image (``depth``: ``(H, W)``, scaled by ``calibration.depth_scale``);
    the camera's position is the default viewpoint. See :func:`boxgrasp.scene.from_images`."""
    return _joined(prepare(request=request, left=left, right=right, depth=depth,
                           calibration=calibration, **options))


def _joined(prepared: list[Prepared]) -> Plan:
    plans = [p.select() for p in prepared]
    if len(plans) > 1:
        plans[0].objects = plans[1:]
    return plans[0]


@dataclass
class Prepared:
    """One chosen object up to its decomposition (steps 1–2): what :meth:`select` needs, so
    that several selections (pre-shapes, boxes, filters) can share one decomposition."""

    target: scene.Target
    decomposition: Decomposition
    timings: dict[str, float]

    @property
    def request(self) -> PlanRequest:
        return self.target.request

    @property
    def points(self) -> np.ndarray:
        return self.target.points

    def select(self, *, narrow: bool = True, **changes) -> Plan:
        """Steps 3–7 with the request's ``changes`` (e.g. ``preshape``, ``box``, ``filters``
        as a dict of filter settings to change). ``narrow``: whether a plan that would be
        empty is made again with narrower edge bands (:func:`select`), whose boxes are others
        than the request's: off where boxes are taken by their index, one selection each."""
        request = self.request
        if changes:
            data = request.model_dump()
            for key, value in changes.items():
                if key == "filters":
                    for name, settings in value.items():
                        data["filters"][name].update(settings)
                else:
                    data[key] = value
            request = parse_request(data)
        result = select(self.target.points, self.decomposition, request,
                        counts=self.target.counts, timings=dict(self.timings),
                        whole_box=self.target.whole_box, scene=self.target.scene,
                        narrow=narrow)
        result.cloud = self.target.cloud
        return result


def prepare(points=None, request: PlanRequest | Mapping | None = None, *,
            left: np.ndarray | None = None, right: np.ndarray | None = None,
            depth: np.ndarray | None = None, calibration: Calibration | Mapping | None = None,
            **options) -> list[Prepared]:
    """Steps 1–2 for each object the request chooses: the observation — ``points`` (or the
    request's), or images with their ``calibration`` — as points, the scene, the object, its
    decomposition."""
    lap = _Stopwatch()
    request = parse_request(request, **options)
    if calibration is not None:
        view = scene.from_images(left=left, right=right, depth=depth, calibration=calibration,
                                 stereo=request.stereo)
        lap("depth" if depth is not None else "stereo")
    else:
        view = scene.from_points(request.require_cloud() if points is None else points)
    targets = scene.targets(view, request)
    lap("scene")
    prepared = []
    for target in targets:
        timings = dict(lap.timings) if not prepared else {}
        start = time.perf_counter()
        decomposition = fit_and_split(target.points, request.gain)
        timings["decompose"] = (time.perf_counter() - start) * 1e3
        prepared.append(Prepared(target, decomposition, timings))
    return prepared


def select(points: np.ndarray, decomposition: Decomposition, request: PlanRequest, *,
           counts: dict[str, int] | None = None, timings: dict[str, float] | None = None,
           whole_box: Box | None = None, scene: dict | None = None,
           nudged: tuple | None = None, narrow: bool = True) -> Plan:
    """Steps 3–7 on a finished decomposition of the object's ``points (N, 3)``: hypotheses,
    filters, projection grids, ranking, the answer. ``timings`` (ms per stage so far) is
    extended and returned in the plan. ``whole_box``: the whole object's box (default: the
    decomposition's root box). ``nudged``: a first selection's :attr:`Context.nudged`, for
    the selection made again with ``widen: always``. ``narrow``: whether a plan that would be
    empty is made again with narrower edge bands (not in the selections made again here
    before that, which it follows)."""
    lap = _Stopwatch(timings)
    parts, whole, parents, ends = candidates(decomposition, points, request, whole_box)
    boxes = [part.box for part in parts]
    hypotheses = generate(boxes, finger_length=request.hand.finger_length,
                          preshape=preshapes(request), standoff=request.standoff,
                          max_opening=request.hand.max_opening,
                          clearance=request.filters.size.clearance,
                          viewpoint=request.viewpoint, unseen=request.filters.size.unseen)
    lap("hypotheses")
    context = Context.of(boxes, request, whole, points=points, parents=parents)
    context.nudged = nudged  # a first selection's widened hands (see Context.nudged)
    if context.up is not None and context.support_height is None:
        context.support_height = float((points @ context.up).min())  # not from a scene
    criterion = request.criterion()
    if criterion == "whole" and whole is None and len(parts) > 1:
        raise InputError("box 'whole' needs whole_object: the plan has only the parts",
                         field="box", code="unavailable")
    order = order_boxes(criterion, boxes, column_mean(points), context.viewpoint, context.up,
                        whole)
    verdicts, filter_ms = run_all(hypotheses, context)
    lap("filters")
    every = criterion == "any"  # every box's grasps ranked together
    scored = ranking.score(hypotheses, verdicts, order, parts, points, request, context,
                           every=every)
    filter_ms["quality"] = scored.ms
    lap("projection")
    selection = task(hypotheses, verdicts, order, every=every)
    ranked = ranking.rank(hypotheses, np.flatnonzero(selection.kept), scored, context, request)
    lap("rank")
    counts = {**(counts or {}), "used": len(points)}
    result = answer.plan(hypotheses, verdicts, selection, scored, ranked, parts=parts,
                         whole=whole, parents=parents, decomposition=decomposition, ctx=context,
                         request=request, counts=counts, filter_ms=filter_ms,
                         timings=lap.timings, scene=scene)
    lap("answer")
    timings = lap.timings
    timings["total"] = sum(v for k, v in timings.items() if k != "total")
    result.timings = timings  # the model copied the dict; give it the finished one
    if result.pregrasps:
        return result

    def again(stage: str, settings: list[tuple[str | None, str, object]], cause: str,
              remedy: str, *, nudged: tuple | None = None, narrow: bool = False):
        """The selection made again with ``settings`` (filter, field, value; filter None: the
        request's own field) changed: its plan when that keeps a pre-grasp — its stages the
        second selection's, the total both (``stage``: the second's time), the explanation
        saying why — else None. ``nudged``: this selection's widened hands, when the second
        needs the same grip; ``narrow``: the second's own (see :func:`select`)."""
        changed = request.model_copy(deep=True)
        for section, name, value in settings:
            setattr(getattr(changed.filters, section) if section else changed, name, value)
        start = time.perf_counter()
        second = select(points, decomposition, changed, counts=counts, timings=dict(timings),
                        whole_box=whole_box, scene=scene, nudged=nudged, narrow=narrow)
        if not second.pregrasps:
            return None
        second.timings[stage] = (time.perf_counter() - start) * 1e3
        second.timings["total"] = timings["total"] + second.timings[stage]
        second.explanation = (f"{cause} ({result.explanation}); {remedy}"
                              + (f"; {second.explanation}" if second.explanation else ""))
        return second

    visible = request.filters.visibility
    if visible.enabled and visible.edge_on_cos < visible.min_cos and any(
            ((cos > visible.edge_on_cos) & (cos <= visible.min_cos)).any()
            for cos in view_cos(hypotheses, context).values()):
        # No face the camera saw leaves a grasp: the faces it saw edge-on (a wall band's end,
        # fitted to one noisy view) are allowed, and the plan says so. When that leaves
        # nothing either, nor opened wider among them (the edge-on selection's own fallback
        # below), the seen faces alone, opened wider, leave no more. With no face seen
        # edge-on, that selection would be this one: it is not made.
        limit = np.degrees(np.arccos(visible.edge_on_cos))
        return again("edge_on_selection", [("visibility", "min_cos", visible.edge_on_cos)],
                     "no face turned towards the camera leaves a grasp",
                     f"faces seen edge-on, up to {limit:.1f}° from the view ray, are allowed",
                     nudged=context.nudged, narrow=narrow) or result
    collision = request.filters.collision
    if collision.enabled and collision.widen == "fallback":
        wider = (f"opened wider, up to max_opening {request.hand.max_opening:.3f} m, or "
                 "moved along the face beside what stopped it")
        if context.would_widen():
            # Nothing grips at the opening each box needs, at the middle of its face: the
            # hand opened wider, a finger goes down beside a rim's wall instead of onto the
            # slope next to it; or moved along the face, beside a part that joins its middle.
            # Only here: a wider hand ranked among the others was chosen over ones that hold.
            widened = again("widened_selection", [("collision", "widen", "always")],
                            "no hand opened as wide as its box needs keeps a grasp", wider,
                            nudged=context.nudged)
            if widened is not None:
                return widened
        shallow = collision.min_grip * SHALLOW_GRIP
        if context.short_of_a_grip(grip_needed(hypotheses, collision.min_grip),
                                   grip_needed(hypotheses, shallow)):
            # Nothing grips with min_grip of the object between the fingers, even opened
            # wider or moved: the fingers on half as much (the near bar of a lying I, seen
            # deeper than it is: a hand that gets down beside its stem closes on 7 mm of it).
            shallowed = again("shallow_selection", [("collision", "widen", "always"),
                                                    ("collision", "min_grip", shallow)],
                              f"no hand keeps a grasp with {collision.min_grip:.3f} m of the "
                              "object between its fingers",
                              f"a grip on {shallow:.3f} m is allowed, the hand {wider}")
            if shallowed is not None:
                return shallowed
    band = request.edge_band * NARROW_BAND
    if narrow and request.edge_parts and band >= MIN_EDGE_BAND and (parents >= 0).any() and (
            _narrower_fits(ends, [p for p, source in zip(parts, parents, strict=True)
                                  if source < 0], whole, points, request, band)):
        # Nothing keeps a grasp, on a band of edge_band either: half of it, as deep, where
        # that makes a band the hand spans along its length. A rounded end's tip is shorter
        # along its length than the band behind it (a low blob's lobe: its band, as long as
        # the box is wide, spans more than the hand opens; the fingers closing along the half
        # band's length come down beside the tip). Made only there (a book's edges are as
        # long at any depth: some 70 ms of an empty plan saved). That selection makes its own
        # again, opened wider or on a shallower grip, where it needs to.
        return again("narrow_band_selection", [(None, "edge_band", band)],
                     f"no hand keeps a grasp on an edge band of {request.edge_band:.4f} m",
                     f"bands of {band:.4f} m are taken off the ends of the boxes wider than "
                     "the hand") or result
    return result


#: A plan that would be empty is made again with this share of ``filters.collision.min_grip``,
#: and then with this share of the request's ``edge_band`` (no less than
#: :data:`~boxgrasp.schema.MIN_EDGE_BAND`).
SHALLOW_GRIP = 0.5
NARROW_BAND = 0.5


def preshapes(request: PlanRequest) -> tuple[str, ...]:
    """The pre-shapes a plan's hypotheses take: the request's (or its task's), or with
    ``auto`` both — each hypothesis in each, the model's predicted success ranking them
    together (one pre-shape holds where the other does not: a low blob squeezed at its
    rounded foot by the backup's deep fingers slips out, at mid-height by the pincher's it
    holds). Without a learned model, nothing tells them apart: ``auto`` is backup."""
    chosen = request.chosen_preshape()
    if chosen != "auto":
        return (chosen,)
    return ("backup", "pincher") if ranking.model_of(request) is not None else ("backup",)


#: How many boxes (the largest) get edge parts (:data:`~boxgrasp.schema.EDGE_BAND` deep, the
#: request's ``edge_band``).
EDGE_SOURCES = 4


def candidates(decomposition: Decomposition, points: np.ndarray, request: PlanRequest,
               whole_box: Box | None) -> tuple[list[Part], int | None, np.ndarray, dict]:
    """The boxes hypotheses are taken from, the index of the whole object's box among them
    (None: there is none), each box's source ``(B,)`` (-1, or the box an edge part was cut
    from) and, for each end an edge band was taken off (source box, axis, end: -1 or 1),
    whether the hand spans one of its bands along its length (:func:`_edge_bands`):

    * the decomposition's parts;
    * with ``whole_object``, when there are several parts (or one whose box leans,
      :data:`LEAN_DEG`, and the view was filled in an upright box), the whole object's box:
      the upright box a single view was filled in (``whole_box``: an object at rest stands on
      its support, so its top takes top-down grasps and its sides level ones; the root MVBB
      of a noisy view leans), else the decomposition's root box;
    * with ``edge_parts``, for the :data:`EDGE_SOURCES` largest of those that are wider than
      the hand opens along an axis across ``up`` (any axis without it): the band of
      ``edge_band`` at each end of that axis, fitted to the points in it in the box's
      frame — the rim of a cup or a bowl, a plate's edge, the end of a tool's handle — one
      part per run of it along its length (a gap over :data:`EDGE_GAP` parts it: a frame's
      two bars in one band are two parts, each grasped on its material). The hand
      comes down over the band with a finger each side, and the reach test
      (:func:`boxgrasp.filters.clear_hand`) tells a wall with room beside it (a rim) from the
      edge of a solid (no room for the inner finger)."""
    parts = list(decomposition.boxes)
    whole = None
    up = request.unit_up()
    if request.whole_object and decomposition.root is not None and (
            len(parts) > 1 or (whole_box is not None and up is not None
                               and _leans(parts[0].box, up))):
        root = decomposition.root
        if whole_box is not None:
            root = Part(root.node, whole_box, root.indices)
        parts.append(root)
        whole = len(parts) - 1
    parents = [-1] * len(parts)
    ends: dict = {}
    if request.edge_parts:
        for key, band, fitted, spanned in _edge_bands(list(parts), whole, points, request,
                                                      request.edge_band):
            parts.append(Part(-1, fitted, band))
            parents.append(key[0])
            ends[key] = ends.get(key, False) or spanned
    return parts, whole, np.asarray(parents), ends


def _edge_bands(parts: list[Part], whole: int | None, points: np.ndarray,
                request: PlanRequest, deep: float):
    """The edge bands :func:`candidates` takes off ``parts`` (the decomposition's and the
    whole object's box, ``whole``), ``deep`` m deep: for each, where it is cut (the box it is
    cut from, the axis, the end: -1 or 1), its points' indices, its box, and whether the hand
    spans it along its length (at most ``max_opening`` less twice ``min_clearance``; a band
    with no length across ``up`` counts as spanned)."""
    up = request.unit_up()
    usable = request.hand.max_opening - 2 * request.filters.size.min_clearance
    columns = None  # the points as (3, N), made for the first band: each band's box from them
    sources = sorted(range(len(parts)), key=lambda b: (b != whole, -parts[b].box.volume))
    for b in sources[:EDGE_SOURCES]:
        box, indices = parts[b].box, parts[b].indices
        wide = [axis for axis in range(3) if box.extents[axis] > usable and (
            up is None or abs(box.rotation[:, axis] @ up) <= np.sqrt(0.5))]
        if not wide:
            continue  # the hand spans the box across up: no band to take off
        # The whole object's box holds every point, in order: no copy of them.
        local = box.to_local(points if len(indices) == len(points) else pick(points, indices))
        for axis in wide:
            # The band runs along the box's other axis across up (the longer one without it).
            others = [k for k in range(3) if k != axis and (
                up is None or abs(box.rotation[:, k] @ up) <= np.sqrt(0.5))]
            along = max(others, key=lambda k: box.extents[k]) if others else None
            for end in (-1.0, 1.0):
                inside = end * local[:, axis] >= box.half_extents[axis] - deep
                if inside.sum() < MIN_POINTS:
                    continue
                inner = pick(indices, inside)
                if columns is None:
                    columns = np.ascontiguousarray(points.T)
                for run in _runs(pick(local[:, along], inside) if along is not None else None):
                    band = inner[run]
                    fitted = Box.enclosing_columns(np.take(columns, band, axis=1), box.rotation)
                    yield ((b, axis, end), band, fitted,
                           along is None or bool(fitted.extents[along] <= usable))


def _narrower_fits(ends: dict, parts: list[Part], whole: int | None, points: np.ndarray,
                   request: PlanRequest, deep: float) -> bool:
    """Whether some end of a box (``parts``: the decomposition's and the whole object's) has
    a band ``deep`` m deep that the hand spans along its length where no band the request's
    ``edge_band`` deep there was (``ends``, :func:`candidates`'): a rounded end's tip.
    Elsewhere narrower bands give the same grasps shallower, and a plan that kept none on
    the request's bands keeps none on them (a book's edges: the narrow selection not made)."""
    return any(spanned and not ends.get(key, False)
               for key, _, _, spanned in _edge_bands(parts, whole, points, request, deep))


#: A single part's box leans when none of its axes is within this angle (degrees) of ``up``:
#: the minimum-volume box of one view of a thin object lying flat (a fork's curved tines) may
#: roll, and its top-down grasps put a finger under the table; the upright box is added.
LEAN_DEG = 15.0


def _leans(box: Box, up: np.ndarray) -> bool:
    """Whether none of ``box``'s axes is within :data:`LEAN_DEG` of ``up (3,)`` (unit)."""
    return float(np.abs(box.rotation.T @ up).max()) < np.cos(np.radians(LEAN_DEG))


#: A gap (m) along an edge band that parts it: what lies either side is two pieces of rim or
#: edge (a frame's two bars, a handle's two ends), each grasped where it is.
EDGE_GAP = 0.01


def _runs(coordinate: np.ndarray | None) -> list[np.ndarray]:
    """The runs of a band's points along its length (``coordinate (n,)``), parted where
    consecutive points are more than :data:`EDGE_GAP` apart, of at least
    :data:`~boxgrasp.points.MIN_POINTS` points each (index arrays); the whole band when no
    coordinate is given."""
    if coordinate is None:
        return [slice(None)]
    ordered = np.sort(coordinate)  # the values only: a sort, not an argsort, of the band
    cuts = np.flatnonzero(np.diff(ordered) > EDGE_GAP) + 1
    if not len(cuts):
        return [slice(None)]  # one run: the band as it is
    # A point's run is how many runs start at or below it (equal values share a run).
    label = np.searchsorted(ordered[cuts], coordinate, side="right")
    runs = (np.flatnonzero(label == k) for k in range(len(cuts) + 1))
    return [run for run in runs if len(run) >= MIN_POINTS]


class _Stopwatch:
    """Milliseconds per named stage, each from the end of the previous one."""

    def __init__(self, timings: dict[str, float] | None = None) -> None:
        self.timings = {} if timings is None else timings
        self.clock = time.perf_counter()

    def __call__(self, name: str) -> None:
        now = time.perf_counter()
        self.timings[name] = (now - self.clock) * 1e3
        self.clock = now
