"""``plan()``: points in, ranked pre-grasps out, with the reason behind every rejection.

clean → decompose → hypotheses → filters → projection grids → learned quality → rank →
answer (the steps of ``../shared/DESIGN.md``). The shipped network
(:func:`boxgrasp.quality.shipped`) scores every hypothesis the heuristics keep; as in the paper
those with a force-closure probability under 0.5 go (the ``quality`` filter; with
``filters.quality.fallback``, when that leaves nothing, the task's first box keeps them) and the
rest are ranked by the predicted ``vol`` (``rank_by`` chooses another score, such as the dynamic
``success``, or the documented geometric score, :func:`geometric_scores`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pydantic import TypeAdapter, ValidationError

from boxgrasp.box import FACE_NAMES, Box
from boxgrasp.decompose import Decomposition, Part, decompose
from boxgrasp.errors import InputError
from boxgrasp.filters import ORDER, Context, Verdict, cone_angles, order_boxes, run_all
from boxgrasp.hypotheses import Hypotheses, generate
from boxgrasp.mvbb import mvbb, upright_box
from boxgrasp.points import fill_behind, preprocess
from boxgrasp.projection import CELLS, EMPTY, face_grids, features
from boxgrasp.quality import QualityModel, shipped
from boxgrasp.schema import (
    BoxOut,
    Calibration,
    HandType,
    Plan,
    PlanRequest,
    Pregrasp,
    Rejection,
    SceneBox,
    Scores,
    Stage,
    StepOut,
)
from boxgrasp.version import __version__

GEOMETRIC_VERSION = "geometric-1"
_REJECTIONS = TypeAdapter(list[Rejection])


def model_version(hand: str = "parallel_jaw") -> str:
    """The version of the ranking model a plan for ``hand`` (a hand type) uses by default."""
    return _version(shipped(hand))


def _version(model: QualityModel | None) -> str:
    return model.version if model is not None else GEOMETRIC_VERSION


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
    """Plan pre-grasps for the object ``points (N, 3)`` (or the request's own points).

    ``request`` is a :class:`~boxgrasp.schema.PlanRequest`, a dict of its fields, or keyword
    options (``plan(points, task="show", up=[0, 0, 1])``). Raises
    :class:`~boxgrasp.errors.InputError` for bad input.
    """
    lap = _Stopwatch()
    request = parse_request(request, **options)
    try:
        cloud = points if points is not None else request.cloud()
    except ValueError as error:
        raise InputError(str(error), field="points_b64", code="bad_encoding") from None
    if cloud is None:
        raise InputError("the request carries no points (points or points_b64)", field="points",
                         code="missing")
    clean, report, upright = _cleaned(cloud, bool(request.fill_behind), request.viewpoint,
                                      request.up, request.filters.support.height)
    lap("clean")
    decomposition = decompose(clean, request.gain)
    lap("decompose")
    return select(clean, decomposition, request, report=report, timings=lap.timings,
                  whole_box=upright)


def _cleaned(points: np.ndarray, fill: bool, viewpoint, up, floor
             ) -> tuple[np.ndarray, object, Box | None]:
    """The cleaned points (:func:`~boxgrasp.points.preprocess`) and their report; with
    ``fill``, one camera's view filled behind (:func:`~boxgrasp.points.fill_behind`) and —
    with ``up`` — the upright box it was filled in, which is then the whole object's box
    (None otherwise)."""
    clean, report = preprocess(points)
    if not fill:
        return clean, report, None
    box = None if up is None else upright_box(clean, up, floor)
    return fill_behind(clean, viewpoint, up=up, floor=floor, box=box), report, box


def plan_images(*, left: np.ndarray | None = None, right: np.ndarray | None = None,
                depth: np.ndarray | None = None, calibration: Calibration | Mapping,
                request: PlanRequest | Mapping | None = None, **options) -> Plan:
    """Plan from a stereo pair (``left``, ``right``: ``(H, W)`` or ``(H, W, 3)`` uint8) or a
    depth image (``depth``: ``(H, W)``, scaled by ``calibration.depth_scale``): points,
    segmentation (support plane, clusters, the object), then :func:`plan` on the object.
    The camera position is the default viewpoint. See :mod:`boxgrasp.stereo` and
    :mod:`boxgrasp.segment`."""
    plans = [prepared.select() for prepared in prepare_images(
        left=left, right=right, depth=depth, calibration=calibration, request=request,
        **options)]
    first = plans[0]
    if len(plans) > 1:
        first.objects = plans[1:]
    return first


@dataclass
class Prepared:
    """One chosen object of an image, up to its decomposition: what :func:`select` needs, so
    that several selections (pre-shapes, boxes, filters) can share one decomposition."""

    points: np.ndarray
    decomposition: Decomposition
    request: PlanRequest
    report: object
    whole_box: Box | None
    timings: dict[str, float]
    scene: dict

    def select(self, **changes) -> Plan:
        """:func:`select` with the request's ``changes`` (e.g. ``preshape``, ``box``,
        ``filters`` as a dict of filter settings to change)."""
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
        result = select(self.points, self.decomposition, request, report=self.report,
                        timings=dict(self.timings), whole_box=self.whole_box)
        result.scene = dict(self.scene)
        return result


def prepare_images(*, left: np.ndarray | None = None, right: np.ndarray | None = None,
                   depth: np.ndarray | None = None, calibration: Calibration | Mapping,
                   request: PlanRequest | Mapping | None = None, **options) -> list[Prepared]:
    """The steps of :func:`plan_images` before the selection, for each chosen object."""
    from boxgrasp.segment import choose, segment
    from boxgrasp.stereo import (
        disparity,
        matcher_parameters,
        points_from_depth,
        points_from_disparity,
        rectify,
        trim_edges,
    )

    lap = _Stopwatch()
    request = parse_request(request, **options)
    try:
        calibration = Calibration.model_validate(calibration)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(["calibration", *(str(p) for p in first["loc"])])
        raise InputError(f"{where}: {first['msg']}", field=where, code="invalid") from None
    pose = None if calibration.camera_to_world is None else np.asarray(
        calibration.camera_to_world, float)
    stereo = request.stereo
    if depth is not None:
        image = np.asarray(depth)
        _check_size("depth", image, calibration)
        fx, fy, cx, cy = _intrinsics(calibration)
        scale = calibration.depth_scale or (0.001 if image.dtype.kind in "ui" else 1.0)
        cloud = points_from_depth(image, fx, fy, cx, cy, depth_scale=scale, near=stereo.near,
                                  far=stereo.far, camera_to_world=pose)
        threshold = request.segmentation.plane_threshold
        lap("depth")
    elif left is not None and right is not None:
        left, right = np.asarray(left), np.asarray(right)
        _check_size("left", left, calibration)
        if left.shape[:2] != right.shape[:2]:
            raise InputError(f"the left image is {left.shape[1]}x{left.shape[0]} but the right "
                             f"is {right.shape[1]}x{right.shape[0]}", field="right",
                             code="size_mismatch")
        if calibration.full():
            left, right, (fx, fy, cx, cy, baseline), rotation = rectify(
                left, right, calibration.K1, calibration.D1, calibration.K2, calibration.D2,
                calibration.R, calibration.T)
            # Points come out in the rectified left frame; map them back to the original one.
            back = np.eye(4)
            back[:3, :3] = np.asarray(rotation).T
            pose = back if pose is None else pose @ back
        else:
            fx, fy, cx, cy = _intrinsics(calibration)
            baseline = calibration.baseline
            if baseline is None:
                raise InputError("calibration.baseline is needed for a rectified stereo pair",
                                 field="calibration.baseline", code="missing")
        extra = stereo.model_extra or {}  # the StereoSGBM overrides
        parameters = matcher_parameters(left.shape[1], fx, baseline, near=stereo.near,
                                        far=stereo.far, **extra)
        disp = trim_edges(disparity(left, right, parameters), stereo.edge_radius,
                          stereo.edge_jump)
        cloud = points_from_disparity(disp, fx, fy, cx, cy, baseline, near=stereo.near,
                                      far=stereo.far, camera_to_world=pose)
        threshold = np.maximum(request.segmentation.plane_threshold,
                               3 * cloud.depth_sigma(fx, baseline))
        lap("stereo")
    else:
        raise InputError("send a stereo pair (left and right) or a depth image", field="left",
                         code="missing")
    options = request.segmentation
    up = None if request.up is None else np.asarray(request.up, float)
    segmentation = segment(cloud.points, up=up, plane_threshold=threshold,
                           remove_plane=options.remove_plane, workspace=options.workspace,
                           tolerance=options.tolerance, min_cluster=options.min_cluster)
    near = None if options.object_point is None else np.asarray(options.object_point, float)
    chosen = choose(segmentation, cloud.points, options.object, near)
    lap("segment")
    camera = np.zeros(3) if pose is None else pose[:3, 3]
    if "viewpoint" not in request.model_fields_set:
        request = request.model_copy(update={"viewpoint": camera.tolist()})
    objects = [cloud.points[o] for o in segmentation.objects]
    # Other objects are obstacles for the collision filter: their boxes (only those that are
    # another chosen object's obstacle are fitted).
    others = {i: mvbb(points) for i, points in enumerate(objects)
              if any(i != c for c in chosen)}
    prepared = []
    for index in chosen:
        scene = [SceneBox(center=b.center.tolist(), rotation=b.rotation.tolist(),
                          extents=b.extents.tolist()) for i, b in others.items() if i != index]
        one = request.model_copy(update={"scene_boxes": [*request.scene_boxes, *scene]},
                                 deep=True)
        plane = segmentation.plane
        if up is not None and plane is not None and one.filters.support.height is None:
            # The support plane is the table found by segmentation, not the object's bottom.
            center = objects[index].mean(axis=0)
            foot = center - (plane.normal @ center - plane.offset) * plane.normal
            one.filters.support.height = float(foot @ up / np.linalg.norm(up))
        timings = dict(lap.timings) if not prepared else {}
        # One camera's view: filled behind unless the request says not to.
        clean, report, upright = _cleaned(objects[index], one.fill_behind is not False, camera,
                                          up, one.filters.support.height)
        start = time.perf_counter()
        decomposition = decompose(clean, request.gain)
        timings["decompose"] = (time.perf_counter() - start) * 1e3
        prepared.append(Prepared(
            clean, decomposition, one, report, upright, timings,
            {**segmentation.report(), "pixels": int(np.prod(cloud.shape)),
             "valid_points": len(cloud.points), "object": index,
             "object_pixels": cloud.pixels[segmentation.objects[index]].size}))
    return prepared


def _check_size(name: str, image: np.ndarray, calibration: Calibration) -> None:
    if image.ndim not in (2, 3):
        raise InputError(f"{name} must be an image (H, W) or (H, W, C), got {image.shape}",
                         field=name, code="bad_shape")
    height, width = image.shape[:2]
    if calibration.width is not None and calibration.width != width or (
            calibration.height is not None and calibration.height != height):
        raise InputError(f"{name} is {width}x{height} but the calibration says "
                         f"{calibration.width}x{calibration.height}", field=name,
                         code="size_mismatch")


def _intrinsics(calibration: Calibration) -> tuple[float, float, float, float]:
    try:
        return calibration.intrinsics()
    except ValueError as error:
        raise InputError(str(error), field="calibration", code="missing") from None


def select(points: np.ndarray, decomposition: Decomposition, request: PlanRequest, *,
           report=None, timings: dict[str, float] | None = None,
           whole_box: Box | None = None) -> Plan:
    """Steps 3–7 on a finished decomposition of the cleaned ``points (N, 3)``: hypotheses,
    filters, projection grids, ranking, the answer. ``timings`` (ms per stage so far) is
    extended and returned in the plan. ``whole_box``: the whole object's box (default: the
    decomposition's root box)."""
    lap = _Stopwatch(timings)
    timings = lap.timings
    parts = list(decomposition.boxes)
    whole = None
    if request.whole_object and len(parts) > 1 and decomposition.root is not None:
        root = decomposition.root
        if whole_box is not None:
            # A single view filled behind with `up` known: the object at rest stands on its
            # support, so its whole box is the upright one it was filled in — its top takes
            # top-down grasps, its sides level ones (the root MVBB of a noisy view leans).
            root = Part(root.node, whole_box, root.indices)
        parts.append(root)
        whole = len(parts) - 1
    boxes = [part.box for part in parts]
    preshape = request.chosen_preshape()
    hypotheses = generate(boxes, finger_length=request.hand.finger_length, preshape=preshape,
                          standoff=request.standoff)
    lap("hypotheses")

    viewpoint = np.asarray(request.viewpoint, float)
    up = None if request.up is None else np.asarray(request.up, float) / np.linalg.norm(request.up)
    support_height = request.filters.support.height
    if up is not None and support_height is None:
        support_height = float((points @ up).min())
    obstacles = [Box(b.center, np.asarray(b.rotation, float), b.extents)
                 for b in request.scene_boxes]
    context = Context(boxes, request.hand, request.filters, viewpoint, up, support_height,
                      obstacles, whole)
    criterion = request.criterion()
    if criterion == "whole" and whole is None and len(parts) > 1:
        raise InputError("box 'whole' needs whole_object: the plan has only the parts",
                         field="box", code="unavailable")
    order = order_boxes(criterion, boxes, points.mean(axis=0), viewpoint, up, whole)
    verdicts, filter_ms = run_all(hypotheses, context)
    lap("filters")

    # Grids, features and the learned scores of the hypotheses the heuristics keep, box by box
    # in the task's order until one keeps a hypothesis past the quality filter too (the task
    # falls back to the next box when that filter empties the first; later boxes are not
    # needed).
    kept = ~np.logical_or.reduce([v.removed for v in verdicts.values()])
    model = shipped(request.hand.type) if request.projection_cells == CELLS else None
    verdicts["quality"] = Verdict(np.zeros(len(hypotheses), dtype=bool))
    candidates = np.zeros(0, int)
    rows = np.zeros((0, request.projection_cells ** 2 + 3))
    learned = _learned(model, rows, candidates, verdicts["quality"], request)
    grids, quality_ms = {}, 0.0
    for b in order:
        which = np.flatnonzero(kept & (hypotheses.box == b))
        if not len(which):
            continue
        grids[b] = face_grids(boxes[b], points[parts[b].indices], request.projection_cells)
        block = features(hypotheses, which, grids, boxes)
        start = time.perf_counter()
        scores = _learned(model, block, which, verdicts["quality"], request)
        quality_ms += (time.perf_counter() - start) * 1e3
        candidates, rows = np.concatenate([candidates, which]), np.concatenate([rows, block])
        learned = {k: np.concatenate([v, scores[k]]) for k, v in learned.items()}
        if not verdicts["quality"].removed[which].all():
            break
    relaxed = None  # the box whose hypotheses the fallback keeps below the threshold
    if (request.filters.quality.fallback and len(candidates)
            and verdicts["quality"].removed[candidates].all()):
        relaxed = int(hypotheses.box[candidates[0]])  # the first box the heuristics keep
        first = candidates[hypotheses.box[candidates] == relaxed]
        verdicts["quality"].removed[first] = False
    filter_ms["quality"] = quality_ms
    position = np.full(len(hypotheses), -1)
    position[candidates] = np.arange(len(candidates))
    lap("projection")
    selection = _select(hypotheses, verdicts, order, criterion, request.task)
    survivors = np.flatnonzero(selection.kept)
    at = position[survivors]  # survivors are candidates
    scores = geometric_scores(hypotheses, survivors, grids, context)
    scores.update({k: v[at] for k, v in learned.items()})
    key = str(request.rank_by) if request.rank_by else ("vol" if model else "geometric")
    if key not in scores:
        why = ("no model is shipped" if model is None and request.projection_cells == CELLS
               else f"the model reads {CELLS}x{CELLS} grids" if model is None
               else f"the model {model.version} has no {key} output")
        raise InputError(f"rank_by {key!r} needs the learned model: {why}", field="rank_by",
                         code="unavailable")
    best = np.argsort(-scores[key], kind="stable")
    if request.twins_last and request.hand.type == HandType.parallel_jaw:
        best = _twins_last(survivors, best)
    best = best[: request.max_results]
    ranked = survivors[best]
    lap("rank")

    stages = [Stage(name=name, kept=kept, removed=removed, ms=filter_ms.get(name, 0.0))
              for name, kept, removed in selection.stages]
    explanation = None
    if not len(survivors):
        explanation = _explain(hypotheses, verdicts, selection, context, criterion)
    elif relaxed is not None:
        explanation = (f"no hypothesis of any box reaches the force-closure probability "
                       f"{request.filters.quality.min_force_closure:.2f}; filters.quality."
                       f"fallback ranks box {relaxed}'s without the threshold (see each "
                       "pre-grasp's scores.force_closure)")
    quaternions = hypotheses.quaternions(ranked)
    pregrasps = [
        _pregrasp(rank, int(h), hypotheses, quaternions[rank],
                  {k: float(v[i]) for k, v in scores.items()})
        for rank, (i, h) in enumerate(zip(best, ranked, strict=True))
    ]
    counts = {"used": len(points), "dropped_as_noise": len(decomposition.dropped)}
    if report is not None:
        counts.update(input=report.input, nonfinite=report.nonfinite)
        if report.output != len(points):
            counts["filled_behind"] = len(points) - report.output
    answer = Plan(
        pregrasps=pregrasps,
        rejected=selection.rejected,
        stages=stages,
        explanation=explanation,
        boxes=_boxes_out(parts, whole),
        decomposition=_steps_out(decomposition),
        points=counts,
        timings=timings,
        versions={"boxgrasp": __version__,
                  "model": _version(model)},
    )
    answer._features = rows[at[best]]
    lap("answer")
    timings["total"] = sum(v for k, v in timings.items() if k != "total")
    answer.timings = timings  # the model copied the dict; give it the finished one
    return answer


def _twins_last(survivors: np.ndarray, best: np.ndarray) -> np.ndarray:
    """``best`` (positions in ``survivors``, ranked) with every hypothesis whose 180° twin
    ranks higher moved after all the others, each part in its rank order. Hypothesis ``h``'s
    twin is ``h ± 2`` (same box and face, orientation ``(h % 4 + 2) % 4``), so ``h // 4`` and
    ``h % 2`` name the pair."""
    hypothesis = survivors[best]
    pair = hypothesis // 4 * 2 + hypothesis % 2
    _, first = np.unique(pair, return_index=True)  # the better of each pair
    lead = np.zeros(len(best), dtype=bool)
    lead[first] = True
    return np.concatenate([best[lead], best[~lead]])


def _learned(model: QualityModel | None, rows: np.ndarray, which: np.ndarray,
             verdict: Verdict, request: PlanRequest) -> dict[str, np.ndarray]:
    """The model's scores of the hypotheses ``which`` (feature ``rows``); the quality filter's
    ``verdict`` marks those whose force closure is below the threshold, where the box's
    dimensions lie within the model's training data (``in_domain``)."""
    if model is None:
        return {}
    learned = model.predict(rows, request.chosen_preshape())
    known = model.in_domain(rows)
    learned["in_domain"] = known.astype(float)
    settings = request.filters.quality
    if settings.enabled:
        # The model judges only boxes like those it was trained on; elsewhere it would guess.
        closure = learned["force_closure"]
        low = (closure < settings.min_force_closure) & known
        verdict.removed[which[low]] = True
        for i, value in zip(which[low], closure[low], strict=True):
            verdict.codes[int(i)] = "low_force_closure"
            verdict.reasons[int(i)] = (f"predicted force-closure probability {value:.2f} is "
                                       f"below {settings.min_force_closure:.2f}")
    return learned


class _Stopwatch:
    """Milliseconds per named stage, each from the end of the previous one."""

    def __init__(self, timings: dict[str, float] | None = None) -> None:
        self.timings = {} if timings is None else timings
        self.clock = time.perf_counter()

    def __call__(self, name: str) -> None:
        now = time.perf_counter()
        self.timings[name] = (now - self.clock) * 1e3
        self.clock = now


class _Selection:
    def __init__(self, kept, chosen, stages, rejected, remaining_before):
        self.kept = kept
        self.chosen = chosen
        self.stages = stages
        self.rejected = rejected
        self.remaining_before = remaining_before  # filter -> indices it saw


def _select(h: Hypotheses, verdicts: dict[str, Verdict], order: list[int], criterion, task):
    """The task filter with fallback: the first box in the criterion's order whose hypotheses
    survive the other filters is the task's box; counts and blame follow :data:`ORDER`."""
    removed_any = np.zeros(len(h), dtype=bool)
    for verdict in verdicts.values():
        removed_any |= verdict.removed
    chosen = next((b for b in order if (~removed_any & (h.box == b)).any()), order[0])
    current = h.box == chosen
    stages = [("task", int(current.sum()), int((~current).sum()))]
    remaining_before = {}
    blame = np.full(len(h), "", dtype=object)
    blame[~current] = "task"
    for name in ORDER[1:]:
        remaining_before[name] = np.flatnonzero(current)
        hit = current & verdicts[name].removed
        blame[hit] = name
        current = current & ~hit
        stages.append((name, int(current.sum()), int(hit.sum())))
    what = f"box {chosen}" if isinstance(criterion, int) else f"the {criterion} box"
    fallback = "" if chosen == order[0] else (
        f" (boxes {', '.join(map(str, order[:order.index(chosen)]))} come first but keep no "
        "hypothesis)")
    rejected = []
    # Python lists, not numpy scalars, in the per-rejection loop.
    later = ORDER[1:]
    flags = np.array([verdicts[n].removed for n in later]).T.tolist()  # (H, filters)
    boxes, degrees = h.box.tolist(), h.orientation_deg.astype(int).tolist()
    for i in np.flatnonzero(blame != "").tolist():
        name = blame[i]
        also = [n for n, f in zip(later, flags[i], strict=True) if f and n != name]
        if name == "task":
            code = "not_task_box"
            reason = (f"box {boxes[i]} is not the task's box: {task} uses {what}, "
                      f"box {chosen}{fallback}")
        else:
            code, reason = verdicts[name].codes[i], verdicts[name].reasons[i]
        rejected.append({"hypothesis": i, "box": boxes[i], "face": h.face_name(i),
                         "orientation_deg": degrees[i], "filter": name, "code": code,
                         "reason": reason, "also": also})
    # One validation call for the whole list: pydantic-core loops in Rust.
    return _Selection(current, chosen, stages, _REJECTIONS.validate_python(rejected),
                      remaining_before)


def _explain(h: Hypotheses, verdicts, selection: _Selection, ctx: Context, criterion) -> str:
    """Which filter removed the last candidates, and the smallest change that would keep one."""
    last = next(name for name, kept, removed in reversed(selection.stages) if removed and
                (name == "task" or kept == 0))
    if last == "task":
        return "the decomposition has no box to grasp"
    seen = selection.remaining_before[last]
    box = selection.chosen
    head = (f"no pre-grasp left: the {last} filter removed the last {len(seen)} hypotheses of "
            f"box {box}, and no other box keeps any")
    s = ctx.settings
    if last == "size":
        need = h.width[seen] + 2 * s.size.clearance
        hint = (f"the smallest required opening is {need.min():.3f} m (with "
                f"{s.size.clearance:.3f} m clearance each side); the hand opens "
                f"{ctx.hand.max_opening:.3f} m")
    elif last in ("occlusion", "blocking"):
        hint = (f"every remaining face or finger contact is covered by more than "
                f"{s.occlusion.max_covered:.0%}; raise filters.occlusion.max_covered or disable "
                f"filters.{last}")
    elif last == "visibility":
        normal = -h.approach[seen]
        ray = ctx.viewpoint - h.target[seen]
        cos = np.einsum("ij,ij->i", normal, ray) / np.linalg.norm(ray, axis=1)
        hint = (f"the face most turned to the camera is at "
                f"{np.degrees(np.arccos(np.clip(cos.max(), -1, 1))):.0f}°; it must be below "
                f"{np.degrees(np.arccos(s.visibility.min_cos)):.0f}°")
    elif last == "support":
        hint = ("every remaining approach comes from below the support plane or puts a "
                "fingertip under it; check `up` and filters.support.height")
    elif last == "quality":
        hint = (f"the learned model gives every remaining hypothesis a force-closure "
                f"probability below {s.quality.min_force_closure:.2f}; lower "
                "filters.quality.min_force_closure or disable filters.quality")
    elif last == "approach_cone":
        closest = cone_angles(h.approach[seen], ctx).min()
        hint = (f"the closest approach is {closest:.0f}° from the cone axis; the cone allows "
                f"{s.approach_cone.max_angle_deg:.0f}°")
    else:
        hint = ("the hand collides with another box at every remaining pose; a smaller hand or "
                "filters.collision.clearance would change that")
    return f"{head}; {hint}"


def geometric_scores(h: Hypotheses, which: np.ndarray, grids: dict[int, np.ndarray],
                     ctx: Context) -> dict[str, np.ndarray]:
    """The ranking until the learned model lands, each term in [0, 1]:

    * ``view``: cosine between the face normal and the direction to the camera (seen faces are
      measured, unseen ones inferred);
    * ``fit``: opening left over, ``1 - (width + 2·clearance) / max_opening``;
    * ``fill``: share of the face's projection-grid cells that hold points (data behind it);
    * ``geometric = fill · (0.5 + 0.5·view) · (0.5 + 0.5·fit)``.
    """
    if not len(which):
        return {k: np.zeros(0) for k in ("geometric", "view", "fit", "fill")}
    normal = -h.approach[which]
    ray = ctx.viewpoint - h.target[which]
    view = np.clip(np.einsum("ij,ij->i", normal, ray) / np.linalg.norm(ray, axis=1), 0, 1)
    need = h.width[which] + 2 * ctx.settings.size.clearance
    fit = np.clip(1 - need / ctx.hand.max_opening, 0, 1)
    fill = np.array([(grids[int(h.box[i])][int(h.face[i])] < EMPTY).mean() for i in which])
    return {"geometric": fill * (0.5 + 0.5 * view) * (0.5 + 0.5 * fit), "view": view,
            "fit": fit, "fill": fill}


def _pregrasp(rank: int, i: int, h: Hypotheses, quaternion, scores) -> Pregrasp:
    return Pregrasp(
        rank=rank, hypothesis=i, box=int(h.box[i]), face=h.face_name(i),
        orientation_deg=int(h.orientation_deg[i]), preshape=h.preshape,
        position=h.position[i].tolist(), quaternion=quaternion.tolist(),
        approach=h.approach[i].tolist(), closing=h.closing[i].tolist(),
        width=float(h.width[i]), target=h.target[i].tolist(), standoff=h.standoff[i].tolist(),
        contact_faces=[FACE_NAMES[int(f)] for f in h.contact[i]], scores=Scores(**scores),
    )


def _boxes_out(parts, whole: int | None) -> list[BoxOut]:
    return [BoxOut(id=i, center=p.box.center.tolist(), rotation=p.box.rotation.tolist(),
                   extents=p.box.extents.tolist(), volume=p.box.volume, points=p.count,
                   whole=i == whole)
            for i, p in enumerate(parts)]


def _steps_out(decomposition: Decomposition) -> list[StepOut]:
    return [StepOut(step=s.index, node=s.node, points=s.points, code=s.code,
                    accepted=s.accepted, gain=s.gain, lookahead_gain=s.lookahead_gain,
                    children=list(s.children), dropped=s.dropped, reason=s.reason)
            for s in decomposition.steps]

