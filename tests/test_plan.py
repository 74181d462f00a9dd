"""plan(): the paper's duck example, fallback and explanations, the request contract."""

import base64
import importlib
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from boxgrasp import InputError, Plan, PlanRequest, plan
from boxgrasp.limits import MAX_SCENE_BOXES
from boxgrasp.teacher.clouds import view_cloud

import shapes

CAMERA = [0.35, -0.25, 0.35]
#: A hand like the paper's (it opens wider than the Panda's 8 cm): the duck is 14 cm long.
WIDE_HAND = {"max_opening": 0.15, "finger_length": 0.07}


@pytest.fixture(scope="module")
def duck():
    return view_cloud("paper_duck", 86_000, camera_position=CAMERA)


def test_paper_duck_example(duck):
    """IROS 2008, Section IV-C: 'show' picks the head (outermost box) for a pincher grasp;
    the head's face on the body is occluded, some head hypotheses are blocked, and the
    visible-face filter cuts further. The paper's method: the parts of the view as seen (not
    filled behind), only."""
    result = plan(duck, viewpoint=CAMERA, up=[0, 0, 1], task="show", hand=WIDE_HAND,
                  whole_object=False, fill_behind=False)
    assert len(result.boxes) == 2
    body, head = result.boxes
    assert head.center[2] > body.center[2]
    counts = {s.name: (s.kept, s.removed) for s in result.stages}
    assert counts["task"] == (24, 24)
    occluded = [r for r in result.rejected if r.filter == "occlusion"]
    assert len(occluded) == 4 and {r.box for r in occluded} == {1}
    # The occluded face is the one towards the body.
    face = occluded[0].face
    axis = "xyz".index(face[1])
    normal = np.asarray(head.rotation)[:, axis] * (1 if face[0] == "+" else -1)
    assert normal @ (np.asarray(body.center) - np.asarray(head.center)) > 0
    assert counts["blocking"][1] > 0
    assert counts["visibility"][1] > 0
    kept = [s.kept for s in result.stages[:5]]  # task, size, occlusion, blocking, visibility
    assert kept[2] < kept[1] and kept[3] < kept[2] and kept[4] < kept[3]
    assert result.pregrasps and all(g.box == 1 for g in result.pregrasps)
    assert all(g.preshape == "pincher" for g in result.pregrasps)
    # Every hypothesis is either a pre-grasp candidate or rejected with a reason.
    assert len(result.rejected) + result.stages[-1].kept == 48
    assert all(r.reason for r in result.rejected)


def test_the_largest_box_rule_takes_the_largest_box_with_a_power_grasp(duck):
    """The paper's T1 (``box: "largest"``, ``preshape: "backup"``): the largest box that keeps
    a hypothesis, grasped with the power grasp."""
    parts = plan(duck, viewpoint=CAMERA, up=[0, 0, 1], task="pick", box="largest",
                 preshape="backup", hand=WIDE_HAND, whole_object=False)
    assert {g.box for g in parts.pregrasps} == {0}
    # With the whole object's box (the default) a hand that fits around it grasps it whole.
    # (taper_last and flare_last, which move grasps on a narrowing flank or a ridge after the
    # others, off: they are tested in test_learning and test_parts.)
    result = plan(duck, viewpoint=CAMERA, up=[0, 0, 1], task="pick", box="largest",
                  preshape="backup", hand=WIDE_HAND, taper_last=False, flare_last=False)
    assert len(result.boxes) == len(parts.boxes) + 1
    assert [b.whole for b in result.boxes] == [False] * len(parts.boxes) + [True]
    whole = result.boxes[-1]
    # One camera's view (hardly a point hides behind another): filled behind by default.
    assert result.scene["one_view"] and result.points["filled_behind"] > 0
    assert whole.points == result.points["used"] == len(duck) + result.points["filled_behind"]
    assert whole.volume > sum(b.volume for b in parts.boxes[:2])
    assert result.pregrasps
    assert {g.box for g in result.pregrasps} == {whole.id}
    assert all(g.preshape == "backup" for g in result.pregrasps)
    # Ranked by the learned model's lift-and-shake success; a grasp's 180° twin (the same face,
    # the parallel jaw's fingers swapped) only after every distinct one.
    ranks = [g.scores.success for g in result.pregrasps]
    pair = [(g.box, g.face, g.orientation_deg % 180) for g in result.pregrasps]
    lead = [i for i, p in enumerate(pair) if p not in pair[:i]]
    assert lead == list(range(len(lead))) and 0 < len(lead) < len(pair)
    for part in (ranks[:len(lead)], ranks[len(lead):]):
        assert part == sorted(part, reverse=True)
    assert ranks[0] == max(ranks)
    # The plain order on request: the same grasps, by the score alone.
    plain = plan(duck, viewpoint=CAMERA, up=[0, 0, 1], task="pick", box="largest",
                 preshape="backup", hand=WIDE_HAND, twins_last=False, taper_last=False,
                 flare_last=False)
    success = [g.scores.success for g in plain.pregrasps]
    assert success == sorted(success, reverse=True)
    assert plain.pregrasps[0] == result.pregrasps[0]


def test_pick_takes_each_hypothesis_in_both_preshapes(duck):
    """Pick's default pre-shape, ``auto``: every hypothesis as a power grasp and as a precision
    grasp, ranked together by the model; the retries are other grasps (the same line in the
    other pre-shape counts as a twin); every rejection says whose it is. Without a model
    (grids it does not read) nothing tells the two apart, and ``auto`` is the power grasp."""
    ask = {"viewpoint": CAMERA, "up": [0, 0, 1], "task": "pick"}
    both = plan(duck, **ask)
    backup = plan(duck, preshape="backup", **ask)
    assert len(both.rejected) + both.stages[-1].kept == 2 * (
        len(backup.rejected) + backup.stages[-1].kept)
    assert {r.preshape for r in both.rejected} == {"backup", "pincher"}
    assert {r.preshape for r in backup.rejected} == {"backup"}
    assert {g.preshape for g in both.pregrasps} <= {"backup", "pincher"}
    # By the model alone, the first choice is at least the power grasp's best (by default a
    # backup ranks no higher than its pincher twin: test_learning).
    model = plan(duck, pincher_first=False, **ask)
    assert model.pregrasps[0].scores.success >= backup.pregrasps[0].scores.success
    lines = [(g.box, g.face, g.orientation_deg % 180) for g in both.pregrasps]
    lead = [i for i, line in enumerate(lines) if line not in lines[:i]]
    assert lead == list(range(len(lead)))
    geometric = plan(duck, projection_cells=10, **ask)
    assert geometric.pregrasps and {g.preshape for g in geometric.pregrasps} == {"backup"}
    assert {r.preshape for r in geometric.rejected} == {"backup"}


def test_poses_are_consistent(duck):
    result = plan(duck, viewpoint=CAMERA, up=[0, 0, 1], task="show", hand=WIDE_HAND)
    for g in result.pregrasps:
        frame = Rotation.from_quat(g.quaternion).as_matrix()
        assert np.allclose(frame[:, 2], g.approach, atol=1e-9)
        assert np.allclose(frame[:, 1], g.closing, atol=1e-9)
        assert np.allclose(np.asarray(g.standoff),
                           np.asarray(g.position) - 0.1 * np.asarray(g.approach))


def test_fallback_to_the_next_box_when_the_first_yields_nothing():
    # A 10 cm cube with a 3 x 3 x 8 cm post on top: the hand opens 5 cm.
    parts = [shapes.cuboid([0, 0, 0.05], [0.1, 0.1, 0.1]),
             shapes.cuboid([0, 0, 0.14], [0.03, 0.03, 0.08])]
    points, _ = shapes.union_surface(parts, 8000, np.random.default_rng(0))
    result = plan(points, viewpoint=[0.5, 0.4, 0.6], up=[0, 0, 1], task="pick", box="largest",
                  hand={"max_opening": 0.05}, edge_parts=False)
    assert len(result.boxes) == 3 and result.boxes[2].whole
    assert result.pregrasps and {g.box for g in result.pregrasps} == {1}
    # The whole object (10 cm) and the cube come first; neither fits a 5 cm opening.
    first = [r for r in result.rejected if r.box in (0, 2)]
    assert all(r.filter == "task" and "boxes 2, 0 come first but keep no hypothesis" in r.reason
               for r in first)
    assert all("size" in r.also for r in first)


def test_nothing_left_explains_the_smallest_change():
    points = shapes.cloud("box")  # 12 x 7 x 6 cm
    result = plan(points, viewpoint=[0.5, 0.4, 0.6], hand={"max_opening": 0.04})
    assert result.pregrasps == []
    # 24 hypotheses (6 faces x 4 orientations) in each of pick's two pre-shapes.
    assert "size filter removed the last 48 hypotheses" in result.explanation
    assert "smallest required opening is 0.064 m" in result.explanation  # 6 cm + 2 x 2 mm
    assert "the hand opens 0.040 m" in result.explanation


def test_when_no_box_keeps_a_hypothesis_each_is_blamed_on_its_own_filter():
    """With several boxes and none keeping anything, a hypothesis of another box is not "not
    the task's box": it is blamed on the filter that removed it, with that filter's reason."""
    points = shapes.cloud("T", n=6000, seed=1)
    result = plan(points, viewpoint=[0.5, 0.4, 0.6], up=[0, 0, 1], task="pick", box="largest",
                  hand={"max_opening": 0.005})
    assert result.pregrasps == [] and len(result.boxes) > 1
    assert not [r for r in result.rejected if r.filter == "task"]
    assert {r.box for r in result.rejected} == set(range(len(result.boxes)))
    assert all(r.reason and r.code != "not_task_box" for r in result.rejected)
    assert "size filter removed the last" in result.explanation
    # With a hand that fits, the other boxes are the task's to remove again.
    fits = plan(points, viewpoint=[0.5, 0.4, 0.6], up=[0, 0, 1], task="pick", box="largest")
    assert fits.pregrasps and any(r.code == "not_task_box" for r in fits.rejected)
    # Pick's default (`any`): an empty plan is explained as the largest box's, the same words.
    every = plan(points, viewpoint=[0.5, 0.4, 0.6], up=[0, 0, 1], task="pick",
                 hand={"max_opening": 0.005})
    assert every.pregrasps == [] and every.explanation == result.explanation
    assert every.rejected == result.rejected
    assert [(s.name, s.kept, s.removed) for s in every.stages] == [
        (s.name, s.kept, s.removed) for s in result.stages]


def test_pick_ranks_the_grasps_of_every_box_together():
    """Pick's default box criterion, ``any``: the survivors of every box, ranked together by
    the predicted success, where the paper's rule (``largest``) offers only the largest box's."""
    parts = [shapes.cuboid([0, 0, 0.03], [0.07, 0.07, 0.06]),
             shapes.cuboid([0, 0, 0.09], [0.03, 0.03, 0.06])]
    points, _ = shapes.union_surface(parts, 8000, np.random.default_rng(0))
    ask = {"viewpoint": [0.5, 0.4, 0.6], "up": [0, 0, 1], "task": "pick", "max_results": 200,
           "twins_last": False, "pincher_first": False, "taper_last": False,
           "flare_last": False}
    every = plan(points, **ask)
    largest = plan(points, box="largest", **ask)
    assert len({g.box for g in largest.pregrasps}) == 1
    assert {g.box for g in every.pregrasps} > {g.box for g in largest.pregrasps}
    assert {s.name: s.removed for s in every.stages}["task"] == 0
    assert not [r for r in every.rejected if r.filter == "task"]
    success = [g.scores.success for g in every.pregrasps]
    assert success == sorted(success, reverse=True)
    assert success[0] >= max(g.scores.success for g in largest.pregrasps)
    # Every grasp the largest box keeps is among them, with the same scores (to the last
    # bits: BLAS may sum a batch of other rows in another order).
    by_hypothesis = {g.hypothesis: g.scores.model_dump() for g in every.pregrasps}
    assert all(by_hypothesis[g.hypothesis] == pytest.approx(g.scores.model_dump(), rel=1e-12,
                                                            abs=1e-15)
               for g in largest.pregrasps)


def test_request_contract_and_errors(duck):
    raw = np.asarray(duck[:5000], dtype="<f4")
    request = PlanRequest(points_b64=base64.b64encode(raw.tobytes()).decode(),
                          viewpoint=CAMERA, up=[0, 0, 1])
    result = plan(request=request)
    assert result.points["input"] == 5000
    assert set(result.timings) == {"scene", "decompose", "hypotheses", "filters", "projection",
                                   "rank", "answer", "total"}
    assert result.timings["total"] == pytest.approx(
        sum(v for k, v in result.timings.items() if k != "total"))
    round_trip = Plan.model_validate_json(result.model_dump_json())
    assert round_trip.stages == result.stages
    json.loads(result.model_dump_json())
    with pytest.raises(InputError) as error:
        plan(duck, task="juggle")
    assert error.value.field == "task"
    assert "pick" in str(error.value) and "handover" in str(error.value)
    with pytest.raises(InputError) as error:
        plan(duck, hand={"max_opening": -1})
    assert error.value.field == "hand.max_opening"
    with pytest.raises(InputError) as error:  # a band thinner than a centimetre is no part
        plan(duck, edge_band=0.005)
    assert error.value.field == "edge_band" and "0.01" in str(error.value)
    with pytest.raises(InputError, match="no points"):
        plan(request={})
    with pytest.raises(InputError) as error:
        plan(request={"points_b64": "AAAA"})
    assert error.value.field == "points_b64"
    with pytest.raises(InputError, match="needs `up`"):
        plan(duck, task="place")
    other = {"center": [0.5, 0.5, 0.1], "rotation": np.eye(3).tolist(),
             "extents": [0.02, 0.02, 0.02]}
    with pytest.raises(InputError) as error:  # each hand pose is tested against every one
        plan(duck, scene_boxes=[other] * (MAX_SCENE_BOXES + 1))
    assert error.value.field == "scene_boxes" and str(MAX_SCENE_BOXES) in str(error.value)
    assert plan(duck, scene_boxes=[other] * MAX_SCENE_BOXES).pregrasps


def test_non_finite_points_are_dropped_and_counted():
    points = shapes.cloud("box")
    points[:7] = np.nan
    result = plan(points)
    assert result.points["nonfinite"] == 7
    assert result.points["object"] == result.points["used"] == len(points) - 7


def test_empty_approach_cone_explains_the_closest_approach():
    points = shapes.cloud("box", rotation=shapes.random_rotation(np.random.default_rng(3)))
    result = plan(points, viewpoint=[0.5, 0.4, 0.6], up=[0, 0, 1], hand={"max_opening": 0.2},
                  filters={"approach_cone": {"enabled": True, "max_angle_deg": 1}})
    assert result.pregrasps == []  # the box is tilted: no face within 1° of top-down
    assert "the approach_cone filter removed the last" in result.explanation
    closest = float(result.explanation.split("the closest approach is ")[1].split("°")[0])
    assert closest > 1
    assert "the cone allows 1°" in result.explanation


def test_a_deadline_under_the_least_budget_is_refused():
    from boxgrasp.errors import InputError
    from boxgrasp.plan import parse_request

    with pytest.raises(InputError) as caught:
        parse_request(deadline_ms=5)
    assert caught.value.field == "deadline_ms" and "100" in caught.value.message
    assert parse_request(deadline_ms=100).deadline_ms == 100


def test_the_whole_object_box_stands_upright_given_up(duck):
    """An object at rest seen once: filled behind with `up`, the whole-object box is the
    upright box it was filled in; without `up`, the decomposition's root box (the minimum
    volume, which may lean)."""
    up = np.array([0.0, 0.0, 1.0])
    tilt = Rotation.from_euler("x", 20, degrees=True).as_matrix()  # a leaning view
    upright = plan(duck, viewpoint=CAMERA, up=up, fill_behind=True, max_results=1)
    leaning = plan(duck @ tilt.T, viewpoint=tilt @ np.asarray(CAMERA), fill_behind=True,
                   max_results=1)
    (whole,) = [b for b in upright.boxes if b.whole]
    axis = int(np.argmax(np.abs(np.asarray(whole.rotation).T @ up)))
    assert abs(np.asarray(whole.rotation)[:, axis] @ up) > 0.9999
    bottom = np.asarray(whole.center) @ up - whole.extents[axis] / 2
    assert bottom == pytest.approx((duck @ up).min(), abs=1e-3)  # it stands where the duck does
    (root,) = [b for b in leaning.boxes if b.whole]
    assert np.abs(np.asarray(root.rotation).T @ (tilt @ up)).max() < 0.9999


def test_faces_seen_edge_on_answer_when_no_seen_face_does():
    """A 12 x 2 x 6 cm slat seen square to its broad face, for a 5 cm hand: only closing
    across its 2 cm fits, and the faces that allows (its ends, top and bottom) are all seen
    edge-on (93–97° from the view ray). The paper's rule leaves nothing; the plan is made
    again with those faces allowed, and says so. ``edge_on_cos`` = ``min_cos`` turns it off."""
    parts = [shapes.cuboid([0, 0, 0], [0.12, 0.02, 0.06])]
    points, _ = shapes.union_surface(parts, 8000, np.random.default_rng(0))
    options = {"viewpoint": [0.0, 0.5, 0.0], "hand": {"max_opening": 0.05}, "edge_parts": False,
               "fill_behind": False}
    result = plan(points, **options)
    assert result.pregrasps, result.explanation
    assert "faces seen edge-on, up to 101.5° from the view ray, are allowed" in result.explanation
    assert "no face turned towards the camera leaves a grasp" in result.explanation
    assert all(g.width < 0.03 for g in result.pregrasps)  # across the 2 cm
    assert result.timings["total"] >= result.timings["edge_on_selection"]
    strict = plan(points, **options, filters={"visibility": {"edge_on_cos": 0.0}})
    assert strict.pregrasps == [] and "the visibility filter removed the last" in strict.explanation


def test_no_face_seen_edge_on_makes_no_second_selection(monkeypatch):
    """The same slat seen from a corner, every face at least 30° from edge-on, for a hand
    that opens 1.5 cm: nothing fits, and allowing faces seen edge-on would allow none more,
    so the selection is not made again (it would be this one): one selection, the same
    answer as with the fallback turned off."""
    planning = importlib.import_module("boxgrasp.plan")  # the package's `plan` is the function
    parts = [shapes.cuboid([0, 0, 0], [0.12, 0.02, 0.06])]
    points, _ = shapes.union_surface(parts, 8000, np.random.default_rng(0))
    options = {"viewpoint": [0.4, 0.4, 0.4], "hand": {"max_opening": 0.015},
               "edge_parts": False, "fill_behind": False}
    made = []
    selection = planning.select
    monkeypatch.setattr(planning, "select",
                        lambda *args, **kwargs: made.append(1) or selection(*args, **kwargs))
    result = plan(points, **options)
    assert len(made) == 1
    assert result.pregrasps == [] and "the size filter removed the last" in result.explanation
    assert "edge_on_selection" not in result.timings
    assert "edge-on" not in result.explanation
    strict = plan(points, **options, filters={"visibility": {"edge_on_cos": 0.0}})
    assert result.explanation == strict.explanation
    assert [r.model_dump() for r in result.rejected] == [r.model_dump() for r in strict.rejected]
