"""The wire contract: the plan request and the plan, as pydantic models.

One module, imported by :func:`boxgrasp.plan.plan`, the service and the clients, so the contract
is written once (field names as in ``../shared/DESIGN.md``; add fields freely, rename none).
Vectors are ``[x, y, z]`` in metres in the frame of the input points; quaternions ``[x, y, z, w]``.
"""

from __future__ import annotations

import base64
import binascii
from enum import StrEnum
from typing import Annotated, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    field_validator,
    model_validator,
)

from boxgrasp.decompose import GAIN
from boxgrasp.errors import InputError
from boxgrasp.limits import MAX_COORDINATE, MAX_SCENE_BOXES
from boxgrasp.projection import CELLS

#: The least time budget a request may set (ms).
MIN_DEADLINE_MS = 100.0
#: The band (m) an edge part takes off each end of a box too wide for the hand (the request's
#: ``edge_band``), and the least one: a plan that would be empty is made again with half the
#: band when that is not less.
EDGE_BAND = 0.025
MIN_EDGE_BAND = 0.01
#: A parallel jaw's pre-grasp whose ``scores.taper`` is above this ranks after those at or
#: below it (``taper_last``; :func:`boxgrasp.ranking.pad_taper`). The top three pre-grasps of
#: the training objects' scenes (``training``, seeds 0–1, 652 executed): 91 % held in all,
#: 74 % of the 126 above 1.5, and those hold 33 of the 58 that failed; most fail by squeezing
#: out sideways (``bench/results/household.md``, "Pads on a narrowing flank").
TAPER_LIMIT = 1.5
Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE,
                                    allow_inf_nan=False)]
Vector = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
#: A vector of an answer: what the planner computed, not checked against the input's bounds
#: (the box of a cloud at the bound reaches past it).
Point = Annotated[list[float], Field(min_length=3, max_length=3)]
Extents = Annotated[list[Annotated[float, Field(gt=0, le=MAX_COORDINATE)]],
                    Field(min_length=3, max_length=3)]


class Model(BaseModel):
    model_config = ConfigDict(extra="forbid", use_enum_values=True)


def _section(model: type[BaseModel]):
    """A settings section's default: made afresh for each request, shown in the schema as
    before. (Given as an instance, pydantic deep-copies the default into every request: some
    0.2 ms a plan for the filters' and the hand's.)"""
    return Field(default_factory=model,
                 json_schema_extra={"default": model().model_dump(mode="json")})


class Task(StrEnum):
    pick = "pick"
    show = "show"
    push = "push"
    handover = "handover"
    place = "place"


class Criterion(StrEnum):
    any = "any"  # every box: their survivors ranked together by the learned quality
    largest = "largest"
    smallest = "smallest"
    outermost = "outermost"
    innermost = "innermost"
    top = "top"
    bottom = "bottom"
    nearest = "nearest"
    whole = "whole"  # the box around the whole object (see PlanRequest.whole_object)


class Preshape(StrEnum):
    backup = "backup"  # power grasp: approach to contact, retreat a little, close all fingers
    pincher = "pincher"  # precision grasp: fingertips close on the face centres
    # Both: every hypothesis in each pre-shape, ranked together by the model's predicted
    # success (with no model: backup).
    auto = "auto"


class HandType(StrEnum):
    parallel_jaw = "parallel_jaw"
    three_finger = "three_finger"
    five_finger = "five_finger"


#: Task -> (box criterion, pre-shape): pick and show as the paper's T1 and T2, except that
#: pick ranks every box's grasps together (``any``) where the paper takes the largest box: at
#: true size the largest box is often the whole object, as wide as the hand opens, and its
#: grasps fail where a part's hold (``box: "largest"`` is the paper's rule); and pick takes
#: each hypothesis in both pre-shapes (``auto``), the model's predicted success choosing,
#: where the paper's T1 used the power grasp (``preshape: "backup"``).
TASKS: dict[str, tuple[str, str]] = {
    "pick": ("any", "auto"),
    "show": ("outermost", "pincher"),
    "push": ("nearest", "backup"),
    "handover": ("outermost", "pincher"),
    "place": ("top", "backup"),
}


class Hand(Model):
    """The gripper. Defaults: a parallel-jaw hand like the Franka Panda's."""

    type: HandType = Field(HandType.parallel_jaw, description="kind of hand")
    max_opening: float = Field(0.08, gt=0, le=0.5, description="widest finger opening, m")
    min_opening: float = Field(0.0, ge=0, le=0.5, description="narrowest useful opening, m")
    finger_length: float = Field(0.05, gt=0, le=0.3, description="palm to fingertip, m")
    finger_width: float = Field(0.02, gt=0, le=0.1, description="finger size across, m")
    palm_width: float = Field(0.2, gt=0, le=0.5, description="palm size across the fingers, m")
    palm_depth: float = Field(0.092, gt=0, le=0.3, description=(
        "palm size along the approach, m (the Panda hand's, from its flange mount to the "
        "fingers' joints)"))
    palm_thickness: float = Field(0.065, gt=0, le=0.3, description=(
        "palm size across both the approach and the closing direction, m"))

    @model_validator(mode="after")
    def _openings(self) -> Hand:
        if self.min_opening >= self.max_opening:
            raise ValueError(
                f"min_opening {self.min_opening} m must be below max_opening {self.max_opening} m"
            )
        return self


class Switch(Model):
    enabled: bool = True


class SizeFilter(Switch):
    clearance: float = Field(0.01, ge=0, le=0.1, description=(
        "opening kept free each side of what the fingers close on, where the hand opens that "
        "far (the pre-grasp's opening), m"))
    min_clearance: float = Field(0.002, ge=0, le=0.1, description=(
        "the least opening free each side: a face wider than the hand's opening less twice "
        "this goes, m"))
    unseen: float = Field(0.01, ge=0, le=0.1, description=(
        "the hand opens this much more (as far as it opens) where a finger's contact face is "
        "turned away from the camera (the closing more than 60° from square to the view): one "
        "view sees the near side, the far one is a guess that errs short, m"))


class VisibilityFilter(Switch):
    min_cos: float = Field(0.0, ge=-1, le=1, description=(
        "a face is visible when the cosine between its outward normal and the direction to the "
        "viewpoint exceeds this (0: turned towards the camera, the paper's rule)"))
    edge_on_cos: float = Field(-0.2, ge=-1, le=1, description=(
        "when no face the camera saw leaves a grasp, faces it saw edge-on are allowed: those "
        "whose cosine exceeds this (-0.2: up to 101.5° from the view ray); the explanation says "
        "so. Set it to min_cos to turn the fallback off"))
    effector_viewpoint: Vector | None = Field(
        None, description="second viewpoint (the end effector's); a face must face it too")


class OcclusionFilter(Switch):
    tolerance: float = Field(0.005, ge=0, le=0.1,
                             description="how close a face must be to another box to count, m")
    max_covered: float = Field(0.5, gt=0, le=1,
                               description="a face covered by more than this fraction goes")


class SupportFilter(Switch):
    clearance: float = Field(0.005, ge=0, le=0.1, description="fingertips stay this high, m")
    height: float | None = Field(None, description=(
        "support plane height along `up` (default: the lowest object point)"))
    max_upward_cos: float = Field(0.0, ge=-1, le=1, description=(
        "an approach whose cosine with `up` exceeds this comes from below"))


class ApproachCone(Switch):
    enabled: bool = False
    direction: Vector | None = Field(None, description="default: against `up` (top-down)")
    max_angle_deg: float = Field(30.0, gt=0, le=180)


#: ``filters.collision.palm_clearance``'s default (m): none, the palm stops where the fingers
#: do. A centimetre was tried and not adopted (old validation objects 209 -> 206 of 220 first
#: tries; ``bench/results/household.md``, "A palm kept clear of the object").
PALM_CLEARANCE = 0.0


class CollisionFilter(Switch):
    clearance: float = Field(0.002, ge=0, le=0.05, description="margin around the hand, m")
    widen: Literal["fallback", "always", "never"] = Field("fallback", description=(
        "a hand stopped on the object short of a grip, opened wider (up to max_opening) so "
        "that a finger goes down beside a wall, not onto it (a plate's or a bowl's rim), or "
        "else moved along its face so that a finger goes down beside a part joining the "
        "face's middle (a bar's stem): `fallback` only when the plan would otherwise be empty "
        "(the plan says so), `always`, or `never`"))
    palm_clearance: float = Field(PALM_CLEARANCE, ge=0, le=0.05, description=(
        "how far (m) the palm stays from the object's points as the hand comes in (the "
        "fingers: 2 mm), and how much deeper it collides: a hand's palm is seldom known to "
        "better than a centimetre, and a palm that lands on the object pushes it out of the "
        "grip"))
    min_grip: float = Field(0.01, gt=0, le=0.05, description=(
        "the least material (m along the approach) a grip needs between the fingers, less on "
        "a thin box (half its depth; a pincher 40 %); with `widen: fallback`, a plan that "
        "would otherwise be empty is made again with half of it, opened wider or moved where "
        "that helps (the plan says so)"))


class QualityFilter(Switch):
    min_force_closure: float = Field(0.5, ge=0, le=1, description=(
        "the learned model's force-closure probability a hypothesis needs (the paper: 0.5)"))
    fallback: bool = Field(True, description=(
        "when the threshold leaves no hypothesis in any box, answer with those of the task's "
        "first box that the other filters keep, ranked as usual, instead of nothing (a robot "
        "needs an answer; false: the paper's strict rule, an empty plan); the plan's "
        "quality_rule and explanation say which rule answered, and each pre-grasp's scores "
        "carry its force-closure probability"))


class Filters(Model):
    """Per-filter switches and thresholds, applied in this order after the task filter."""

    size: SizeFilter = _section(SizeFilter)
    visibility: VisibilityFilter = _section(VisibilityFilter)
    occlusion: OcclusionFilter = _section(OcclusionFilter)
    blocking: Switch = _section(Switch)
    support: SupportFilter = _section(SupportFilter)
    approach_cone: ApproachCone = _section(ApproachCone)
    collision: CollisionFilter = _section(CollisionFilter)
    quality: QualityFilter = _section(QualityFilter)


class RankKey(StrEnum):
    vol = "vol"
    eps = "eps"
    force_closure = "force_closure"
    success = "success"
    geometric = "geometric"


class SceneBox(Model):
    """A box of another object in the scene (the collision filter avoids it)."""

    center: Vector
    rotation: Annotated[list[Vector], Field(min_length=3, max_length=3)]
    extents: Extents


Matrix3 = Annotated[list[Vector], Field(min_length=3, max_length=3)]
#: The largest focal length or principal point offset (pixels) a calibration may give.
MAX_PIXELS = 1e6
Matrix3Bounded = Annotated[list[Annotated[list[Annotated[float, Field(
    ge=-MAX_PIXELS, le=MAX_PIXELS, allow_inf_nan=False)]], Field(min_length=3, max_length=3)]],
    Field(min_length=3, max_length=3)]
#: OpenCV's distortion models: 4, 5, 8, 12 or 14 coefficients.
Distortion = Annotated[list[Annotated[float, Field(ge=-1e3, le=1e3, allow_inf_nan=False)]],
                       Field(min_length=4, max_length=14)]


class Calibration(Model):
    """Camera calibration for images. A rectified stereo pair: ``fx, fy, cx, cy, baseline``.
    An unrectified pair: the full stereo calibration ``K1, D1, K2, D2, R, T`` (OpenCV's
    convention; rectified with OpenCV). A depth image: ``fx, fy, cx, cy`` and ``depth_scale``.
    ``width``/``height``, when given, are checked against the images. With
    ``camera_to_world`` (4 × 4) points and poses are in the world frame, else in the left
    (rectified) camera frame: x right, y down, z forward."""

    fx: float | None = Field(None, gt=0, le=MAX_PIXELS, allow_inf_nan=False,
                             description="focal length in pixels (x)")
    fy: float | None = Field(None, gt=0, le=MAX_PIXELS, allow_inf_nan=False,
                             description="focal length in pixels (y)")
    cx: float | None = Field(None, ge=-MAX_PIXELS, le=MAX_PIXELS, allow_inf_nan=False,
                             description="principal point x, pixels")
    cy: float | None = Field(None, ge=-MAX_PIXELS, le=MAX_PIXELS, allow_inf_nan=False,
                             description="principal point y, pixels")
    baseline: float | None = Field(None, gt=0, le=2, allow_inf_nan=False,
                                   description="stereo baseline, m")
    width: int | None = Field(None, gt=0, le=16384)
    height: int | None = Field(None, gt=0, le=16384)
    K1: Matrix3Bounded | None = None
    D1: Distortion | None = None
    K2: Matrix3Bounded | None = None
    D2: Distortion | None = None
    R: Matrix3Bounded | None = None
    T: Vector | None = None
    depth_scale: float | None = Field(None, gt=0, le=1, allow_inf_nan=False, description=(
        "metres per depth unit (default 0.001 for 16-bit images, 1 for float images)"))
    camera_to_world: Annotated[list[Annotated[list[Coordinate], Field(min_length=4,
                                                                      max_length=4)]],
                               Field(min_length=4, max_length=4)] | None = Field(
        None, description="4 x 4 rigid transform of the left camera in the world frame")

    @model_validator(mode="after")
    def _rigid(self) -> Calibration:
        for name in ("R", "camera_to_world"):
            value = getattr(self, name)
            if value is None:
                continue
            matrix = np.asarray(value, float)
            rotation = matrix[:3, :3]
            if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-3 or np.linalg.det(
                    rotation) < 0:
                raise ValueError(f"{name}: the rotation must be orthonormal and right-handed")
            if name == "camera_to_world" and not np.allclose(matrix[3], [0, 0, 0, 1],
                                                             atol=1e-6):
                raise ValueError("camera_to_world: the last row must be 0, 0, 0, 1")
        for name in ("D1", "D2"):
            value = getattr(self, name)
            if value is not None and len(value) not in (4, 5, 8, 12, 14):
                raise ValueError(f"{name}: OpenCV takes 4, 5, 8, 12 or 14 distortion "
                                 f"coefficients, not {len(value)}")
        if self.T is not None and np.linalg.norm(self.T) < 1e-6:
            raise ValueError("T: the cameras must be apart (the baseline is |T|)")
        return self

    def full(self) -> bool:
        return all(v is not None for v in (self.K1, self.D1, self.K2, self.D2, self.R, self.T))

    def intrinsics(self) -> tuple[float, float, float, float]:
        missing = [k for k in ("fx", "fy", "cx", "cy") if getattr(self, k) is None]
        if missing:
            raise ValueError(f"calibration needs {', '.join(missing)} (or K1..T for an "
                             "unrectified pair)")
        return self.fx, self.fy, self.cx, self.cy


class StereoOptions(Model):
    """Matcher settings; ``near``/``far`` (m) set the disparity search, the rest override
    StereoSGBM's parameters (``blockSize``, ``uniquenessRatio``, …)."""

    model_config = ConfigDict(extra="allow")
    near: float = Field(0.2, ge=0.01, le=100, allow_inf_nan=False,
                        description="nearest depth of interest, m")
    far: float = Field(2.0, gt=0, le=100, allow_inf_nan=False,
                       description="farthest depth of interest, m")
    edge_radius: int = Field(2, ge=0, le=10, description=(
        "drop disparities within this many pixels of a depth edge (where block matching "
        "smears the nearer surface over the farther one); 0 keeps them"))
    edge_jump: float = Field(1.0, gt=0, description=(
        "a depth edge: disparities within edge_radius spanning more than this many pixels"))
    min_texture: float = Field(2.0, ge=0, le=128, description=(
        "drop disparities where the left image's grey-level standard deviation over the "
        "matching block is below this (a plain surface: the matcher carries a textured "
        "object's disparity over it in streaks); 0 keeps them"))


class SegmentationOptions(Model):
    """How a scene becomes objects, for every input (clouds and images alike): the support
    plane (one that carries what stands on it; with `up` within 20° of level), Euclidean
    clusters, and the object chosen among them."""

    remove_plane: bool = Field(True, description=(
        "find the support plane and remove it and everything under it"))
    plane_threshold: float = Field(0.004, gt=0, le=0.1, description=(
        "least distance from the support plane of an object point, m (stereo: at least "
        "3 sigma of the depth noise)"))
    workspace: Annotated[list[Vector], Field(min_length=2, max_length=2)] | None = Field(
        None, description="[lower, upper] corners of a box to crop to")
    tolerance: float = Field(0.01, gt=0, le=0.2, description="clustering gap, m")
    min_cluster: int = Field(200, ge=1, description=(
        "smaller clusters are noise (a cloud of fewer than 20 times this many points keeps "
        "clusters of 5 % of its points)"))
    object: Literal["largest", "nearest", "all"] = Field("largest", description=(
        "which object to plan for: `largest` that is not furniture (a tray that carries "
        "another, one at least half within `scene_boxes`, as a shelf the robot knows: the "
        "plan's scene.furniture); `nearest` to "
        "`object_point`, which is the default when that point is given; `all`: one plan each"))
    object_point: Vector | None = Field(None, description=(
        "a point (m) near the object wanted: picks the nearest object"))

    @model_validator(mode="before")
    @classmethod
    def _point_means_nearest(cls, data):
        """A point given without a choice asks for the object nearest it."""
        if isinstance(data, dict) and data.get("object_point") is not None and (
                "object" not in data):
            data = {**data, "object": "nearest"}
        return data


class PlanRequest(Model):
    """What a robot controller sends to ``POST /plan`` (JSON), or to :func:`boxgrasp.plan`."""

    points: list[Vector] | None = Field(None, description=(
        "the camera's points or an object's own, [[x, y, z], ...]"))
    points_b64: str | None = Field(None, description="base64 of little-endian float32 xyz")
    viewpoint: Vector = Field([0.0, 0.0, 0.0], description="camera position")
    up: Vector | None = Field(None, description="against gravity; enables the support filter")
    task: Task = Task.pick
    box: Criterion | int | None = Field(None, description=(
        "box criterion or id (default: the task's); `any`: every box, their grasps ranked "
        "together"))
    hand: Hand = _section(Hand)
    preshape: Preshape | None = Field(None, description="default: the task's")
    filters: Filters = _section(Filters)
    gain: float = Field(GAIN, gt=0, le=1, description="decomposition volume-gain threshold")
    max_results: int = Field(10, ge=1, le=1000)
    rank_by: RankKey | None = Field(None, description=(
        "the score the survivors are ranked by, highest first: the learned model's predicted "
        "lift-and-shake success (the default), vol (the paper's), eps or force_closure, or "
        "the geometric score (the default where no model is loaded)"))
    flare_last: bool = Field(True, description=(
        "for a parallel jaw, a pre-grasp whose pads would close on a ridge at most 4 mm long "
        "along the fingers, the object narrowing behind it towards the palm faster than "
        f"{TAPER_LIMIT} (a bottle's body under its shoulder, a ball's cap: squeezed, it slips "
        "out past the fingertips; scores.flare) ranks after those that would not"))
    twins_last: bool = Field(True, description=(
        "for a parallel jaw, a pre-grasp's twin turned 180° about the approach (the same "
        "face, the fingers swapped: the same grasp) is ranked after every distinct pre-grasp, "
        "so that the next in the list is another grasp to retry; the first choice is the same"))
    pincher_first: bool = Field(True, description=(
        "for a parallel jaw, a backup pre-grasp ranks no higher than its pincher twin (the "
        "same box, face and orientation, the fingertips at the face's mid-depth) where both "
        "survive: in the teacher's executed pairs the backup held where the pincher did not "
        "in 1.3 %, the pincher where the backup did not in 9.8 %; false: the model's order"))
    taper_last: bool = Field(True, description=(
        "for a parallel jaw, a pre-grasp whose fingers would close on a flank that narrows "
        f"across their pads (scores.taper, the width's change per metre across, above "
        f"{TAPER_LIMIT}) "
        "ranks after those that would not: such an object tends to squeeze out sideways "
        "between the fingers; false: the model's order"))
    standoff: float = Field(0.1, ge=0, le=1, description="pre-grasp distance before the target")
    projection_cells: int = Field(CELLS, ge=2, le=64,
                                  description="projection grid size per side")
    scene_boxes: list[SceneBox] = Field([], max_length=MAX_SCENE_BOXES, description=(
        "other objects, for the collision filter (at most "
        f"{MAX_SCENE_BOXES}: every hand pose is tested against each)"))
    whole_object: bool = Field(True, description=(
        "also take hypotheses from the box around the whole object: a hand that fits around it "
        "grasps it whole, the parts serve where it does not (the task's criterion orders it "
        "with the parts: it is the largest box). For a single view filled behind with `up`, "
        "that box stands upright (one axis along up), as an object at rest does, and is added "
        "also when the object is one part whose box leans more than 15° (a thin object lying "
        "flat); otherwise it is the decomposition's root box"))
    edge_parts: bool = Field(True, description=(
        "for the largest boxes wider than the hand opens, also take hypotheses from the band "
        "at each end (`edge_band`, across `up`): a rim, a plate's edge, the end of a handle"))
    edge_band: float = Field(EDGE_BAND, ge=MIN_EDGE_BAND, le=0.2, description=(
        "how deep (m) an edge part reaches in from the end of its box; a plan that would be "
        "empty is made again with half of it where that is at least "
        f"{MIN_EDGE_BAND} m (the tip of a rounded end is shorter than the band behind it, "
        "and a hand spans it), and says so"))
    fill_behind: bool | None = Field(None, description=(
        "treat the object's points as one camera's view: fill the volume behind the surface "
        "before the decomposition (default: yes for images and organized clouds; for other "
        "clouds, yes when at most 10 % of the points hide behind another as seen from the "
        "viewpoint, so merged views and mesh samples are not filled; the plan's "
        "scene.hidden_share says what was measured)"))
    return_points: int = Field(0, ge=0, le=50_000, description=(
        "answer with up to this many of the object's points and as many of the rest of the "
        "scene's (`cloud`), for a viewer; 0: none"))
    stereo: StereoOptions = _section(StereoOptions)
    segmentation: SegmentationOptions = _section(SegmentationOptions)
    deadline_ms: float | None = Field(None, ge=MIN_DEADLINE_MS, description=(
        f"the service's time budget, at least {MIN_DEADLINE_MS:g} ms (no plan finishes sooner;"
        " past it the answer is 504)"))

    model_config = ConfigDict(
        extra="forbid",
        use_enum_values=True,
        json_schema_extra={"examples": [{
            # A 5 x 3 x 2 cm block on a table at z = 0, as a camera at the viewpoint sees it:
            # its top and the two sides turned to the camera, a point every centimetre.
            "points": [[x / 100, y / 100, 0.02] for x in range(6) for y in range(4)]
            + [[0.05, y / 100, z / 100] for y in range(4) for z in range(2)]
            + [[x / 100, 0.03, z / 100] for x in range(5) for z in range(2)],
            "viewpoint": [0.5, 0.3, 0.5], "up": [0, 0, 1], "task": "pick",
        }]},
    )

    @field_validator("up", "viewpoint")
    @classmethod
    def _finite(cls, value):
        if value is not None and not np.isfinite(value).all():
            raise ValueError("must be finite")
        return value

    @field_validator("up")
    @classmethod
    def _nonzero(cls, value):
        if value is not None and np.linalg.norm(value) < 1e-9:
            raise ValueError("must not be the zero vector")
        return value

    @model_validator(mode="after")
    def _one_cloud(self) -> PlanRequest:
        if self.points_b64 is not None and self.points is not None:
            raise ValueError("give either points or points_b64, not both")
        return self

    def cloud(self) -> np.ndarray | None:
        """The points as an ``(N, 3)`` float64 array (None when the request carries none)."""
        if self.points is not None:
            return np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        if self.points_b64 is not None:
            try:
                raw = base64.b64decode(self.points_b64, validate=True)
            except (binascii.Error, ValueError) as exc:
                raise ValueError(f"points_b64 is not base64: {exc}") from None
            if len(raw) % 12:
                raise ValueError(
                    f"points_b64 holds {len(raw)} bytes, not a whole number of float32 triples")
            return np.frombuffer(raw, dtype="<f4").reshape(-1, 3).astype(np.float64)
        return None

    def require_cloud(self) -> np.ndarray:
        """:meth:`cloud`, or :class:`~boxgrasp.errors.InputError` when the request carries no
        points or they do not decode."""
        try:
            points = self.cloud()
        except ValueError as error:
            raise InputError(str(error), field="points_b64", code="bad_encoding") from None
        if points is None:
            raise InputError("the request carries no points (points or points_b64)",
                             field="points", code="missing")
        return points

    def unit_up(self) -> np.ndarray | None:
        """``up`` as a unit vector (None without it; validated non-zero)."""
        return None if self.up is None else np.asarray(self.up, float) / np.linalg.norm(self.up)

    def criterion(self) -> str | int:
        return self.box if self.box is not None else TASKS[self.task][0]

    def chosen_preshape(self) -> str:
        return self.preshape if self.preshape is not None else TASKS[self.task][1]


class Scores(Model):
    model_config = ConfigDict(extra="allow")
    geometric: float = Field(description="the geometric score (view, fit, fill)")
    eps: float | None = Field(None, description="learned: GraspIt!'s epsilon quality")
    vol: float | None = Field(None, description="learned: grasp wrench space volume")
    force_closure: float | None = Field(None, description="learned: force-closure probability")
    success: float | None = Field(None, description=(
        "learned: probability the object stays in the hand when lifted and shaken"))
    in_domain: float | None = Field(None, description=(
        "1 when the box's dimensions lie within the model's training data, 0 when the learned "
        "scores are extrapolations (the quality filter then does not judge the hypothesis)"))
    flare: float | None = Field(None, description=(
        "for a parallel jaw, how fast (m of width per m) the object narrows towards the palm "
        "behind where the pads close (flare_last)"))
    taper: float | None = Field(None, description=(
        "parallel jaw: how fast the object's width between the fingers changes across their "
        "pads (m per m; the steepest of three bands along the fingers), from the object's "
        f"points at the pose the hand reaches; above {TAPER_LIMIT} the pre-grasp ranks after "
        "those at or below (taper_last)"))


class Pregrasp(Model):
    rank: int
    hypothesis: int
    box: int
    face: str
    orientation_deg: int
    preshape: str
    position: Point = Field(description="tool centre point at the grasp")
    quaternion: Annotated[list[float], Field(min_length=4, max_length=4)] = Field(
        description="hand orientation [x, y, z, w]: z approach, y closing")
    approach: Point
    closing: Point
    width: float = Field(description="what the fingers close on along the closing direction, m")
    opening: float = Field(description=(
        "how far to open the hand before the approach: the width and the clearance each side, "
        "at most the hand's opening, m (the planner checked the hand at this opening)"))
    target: Point = Field(description="face centre")
    standoff: Point = Field(description="tool centre point of the pre-grasp pose")
    contact_faces: list[str]
    scores: Scores


class Rejection(Model):
    # A plan lists hundreds of these, built by the planner alone: without the check for
    # unknown keys a row validates in 2.2 instead of 2.8 µs. The schema still forbids them.
    model_config = ConfigDict(extra="ignore", use_enum_values=True,
                              json_schema_extra={"additionalProperties": False})

    hypothesis: int
    box: int
    face: str
    orientation_deg: int
    preshape: str | None = Field(None, description="the pre-shape of the hypothesis")
    filter: str = Field(description="the first filter, in pipeline order, that removed it")
    code: str
    reason: str
    also: list[str] = Field([], description="later filters that would have removed it too")


class Stage(Model):
    name: str
    kept: int
    removed: int
    ms: float


class BoxOut(Model):
    id: int
    center: Point
    rotation: list[Point]
    extents: Point
    volume: float
    points: int
    whole: bool = Field(False, description=(
        "the box around the whole object (upright for a single view filled behind with `up`, "
        "else the decomposition's root box), not one of its parts"))
    parent: int | None = Field(None, description=(
        "an edge part: the box (id) whose end it is, a band where a finger goes each side of "
        "a rim or an edge; None for the decomposition's parts and the whole"))


class StepOut(Model):
    step: int
    node: int
    points: int
    code: str
    accepted: bool
    gain: float | None
    lookahead_gain: float | None
    children: list[int]
    dropped: int
    reason: str


class Plan(Model):
    #: Feature rows (228 for 15 × 15 grids) of the pre-grasps, in their order — for the
    #: learned ranking and the teacher; not part of the wire format.
    _features: np.ndarray | None = PrivateAttr(default=None)
    _context: np.ndarray | None = PrivateAttr(default=None)

    pregrasps: list[Pregrasp]
    scene: dict | None = Field(None, description=(
        "what the scene step found: the support plane's points and height, what was removed "
        "(below the plane, outside the workspace, small clusters), the objects' sizes, the one "
        "planned for (its index, pixels), the other objects' boxes (obstacles), the objects "
        "that are furniture (`furniture`: a tray carrying another, one at least half within "
        "the request's scene_boxes; `segmentation.object` `largest` passes over them), "
        "whether the "
        "points were one camera's view (hidden_share) and filled behind; "
        "plane_was_object_top when the largest plane had nothing on it, points under it and an "
        "object's width (a book lying flat, its own points): it is kept as the object"))
    objects: list[Plan] | None = Field(None, description="segmentation.object=all: one plan "
                                       "per further object")
    cloud: dict[str, list[list[float]]] | None = Field(None, description=(
        "with return_points: `object` (the object's points as seen) and `scene` (the rest of "
        "what the camera saw), each at most return_points, [[x, y, z], ...]"))
    frame_id: str | None = Field(None, description=(
        "the frame of the poses: the input cloud's (a PointCloud2's header.frame_id), when it "
        "says"))
    rejected: list[Rejection]
    stages: list[Stage]
    explanation: str | None = Field(None, description=(
        "when no pre-grasp is left: which filter removed the last hypotheses and what would "
        "change it; when filters.quality.fallback answered below the threshold: that it did"))
    quality_rule: Literal["threshold", "fallback", "none"] = Field("none", description=(
        "which rule chose the pre-grasps: `threshold` (the paper's: force closure at least "
        "filters.quality.min_force_closure), `fallback` (nothing reached it: the task's first "
        "box, ranked without it; see filters.quality.fallback), `none` (no learned model "
        "judged them, or nothing was left)"))
    boxes: list[BoxOut]
    decomposition: list[StepOut]
    points: dict[str, int] = Field(description="input, nonfinite, used, dropped_as_noise")
    timings: dict[str, float] = Field(description="ms per stage of plan()")
    request_id: str | None = None
    versions: dict[str, str] = Field({}, description=(
        "boxgrasp's version, the ranking model's (`model`), and the hand whose simulated "
        "grasps taught it (`model_taught_with`: a hand type without a model of its own is "
        "ranked by the parallel jaw's)"))

