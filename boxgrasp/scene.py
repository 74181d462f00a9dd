"""Step 1 of the method: what arrived → points → scene → the object(s) to plan for.

Every input takes the same road (``../shared/DESIGN.md``):

1. **Points** (:class:`View`): a cloud (``(N, 3)``, or ``(H, W, 3)`` organized with NaN holes),
   a depth image or a stereo pair. Validated here, at the door, once: non-finite rows are
   dropped and counted, coordinates are bounded; an image or an organized cloud keeps the
   pixel each point came from.
2. **Scene** (:func:`targets`): the support plane (:mod:`boxgrasp.segment`: found and removed
   when one carries the rest), the objects (Euclidean clusters), the chosen one — the
   largest, the one nearest ``segmentation.object_point``, or all — with the others' boxes as
   obstacles and the plane's height as the support filter's.
3. **Object**: one camera's view of it is filled behind its visible surface
   (:func:`fill_behind`), so that the boxes approximate a solid; with ``up``, inside the
   upright box it stands in (which is then the whole object's box).

Which clouds are one view: an image and an organized cloud always are; an unorganized cloud
is when almost none of its points hide behind another as seen from ``viewpoint``
(:func:`hidden_share` at most :data:`ONE_VIEW_HIDDEN`): a merged cloud of several views or
points sampled all over a mesh are not, and are not filled.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from boxgrasp.box import Box, plane_basis, scene_boxes
from boxgrasp.compiled import compiled
from boxgrasp.errors import InputError
from boxgrasp.limits import MAX_COORDINATE
from boxgrasp.mvbb import fit_columns, upright_box
from boxgrasp.points import (
    MIN_POINTS,
    column_max,
    column_mean,
    column_min,
    column_sum,
    greatest_at,
    least_at,
    minus,
    pick,
    plus,
    row_all,
    row_min,
    row_norm,
)
from boxgrasp.schema import Calibration, PlanRequest, SceneBox, StereoOptions
from boxgrasp.segment import choose, furniture, segment

#: An unorganized cloud is one camera's view when at most this share of its points lie
#: behind another point as seen from the viewpoint (see :func:`hidden_share`).
ONE_VIEW_HIDDEN = 0.1


@dataclass(frozen=True)
class View:
    """One observation as points: ``points (N, 3)``, all finite (float32 for images and the
    binary formats, float64 for JSON), and, for an image or an organized cloud, the flat index
    ``pixels (N,)`` of each point's pixel in an image of ``shape`` (height, width).
    ``camera``: the camera's position when the input says it (images), ``noise``: each
    point's depth uncertainty (m, stereo), ``received``: points (or pixels) that arrived,
    ``nonfinite``: rows dropped for NaN or infinite coordinates."""

    points: np.ndarray
    received: int
    nonfinite: int = 0
    pixels: np.ndarray | None = None
    shape: tuple[int, int] | None = None
    camera: np.ndarray | None = None
    noise: np.ndarray | None = None

    @property
    def organized(self) -> bool:
        return self.pixels is not None


@dataclass
class Target:
    """One object to plan for: its ``points (M, 3)`` float64 (filled behind when one view),
    the ``request`` as the selection reads it (viewpoint, support height and the other
    objects' boxes filled in), the upright ``whole_box`` a view was filled in (None
    otherwise), the point ``counts`` of the plan and the ``scene`` report."""

    points: np.ndarray
    request: PlanRequest
    whole_box: Box | None
    counts: dict[str, int]
    scene: dict
    cloud: dict | None = None


def sample(points: np.ndarray, count: int) -> list[list[float]]:
    """At most ``count`` of ``points (N, 3)`` (an even stride), rounded to 0.1 mm, as lists."""
    if count <= 0 or not len(points):
        return []
    return np.round(points[:: max(1, -(-len(points) // count))], 4).tolist()


# --- the door ----------------------------------------------------------------------------------

def from_points(points, *, field: str = "points") -> View:
    """A cloud ``(N, 3)``, or organized ``(H, W, 3)`` (an image's pixels, NaN where it saw
    nothing), validated: non-finite rows dropped and counted, at least :data:`MIN_POINTS`
    left, every coordinate within ±:data:`MAX_COORDINATE` m. Float32 input stays float32."""
    try:
        array = np.asarray(points)
        if array.dtype.kind not in "fiu":
            array = array.astype(np.float64)
    except (TypeError, ValueError) as error:
        raise InputError(f"{field} must be an array of numbers: {error}", field=field,
                         code="bad_type") from None
    shape = None
    if array.ndim == 3 and array.shape[2] == 3:
        shape = array.shape[:2]
        array = array.reshape(-1, 3)
    if array.ndim != 2 or array.shape[1] != 3:
        raise InputError(f"{field} must have shape (N, 3) or (H, W, 3), got {array.shape}",
                         field=field, code="bad_shape")
    if array.dtype.kind != "f":
        array = array.astype(np.float64)
    received = len(array)
    pixels = None
    if np.isfinite(array.sum()):  # one pass: a NaN or inf makes the sum non-finite
        if shape is not None:
            pixels = np.arange(received)
    else:
        finite = np.flatnonzero(row_all(np.isfinite(array)))
        array = pick(array, finite)
        if shape is not None:
            pixels = finite
    _check(array, field, received)
    return View(array, received, received - len(array), pixels, shape)


def _check(points: np.ndarray, field: str, received: int) -> None:
    if len(points) < MIN_POINTS:
        dropped = received - len(points)
        detail = f" after dropping {dropped} non-finite points" if dropped else ""
        raise InputError(f"{field} has {len(points)} usable points{detail}; at least "
                         f"{MIN_POINTS} are needed", field=field, code="too_few_points")
    largest = float(np.abs(points).max())
    if largest > MAX_COORDINATE:
        raise InputError(f"{field} has coordinates beyond ±{MAX_COORDINATE:g} m (the largest "
                         f"is {largest:.3g} m)", field=field, code="out_of_range")


def from_images(*, left: np.ndarray | None = None, right: np.ndarray | None = None,
                depth: np.ndarray | None = None, calibration: Calibration | Mapping,
                stereo: StereoOptions | None = None) -> View:
    """A depth image (``depth``: ``(H, W)``, times ``calibration.depth_scale`` metres) or a
    stereo pair (``left``, ``right``: ``(H, W)`` or ``(H, W, 3)`` uint8; rectified, or with
    the full calibration to rectify it) as points, in the left camera's frame or the world's
    (``calibration.camera_to_world``). See :mod:`boxgrasp.stereo`."""
    from boxgrasp.stereo import (
        disparity,
        matcher_parameters,
        points_from_depth,
        points_from_disparity,
        rectify,
        trim_edges,
        untextured,
    )

    stereo = stereo or StereoOptions()
    try:
        calibration = Calibration.model_validate(calibration)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(["calibration", *(str(p) for p in first["loc"])])
        raise InputError(f"{where}: {first['msg']}", field=where, code="invalid") from None
    pose = None if calibration.camera_to_world is None else np.asarray(
        calibration.camera_to_world, float)
    noise = None
    if depth is not None:
        image = np.asarray(depth)
        _check_size("depth", image, calibration)
        fx, fy, cx, cy = _intrinsics(calibration)
        scale = calibration.depth_scale or (0.001 if image.dtype.kind in "ui" else 1.0)
        cloud = points_from_depth(image, fx, fy, cx, cy, depth_scale=scale, near=stereo.near,
                                  far=stereo.far, camera_to_world=pose)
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
        if stereo.min_texture > 0:
            disp[untextured(left, parameters["blockSize"], stereo.min_texture)] = np.nan
        cloud = points_from_disparity(disp, fx, fy, cx, cy, baseline, near=stereo.near,
                                      far=stereo.far, camera_to_world=pose)
        noise = cloud.depth_sigma(fx, baseline)
    else:
        raise InputError("send a stereo pair (left and right) or a depth image", field="left",
                         code="missing")
    received = int(np.prod(cloud.shape))
    _check(cloud.points, "depth" if depth is not None else "left", received)
    camera = np.zeros(3) if pose is None else pose[:3, 3].copy()
    return View(cloud.points, received, 0, cloud.pixels, cloud.shape, camera, noise)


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


# --- the scene ---------------------------------------------------------------------------------

def targets(view: View, request: PlanRequest) -> list[Target]:
    """The objects of ``view`` to plan for, as ``request`` chooses them (``segmentation``),
    each with its request completed: the viewpoint (the request's, else the camera's), the
    support plane's height under it, and the other objects' boxes."""
    options = request.segmentation
    up = request.unit_up()
    viewpoint = (np.asarray(request.viewpoint, float)
                 if "viewpoint" in request.model_fields_set or view.camera is None
                 else view.camera)
    threshold = (options.plane_threshold if view.noise is None
                 else np.maximum(options.plane_threshold, 3 * view.noise))
    segmentation = segment(view.points, up=up, viewpoint=viewpoint, plane_threshold=threshold,
                           remove_plane=options.remove_plane, workspace=options.workspace,
                           tolerance=options.tolerance, min_cluster=options.min_cluster)
    near = None if options.object_point is None else np.asarray(options.object_point, float)
    # A tray, the robot's furniture (a shelf it sends as a scene box): not what `largest` picks.
    passed = furniture(segmentation, view.points, scene_boxes(request.scene_boxes),
                       options.tolerance)
    chosen = choose(segmentation, view.points, options.object, near, passed)
    objects = [pick(view.points, o).astype(np.float64, copy=False) for o in segmentation.objects]
    # Other objects are obstacles for the collision filter: their boxes (only those that are
    # another chosen object's obstacle are fitted).
    others = {i: fit_columns(np.ascontiguousarray(points.T))
              for i, points in enumerate(objects) if any(i != c for c in chosen)}
    # A tray an object stands in holds it: its one box would too. For the objects it carries
    # it is the columns of its walls (:func:`column_boxes`), its bottom their support.
    walls = {i: column_boxes(objects[i], segmentation.plane, segmentation.support_of(c),
                             threshold)
             for c in chosen if (i := segmentation.carrier_of(c)) is not None}
    report = segmentation.report()
    if passed:
        report["furniture"] = passed
    if view.shape is not None:
        report["pixels"] = int(np.prod(view.shape))
    report["valid_points"] = len(view.points)
    out = []
    for index in chosen:
        points = objects[index]
        carrier = segmentation.carrier_of(index)
        scene = [SceneBox(center=b.center.tolist(), rotation=b.rotation.tolist(),
                          extents=b.extents.tolist())
                 for i, b in others.items() if i != index and i != carrier]
        if carrier is not None:
            scene += walls[carrier]
        filters = request.filters
        floor = filters.support.height
        if up is not None and floor is None:
            plane = segmentation.plane
            if plane is not None:  # the table found under it, not the object's own bottom
                # (or what carries it: a tray's or a bowl's bottom; at its height along the
                # plane's normal)
                carried = segmentation.support_of(index)
                level = plane.offset if carried is None else carried
                center = column_mean(points)
                foot = center - (plane.normal @ center - level) * plane.normal
                floor = float(foot @ up)
            else:
                floor = float((points @ up).min())
            # Copies of what changes only: the request's other parts are shared, not changed.
            filters = filters.model_copy(update={
                "support": filters.support.model_copy(update={"height": floor})})
        one = request.model_copy(update={"scene_boxes": [*request.scene_boxes, *scene],
                                         "viewpoint": viewpoint.tolist(), "filters": filters})
        hidden = None
        fill = request.fill_behind
        if fill is None:
            if view.organized:
                fill = True
            else:
                hidden = hidden_share(points, viewpoint)
                fill = hidden <= ONE_VIEW_HIDDEN
        box = upright_box(points, up, floor) if fill and up is not None else None
        filled = fill_behind(points, viewpoint, up=up, floor=floor, box=box) if fill else points
        counts = {"input": view.received, "nonfinite": view.nonfinite, "object": len(points)}
        if len(filled) > len(points):
            counts["filled_behind"] = len(filled) - len(points)
        detail = {"object": index, "one_view": bool(fill if hidden is None
                                                    else hidden <= ONE_VIEW_HIDDEN),
                  "filled_behind": bool(fill), "support_height": floor,
                  "obstacles": [b.model_dump() for b in scene]}
        if hidden is not None:
            detail["hidden_share"] = round(float(hidden), 4)
        if view.organized:
            detail["object_pixels"] = len(segmentation.objects[index])
        cloud = None
        if request.return_points:  # for a viewer: what the camera saw, the object apart
            rest = np.ones(len(view.points), dtype=bool)
            rest[segmentation.objects[index]] = False
            cloud = {"object": sample(points, request.return_points),
                     "scene": sample(view.points[rest], request.return_points)}
        out.append(Target(filled, one, box, counts, {**report, **detail}, cloud))
    return out


#: The side (m) of the columns a tray's walls are cut into as obstacles (:func:`column_boxes`).
WALL_CELL = 0.02


def column_boxes(points: np.ndarray, plane, level: float, threshold) -> list[SceneBox]:
    """Obstacle boxes of a tray (``points``: its walls and bottom) for an object standing in
    it on its bottom at ``level`` (along the plane's normal): its points above the bottom
    (by the plane ``threshold``) in columns of :data:`WALL_CELL` seen along the normal, each
    column a box filling its cell, as high as its points (its bottom left to the support
    filter)."""
    normal = plane.normal
    limit = float(np.median(threshold))
    height = points @ normal
    walls = points[height >= level + limit]
    if not len(walls):
        return []
    basis = plane_basis(normal)
    flat = walls @ basis
    up_ = walls @ normal
    cells = np.floor(flat / WALL_CELL).astype(np.int64)
    _, column = np.unique(cells, axis=0, return_inverse=True)
    column = column.ravel()
    count = int(column.max()) + 1
    cell = np.zeros((count, 2), dtype=np.int64)
    cell[column] = cells  # each column's cell
    # The whole cell along the plane (a wall seen from one side gives its face, not its
    # thickness), the points' height; columns of fewer than 3 points are noise.
    low = np.column_stack([cell * WALL_CELL, least_at(column, up_, count)])
    high = np.column_stack([(cell + 1) * WALL_CELL, greatest_at(column, up_, count)])
    keep = np.bincount(column, minlength=count) >= 3
    rotation = np.column_stack([basis, normal])  # columns: the box's axes
    centers = ((low + high) / 2)[keep] @ rotation.T
    extents = np.maximum(high - low, 1e-3)[keep]
    axes = rotation.tolist()
    boxes = [SceneBox(center=c, rotation=axes, extents=e)
             for c, e in zip(centers.tolist(), extents.tolist(), strict=True)]
    return boxes


def hidden_share(points: np.ndarray, viewpoint, tolerance: float = 0.015,
                 slope: float = 3.0, sample: int = 8192) -> float:
    """The share of ``points (N, 3)`` (an even stride of at most ``sample`` of them) that lie
    behind another point as seen from ``viewpoint (3,)``: a z-buffer over view directions, in
    bins of about twice the points' angular spacing; a point is hidden when it is farther than
    its bin's nearest by more than ``tolerance`` (depth noise) plus ``slope`` bin widths (a
    surface seen at up to ~70° to its normal spans that much depth within one bin). Points
    behind the viewpoint count as hidden. About 0 for one camera's view, near half for points
    all over an object."""
    points = points[:: max(1, len(points) // sample)]
    rays = minus(points, np.asarray(viewpoint, float))
    forward = column_sum(rays)
    if not np.linalg.norm(forward) > 0:
        return 1.0
    forward /= np.linalg.norm(forward)
    right, down = plane_basis(forward).T
    depth = rays @ forward
    front = depth > 1e-6
    if front.sum() < MIN_POINTS:
        return 1.0
    ahead = pick(rays, front)
    u = (ahead @ right) / depth[front]
    v = (ahead @ down) / depth[front]
    r = row_norm(ahead)
    # The angular spacing from the area the points cover (occupied cells of a coarse grid).
    low = np.array([u.min(), v.min()])
    span = np.maximum(np.array([u.max(), v.max()]) - low, 1e-9)
    coarse = 48
    cu, cv = (np.minimum(((c - low[k]) / span[k] * coarse).astype(np.int64), coarse - 1)
              for k, c in enumerate((u, v)))
    occupied = int(np.count_nonzero(np.bincount(cu * coarse + cv, minlength=coarse ** 2)))
    size = 2 * np.sqrt(occupied * (span[0] / coarse) * (span[1] / coarse) / len(u))
    iu = ((u - low[0]) / size).astype(np.int64)
    iv = ((v - low[1]) / size).astype(np.int64)
    key = iu * (int(iv.max()) + 1) + iv
    if int(key.max()) >= 8 * len(key):  # sparse bins: number the occupied ones
        key = np.unique(key, return_inverse=True)[1].ravel()
    nearest = least_at(key, r, int(key.max()) + 1)  # each bin's nearest point
    ahead = r - nearest[key]
    hidden = (ahead > tolerance + slope * size * r).sum() + (~front).sum()
    return float(hidden) / len(points)


#: At most about this many of a view's points (an even stride, up to twice as many) are pushed
#: behind it: the volume needs no more, and the decomposition's hulls and the grids cost less
#: with fewer (2048 instead of 8192: the plan's median over the 18 views of ``bench/views.py``
#: 10.3x -> 9.0x a hull, first tries the same within a trial or two on the old validation
#: and household objects).
FILL_SEEDS = 2048


def fill_behind(points: np.ndarray, viewpoint, layers: int = 2, max_seeds: int = FILL_SEEDS, *,
                up=None, floor: float | None = None, box: Box | None = None) -> np.ndarray:
    """A single view's points ``(N, 3)`` and ``layers`` copies of (an even stride of at most
    ``max_seeds`` of) them, pushed along their view rays (from ``viewpoint``) evenly up to the
    far side of a box around the cloud: its minimum-volume box, or — with ``up`` known — the
    smallest box standing upright (:func:`~boxgrasp.mvbb.upright_box`), reaching down to the
    support plane at height ``floor`` (along ``up``) when that is given.

    A camera sees the front surface of a solid; the box decomposition, which measures volume,
    would otherwise cut that surface into thin layers (each visible face is a flat box). The
    filled cloud stands for the volume the camera could not see, bounded by the box the points
    already span, so the boxes approximate the solid. From an oblique camera the minimum-volume
    box of a surface leans along the view; an object at rest stands on its support, so with
    ``up`` the box it is filled in stands too. ``box``: that box, when the caller has it.
    """
    if layers < 1:
        return points
    if box is None:
        box = (fit_columns(np.ascontiguousarray(points.T)) if up is None
               else upright_box(points, up, floor))
    local = box.to_local(points[:: max(1, len(points) // max_seeds)])
    eye = box.to_local(np.asarray(viewpoint, float)[None])[0]
    rays = minus(local, eye)
    rays /= np.maximum(row_norm(rays), 1e-12)[:, None]
    half = box.half_extents
    with np.errstate(divide="ignore", invalid="ignore"):
        exit_at = np.where(rays > 0, plus(-local, half) / rays,  # half - local
                           np.where(rays < 0, plus(-local, -half) / rays, np.inf))
    depth = np.clip(row_min(exit_at), 0.0, None)  # distance to the box's far side
    steps = depth[:, None] * (np.arange(1, layers + 1) / layers)  # (N, layers)
    behind = box.to_world((local[:, None] + rays[:, None] * steps[:, :, None]).reshape(-1, 3))
    if up is not None:
        behind = behind[~in_cavity(points, behind, up)]
    return np.concatenate([points, behind])


#: A cavity: cells of the view's height map (seen along ``up``, :data:`CAVITY_CELL` square)
#: at least :data:`CAVITY_DEPTH` below the rim that encloses them.
CAVITY_CELL = 0.005
CAVITY_DEPTH = 0.015


@compiled("f8[:, ::1](f8[:, ::1])")
def _flood(level):  # pragma: no cover - compiled; see in_cavity
    """The rim level around each cell of the height map ``level (n, m)`` (-inf where nothing
    was seen): the map flooded from its border, -inf there, by morphological reconstruction
    by erosion — ``flood = max(level, the least of flood's 3 x 3 neighbourhood)`` for the
    inner cells, from +inf, repeated until nothing changes (scipy's ``grey_erosion(size=3)``
    for the least; the same sweeps as in numpy, so the same fixed point)."""
    n, m = level.shape
    flood = np.full((n, m), np.inf)
    flood[0, :], flood[n - 1, :] = -np.inf, -np.inf
    flood[:, 0], flood[:, m - 1] = -np.inf, -np.inf
    spread = flood.copy()
    for _ in range(n + m):
        changed = False
        for i in range(1, n - 1):
            for j in range(1, m - 1):
                least = flood[i - 1, j - 1]
                for di in range(-1, 2):
                    for dj in range(-1, 2):
                        least = min(least, flood[i + di, j + dj])
                value = max(level[i, j], least)
                spread[i, j] = value
                changed = changed or value != flood[i, j]
        if not changed:
            break
        flood, spread = spread, flood
    return flood


def in_cavity(seen: np.ndarray, filled: np.ndarray, up) -> np.ndarray:
    """``(F,)`` bool: which of the ``filled (F, 3)`` points lie in the open cavity of a
    container the view ``seen (N, 3)`` looks into. An oblique camera sees over a cup's rim
    into it: seen from above (along ``up``), the inside is a basin of the view's height map,
    cells at least :data:`CAVITY_DEPTH` below the rim around them (those it saw, at the bottom
    or the far wall, and those the near wall hid). The camera saw the air above what it saw
    at the bottom, and a cup is open above its bottom, so filled points above the basin's
    floor are air; filling the view behind its surface would have made the cup solid."""
    up = np.asarray(up, float) / np.linalg.norm(up)
    plane = plane_basis(up)
    flat = seen @ plane
    low = column_min(flat) - 2 * CAVITY_CELL  # a margin of outside cells all round
    cells = (minus(flat, low) / CAVITY_CELL).astype(np.int64)
    shape = tuple(column_max(cells) + 3)
    if np.prod(shape) > 1 << 20:  # larger than a table: not one container
        return np.zeros(len(filled), dtype=bool)
    key = cells[:, 0] * shape[1] + cells[:, 1]
    height = greatest_at(key, seen @ up, int(np.prod(shape))).reshape(shape)
    seen_cell = np.isfinite(height)
    # The rim level around each cell: flood the map from its border (morphological
    # reconstruction by erosion), what is not seen counting as low as the table.
    flood = _flood(np.where(seen_cell, height, -np.inf))
    with np.errstate(invalid="ignore"):  # -inf - -inf: outside, no basin
        basin = flood - np.where(seen_cell, height, -np.inf) >= CAVITY_DEPTH
    if not basin.any():
        return np.zeros(len(filled), dtype=bool)
    bottom = height[basin & seen_cell].min() if (basin & seen_cell).any() else -np.inf
    floor = np.where(seen_cell, height, bottom)
    where = (minus(filled @ plane, low) / CAVITY_CELL).astype(np.int64)
    inside = row_all((where >= 0) & (where < shape))
    index = np.where(inside[:, None], where, 0)
    cell = index[:, 0] * shape[1] + index[:, 1]
    return inside & basin.ravel()[cell] & (filled @ up > floor.ravel()[cell] + CAVITY_CELL)
