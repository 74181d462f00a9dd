"""Each filter: a case where it removes and a case where it keeps, and the task ordering."""

import numpy as np
import pytest

from boxgrasp import Box, InputError
from boxgrasp.filters import Context, order_boxes, run_all
from boxgrasp.hypotheses import generate
from boxgrasp.schema import Filters, Hand

EYE = np.eye(3)


def context(boxes, *, viewpoint=(1.0, 0.0, 0.0), up=None, support=None, obstacles=(),
            hand=None, whole=None, **filters):
    settings = Filters.model_validate(filters)
    return Context(list(boxes), hand or Hand(), settings, np.asarray(viewpoint, float),
                   None if up is None else np.asarray(up, float), support, list(obstacles),
                   whole)


def hypotheses(boxes, ctx, preshape="backup"):
    """The hypotheses of ``boxes`` for the context's hand, as plan() makes them."""
    return generate(boxes, finger_length=ctx.hand.finger_length, preshape=preshape,
                    max_opening=ctx.hand.max_opening, clearance=ctx.settings.size.clearance)


def verdicts(boxes, preshape="backup", **kwargs):
    ctx = context(boxes, **kwargs)
    h = hypotheses(boxes, ctx, preshape)
    found, _ = run_all(h, ctx)
    return h, found


def pick(h, box, face, orientation):
    return int(np.flatnonzero((h.box == box) & (h.face == face) &
                              (h.orientation_deg == orientation))[0])


def test_size_removes_too_wide_and_keeps_what_fits():
    h, v = verdicts([Box([0, 0, 0], EYE, [0.1, 0.05, 0.03])])
    wide = pick(h, 0, 4, 0)  # +z face, closing along x (0.1 m)
    fits = pick(h, 0, 4, 90)  # closing along y (0.05 m)
    assert v["size"].removed[wide] and not v["size"].removed[fits]
    assert v["size"].codes[wide] == "too_wide"
    assert "0.100 m along closing" in v["size"].reasons[wide]
    assert "max opening 0.080 m" in v["size"].reasons[wide]


def test_visibility_keeps_faces_towards_the_camera():
    h, v = verdicts([Box([0, 0, 0], EYE, [0.05, 0.05, 0.05])], viewpoint=(1.0, 0.2, 0.3))
    front, back = pick(h, 0, 0, 0), pick(h, 0, 1, 0)  # +x faces the camera, -x away
    assert not v["visibility"].removed[front]
    assert v["visibility"].removed[back]
    assert "turned away from the camera" in v["visibility"].reasons[back]
    # A second, end-effector viewpoint on the other side removes the front face too.
    h, v = verdicts([Box([0, 0, 0], EYE, [0.05, 0.05, 0.05])], viewpoint=(1.0, 0.2, 0.3),
                    visibility={"effector_viewpoint": [-1.0, 0.0, 0.0]})
    assert v["visibility"].removed[front]
    assert "end effector" in v["visibility"].reasons[front]


def test_a_face_seen_edge_on_is_not_visible_to_the_filter():
    """The filter keeps the paper's rule: a face 96° from the view ray (seen edge-on) goes;
    with ``min_cos`` -0.2 (the plan's edge-on fallback) it stays, and one 110° away goes."""
    box = [Box([0, 0, 0], EYE, [0.05, 0.05, 0.05])]
    for degrees, options, kept in ((96, {}, False), (96, {"visibility": {"min_cos": -0.2}}, True),
                                   (110, {"visibility": {"min_cos": -0.2}}, False)):
        angle = np.radians(degrees)
        eye = 3 * np.array([np.cos(angle), np.sin(angle), 0.0])
        h, v = verdicts(box, viewpoint=tuple(eye), **options)
        assert bool(v["visibility"].removed[pick(h, 0, 0, 0)]) is not kept, (degrees, options)


def stacked():
    """A 10 cm block with a 4 cm block resting on its top centre."""
    return [Box([0, 0, 0.05], EYE, [0.1, 0.1, 0.1]), Box([0, 0, 0.12], EYE, [0.04, 0.04, 0.04])]


def test_occlusion_removes_the_touching_face_only():
    h, v = verdicts(stacked())
    bottom_of_top = pick(h, 1, 5, 0)  # -z of the small block: on the big one
    top_of_base = pick(h, 0, 4, 0)  # +z of the big block: 16% covered
    side = pick(h, 1, 0, 0)
    assert v["occlusion"].removed[bottom_of_top]
    assert "100% covered" in v["occlusion"].reasons[bottom_of_top]
    assert not v["occlusion"].removed[top_of_base]
    assert not v["occlusion"].removed[side]
    assert v["occlusion"].removed.sum() == 4


def test_blocking_removes_orientations_with_a_finger_on_a_covered_face():
    h, v = verdicts(stacked())
    vertical = pick(h, 1, 0, 90)  # +x face, closing along z: a finger on the covered -z face
    horizontal = pick(h, 1, 0, 0)  # closing along y
    assert v["blocking"].removed[vertical] and not v["blocking"].removed[horizontal]
    assert "face -z of box 1" in v["blocking"].reasons[vertical]


def test_support_plane():
    flat = [Box([0, 0, 0.01], EYE, [0.05, 0.05, 0.02])]
    h, v = verdicts(flat, preshape="pincher", up=(0, 0, 1), support=0.0)
    from_below = pick(h, 0, 5, 0)  # -z face: approach points up
    top_down = pick(h, 0, 4, 0)
    side_vertical_closing = pick(h, 0, 0, 90)  # +x face, fingers above and below the block
    assert v["support"].codes[from_below] == "approach_from_below"
    assert not v["support"].removed[top_down]
    assert v["support"].codes[side_vertical_closing] == "fingers_below_support"
    assert "below the support plane" in v["support"].reasons[side_vertical_closing]
    # A power grasp would go in to the block's full depth, fingertips on the table: it is
    # raised along its approach instead, keeping its grip.
    ctx = context(flat, up=(0, 0, 1), support=0.0, viewpoint=(0.3, 0.0, 1.0))  # sees the top
    h = hypotheses(flat, ctx, "backup")
    deep = h.position[top_down].copy()
    found, _ = run_all(h, ctx)
    assert not found["support"].removed[top_down]
    assert h.position[top_down][2] > deep[2] + 0.004
    assert np.allclose(h.standoff[top_down], h.position[top_down] - 0.1 * h.approach[top_down])
    # Without `up` the filter has nothing to go on and keeps everything.
    h, v = verdicts(flat)
    assert not v["support"].removed.any()


def test_approach_cone():
    box = [Box([0, 0, 0], EYE, [0.05, 0.05, 0.05])]
    h, v = verdicts(box, up=(0, 0, 1), approach_cone={"enabled": True, "max_angle_deg": 30})
    kept = np.flatnonzero(~v["approach_cone"].removed)
    assert set(h.face[kept]) == {4}  # only the top face: approach straight down
    h, v = verdicts(box)
    assert not v["approach_cone"].removed.any()  # disabled by default


def test_collision_with_a_neighbour():
    near = [Box([0, 0, 0.03], EYE, [0.04, 0.04, 0.06]),
            Box([0.045, 0, 0.03], EYE, [0.02, 0.2, 0.06])]
    above = (0.3, 0.0, 1.0)  # sees the tops: collision tests what the other filters keep
    h, v = verdicts(near, viewpoint=above)
    squeezed = pick(h, 0, 4, 0)  # top-down, closing along x: a finger lands in the neighbour
    free = pick(h, 0, 4, 90)  # closing along y
    assert v["collision"].removed[squeezed]
    assert v["collision"].codes[squeezed] == "object_in_the_way"
    assert "meets the object itself with 0.000 m of it" in v["collision"].reasons[squeezed]
    assert not v["collision"].removed[free]
    # A scene box of another object counts the same way.
    h, v = verdicts(near[:1], obstacles=[near[1]], viewpoint=above)
    assert v["collision"].removed[squeezed]
    assert v["collision"].codes[squeezed] == "hand_collision"
    assert "scene box 0 (another object)" in v["collision"].reasons[squeezed]


def test_another_object_on_the_way_in_from_the_stand_off_brings_it_in_or_removes_the_grasp():
    """A shelf above a block, clear of the top-down hand at its grasp but across its way down
    from the stand-off: the stand-off is brought in to half or a quarter of its distance,
    the farthest that clears the shelf (a robot's pre-grasp under it); a shelf that even a
    quarter meets removes the grasp (the hand would pass through it); a shelf above the
    stand-off changes nothing. The swept hand is the hand at every pose on the way in."""
    from boxgrasp.filters import STANDOFF_FRACTIONS, swept_parts

    block = [Box([0, 0, 0.03], EYE, [0.04, 0.04, 0.06])]
    above = (0.3, 0.0, 1.0)
    ctx = context(block, viewpoint=above)
    h = hypotheses(block, ctx)
    top = pick(h, 0, 4, 90)  # top-down, closing along y
    assert np.allclose(h.approach[top], [0, 0, -1])
    run_all(h, ctx)  # the hand as the filters leave it (moved to its grip)
    centers, half, rotations = ctx.hand_parts(h)
    highest = (centers[top, :, 2] + half[top, :, 2]).max()  # the palm's top at the grasp
    way = float(np.linalg.norm(h.position[top] - h.standoff[top]))
    swept_centers, swept_half, _ = swept_parts(h, centers, half, rotations)
    assert np.isclose((swept_centers[top, :, 2] + swept_half[top, :, 2]).max(), highest + way)
    assert np.allclose(swept_centers[top, :, 2] - swept_half[top, :, 2],
                       centers[top, :, 2] - half[top, :, 2])  # the grasp's bottom
    assert STANDOFF_FRACTIONS == (0.5, 0.25)
    for gap, kept_at in ((way + 0.02, way), (0.6 * way, way / 2), (0.35 * way, way / 4),
                         (0.1 * way, None)):
        shelf = Box([0, 0, highest + gap + 0.01], EYE, [0.3, 0.3, 0.02])
        h, v = verdicts(block, obstacles=[shelf], viewpoint=above)
        assert v["collision"].removed[top] == (kept_at is None), gap
        if kept_at is None:
            assert v["collision"].codes[top] == "hand_collision"
            assert "on the way in from the stand-off" in v["collision"].reasons[top]
            assert f"brought in to {way / 4:.3f} m" in v["collision"].reasons[top]
        else:
            assert np.isclose(np.linalg.norm(h.position[top] - h.standoff[top]), kept_at)
            assert np.allclose(h.standoff[top] - h.position[top], [0, 0, kept_at])


def test_a_side_grasp_of_a_low_object_is_lifted_clear_of_the_table():
    # 4.5 cm tall: at its middle height the 6.5 cm thick palm would reach under the table.
    low = [Box([0, 0, 0.0225], EYE, [0.05, 0.05, 0.045])]
    ctx = context(low, up=(0, 0, 1), support=0.0)
    h = hypotheses(low, ctx, "pincher")
    side = pick(h, 0, 0, 0)  # +x face, closing along y: horizontal
    before = h.position[side].copy()
    found, _ = run_all(h, ctx)
    assert not found["support"].removed[side]
    lifted = h.position[side] - before
    assert lifted[2] > 0.01 and np.allclose(lifted[:2], 0)  # straight up, nothing else
    assert h.position[side][2] - ctx.hand.palm_thickness / 2 >= 0.005 - 1e-9  # clear
    # The finger (2 cm wide) still overlaps the 4.5 cm face by at least MIN_GRIP.
    assert h.position[side][2] - ctx.hand.finger_width / 2 <= 0.045 - 0.01 + 1e-9
    # Lifting cannot save a grasp whose lower finger is under the object, nor a side grasp
    # of a block too low for the palm.
    assert found["support"].codes[pick(h, 0, 0, 90)] == "fingers_below_support"
    flat = [Box([0, 0, 0.015], EYE, [0.05, 0.05, 0.03])]
    h = hypotheses(flat, ctx, "pincher")
    found, _ = run_all(h, context(flat, up=(0, 0, 1), support=0.0))
    assert found["support"].codes[side] == "fingers_below_support"


def test_a_hand_under_the_plane_even_lifted_the_most_is_not_tried_lifted():
    """The side grasps the lift does not try (``_under_the_plane``): at every lift up to the
    most, the reach test gives them no advance and no grip; level hands it does not screen
    out do come in lifted the most."""
    from scipy.spatial.transform import Rotation

    from boxgrasp.filters import SHIFT_STEPS, _hand_frame_parts, _reach, _under_the_plane

    rng = np.random.default_rng(3)
    up, floor = np.array([0.0, 0.0, 1.0]), 0.005
    screened = kept = 0
    for _ in range(6):
        boxes = []
        for _ in range(3):
            size = rng.uniform([0.02, 0.02, 0.01], [0.09, 0.09, 0.12])
            turn = Rotation.from_euler("z", rng.uniform(0, 180), degrees=True).as_matrix()
            boxes.append(Box([*rng.uniform(-0.05, 0.05, 2), size[2] / 2], turn, size))
        ctx = context(boxes, up=up, support=0.0)
        for preshape in ("backup", "pincher"):
            h = hypotheses(boxes, ctx, preshape)
            local, half = _hand_frame_parts(h, ctx.hand)
            rows = np.arange(len(h))
            lift = np.outer(rng.uniform(0, 0.04, len(h)), up)
            planned = np.einsum("ij,ij->i", h.position - h.standoff, h.approach)
            under = _under_the_plane(h, rows, lift, local, half, floor, up)
            none = np.zeros((0, 3), np.float32)
            for fraction in np.linspace(0, 1, SHIFT_STEPS)[1:]:
                advance, grip, _ = _reach(h, rows[under], lift[under] * fraction, local, half,
                                          planned, none, floor, ctx)
                assert np.all(advance == -np.inf) and np.all(grip == 0)
            level = np.abs(h.approach @ up) < 1e-6
            advance, _, _ = _reach(h, rows[level & ~under], lift[level & ~under], local, half,
                                   planned, none, floor, ctx)
            assert np.all(advance > -np.inf)
            screened, kept = screened + under.sum(), kept + (level & ~under).sum()
    assert screened > 20 and kept > 20


def test_a_grasp_is_withdrawn_clear_of_a_neighbour_before_it_is_rejected():
    # A 3 cm bump on a 4 cm block: the fingers of a deep top-down grasp of the bump would reach
    # into the block below. Withdrawn, they stop short and keep a grip.
    parts = [Box([0, 0, 0.02], EYE, [0.06, 0.06, 0.04]),
             Box([0, 0, 0.055], EYE, [0.03, 0.03, 0.03])]
    ctx = context(parts, viewpoint=(0.3, 0.0, 1.0))  # sees the tops
    h = hypotheses(parts, ctx, "backup")
    top = pick(h, 1, 4, 0)  # top-down on the bump
    before = h.position[top].copy()
    found, _ = run_all(h, ctx)
    assert not found["collision"].removed[top]
    assert h.position[top][2] > before[2]  # pulled back up along the approach
    assert 0.04 < h.position[top][2] <= 0.07 - 0.01 + 1e-9  # above the block, 1 cm of grip
    # With the whole object's box as a third box, neither the parts nor the whole see the
    # others as obstacles: the whole box's grasps touch the parts by design.
    whole = Box([0, 0, 0.035], EYE, [0.06, 0.06, 0.07])
    ctx = context([*parts, whole], whole=2, viewpoint=(0.3, 0.0, 1.0))
    assert ctx.ignored().tolist() == [[True, False, True], [False, True, True],
                                      [True, True, True]]
    h = hypotheses([*parts, whole], ctx)
    found, _ = run_all(h, ctx)
    assert not found["collision"].removed[h.box == 2].any()
    assert not found["occlusion"].removed[h.box == 2].any()


def test_disabled_filters_remove_nothing():
    h, v = verdicts(stacked(), size={"enabled": False}, occlusion={"enabled": False},
                    blocking={"enabled": False}, visibility={"enabled": False},
                    collision={"enabled": False})
    assert not any(verdict.removed.any() for verdict in v.values())


def test_order_boxes_by_criterion():
    boxes = [
        Box([0, 0, 0.05], EYE, [0.1, 0.1, 0.1]),  # big, at the centroid
        Box([0.3, 0, 0.02], EYE, [0.02, 0.02, 0.02]),  # small, far out, low
        Box([0, 0, 0.2], EYE, [0.05, 0.05, 0.05]),  # on top
    ]
    centroid, view, up = np.array([0.05, 0, 0.08]), np.array([0.0, 0, 1.0]), np.array([0, 0, 1.0])
    assert order_boxes("largest", boxes, centroid, view, up) == [0, 2, 1]
    assert order_boxes("smallest", boxes, centroid, view, up) == [1, 2, 0]
    assert order_boxes("outermost", boxes, centroid, view, up)[0] == 1
    assert order_boxes("innermost", boxes, centroid, view, up)[0] == 0
    assert order_boxes("top", boxes, centroid, view, up) == [2, 0, 1]
    assert order_boxes("bottom", boxes, centroid, view, up) == [1, 0, 2]
    assert order_boxes("nearest", boxes, centroid, view, up)[0] == 2
    assert order_boxes(1, boxes, centroid, view, up) == [1, 0, 2]
    with pytest.raises(InputError, match="needs `up`"):
        order_boxes("top", boxes, centroid, view, None)
    with pytest.raises(InputError, match="box 5 does not exist"):
        order_boxes(5, boxes, centroid, view, up)


def test_the_reach_test_against_the_points_near_each_face_equals_it_against_all():
    """The reach test runs each face's hands against the points in the box around what they
    sweep: the advance and the grip are exactly those of every hand against every point,
    here for hands on three boxes among points spread well beyond them (and a hand that
    cannot come in at all)."""
    from boxgrasp.filters import _hand_frame_parts, _reach_grouped, _reach_points

    rng = np.random.default_rng(3)
    boxes = [Box(np.array([0.0, 0.0, 0.03]), EYE, np.array([0.05, 0.04, 0.06])),
             Box(np.array([0.25, 0.1, 0.02]), EYE, np.array([0.03, 0.09, 0.04])),
             Box(np.array([-0.2, 0.2, 0.05]), EYE, np.array([0.07, 0.02, 0.1]))]
    points = np.concatenate([b.center + (rng.random((600, 3)) - 0.5) * b.extents * 1.3
                             for b in boxes] + [rng.uniform(-0.4, 0.4, (100, 3))])
    ctx = context(boxes, up=(0.0, 0.0, 1.0), support=0.0)
    h = generate(boxes, finger_length=0.05, preshape="pincher", max_opening=0.08,
                 clearance=0.005, standoff=0.1)
    rows = np.arange(len(h))
    local, half = _hand_frame_parts(h, ctx.hand)
    planned = np.einsum("ij,ij->i", h.position - h.standoff, h.approach)
    planned[5] = -np.inf  # it cannot come in: nothing is looked at for it
    points = points.astype(np.float32)
    advance, grip = _reach_grouped(h.rotation, h.standoff, local, half, h.opening, planned,
                                   points, ctx.hand, h.box[rows] * 6 + h.face[rows])
    every, held = _reach_points(h.rotation, h.standoff, local, half, h.opening, planned,
                                points, ctx.hand)
    held = np.where(np.isfinite(every), np.clip(held, 0, None), 0.0)
    assert np.isfinite(every).sum() > 50 and (held > 0).sum() > 10  # the case is not empty
    np.testing.assert_array_equal(advance, every)
    np.testing.assert_array_equal(grip, held)


def reach_reference(h, local, half, planned, points, hand, behind=None):
    """The reach test written out in float64 numpy, one hand at a time: the palm and the
    fingers stop 2 mm before the nearest point ahead within their cross-section, and do not
    come in at all (-inf) with a point in them at the stand-off or, ``behind`` (default 0)
    behind where they stop, on the way back to the stand-off they will be given; the grip is
    the depth of the material between the fingers there, from the tips to its third-nearest
    point (past two strays)."""
    from boxgrasp.filters import STOP_SHORT

    behind = np.zeros(len(h)) if behind is None else behind
    advance, grip = planned.copy(), np.zeros(len(h))
    for r in range(len(h)):
        x, y, z = ((points - h.standoff[r]) @ h.rotation[r]).T
        gaps, crossing = [], []
        for part, lateral in ((0, np.abs(y)), (1, np.abs(np.abs(y) - local[r, 1, 1]))):
            c, e = local[r, part], half[r, part]
            inside = (np.abs(x) <= e[0]) & (lateral <= e[1])
            ahead = inside & (z >= c[2] - e[2])
            gaps.append(z[ahead].min() - (c[2] + e[2]) if ahead.any() else np.inf)
            crossing.append((inside, c[2] - e[2]))
        if min(gaps) < 0:
            advance[r] = -np.inf
            continue
        advance[r] = min(advance[r], min(gaps) - STOP_SHORT)
        back = advance[r] - behind[r]
        if np.isfinite(advance[r]) and any(
                (inside & (z >= start + back) & (z < start)).any() for inside, start in crossing):
            advance[r] = -np.inf
        if not np.isfinite(advance[r]):
            continue
        between = ((np.abs(x) <= hand.finger_width / 2) & (np.abs(y) <= h.opening[r] / 2)
                   & (z <= advance[r]) & (z >= advance[r] - hand.finger_length))
        if between.sum() >= 3:
            grip[r] = advance[r] - np.sort(z[between])[2]
    return advance, grip


def test_the_compiled_reach_test_against_the_same_test_in_numpy():
    """The compiled reach test (float32, as the points are) against a float64 one written
    out with numpy, hand by hand: the same advance and grip to float32's rounding."""
    from boxgrasp.filters import _hand_frame_parts, _reach, _reach_points

    rng = np.random.default_rng(7)
    boxes = [Box(np.array([0.0, 0.0, 0.04]), EYE, np.array([0.06, 0.04, 0.08])),
             Box(np.array([0.15, 0.05, 0.02]), EYE, np.array([0.03, 0.1, 0.04]))]
    points = np.concatenate([b.center + (rng.random((500, 3)) - 0.5) * b.extents
                             for b in boxes]).astype(np.float32)
    # A lid over the second box, behind the palms of its top-down hands at their stand-off:
    # they stop on the box short of their planned approach, and their way back meets it.
    # (A 6 cm palm, as the lid's height is chosen for.)
    lid = np.array([0.15, 0.05, 0.23]) + (rng.random((200, 3)) - 0.5) * [0.04, 0.04, 0.01]
    points = np.concatenate([points, lid]).astype(np.float32)
    ctx = context(boxes, up=(0.0, 0.0, 1.0), hand=Hand(palm_depth=0.06))
    h = generate(boxes, finger_length=0.05, preshape="backup", max_opening=0.08,
                 clearance=0.005, standoff=0.1)
    local, half = _hand_frame_parts(h, ctx.hand)
    planned = np.einsum("ij,ij->i", h.position - h.standoff, h.approach)
    # One pass from the stand-off, and the filters' reach test (a hand stopped short must
    # come in again from the stand-off it will be given, the planned distance behind).
    advance, grip = _reach_points(h.rotation, h.standoff, local, half, h.opening, planned,
                                  points, ctx.hand)
    rows = np.arange(len(h))
    ctx.points = points
    settled, held, _ = _reach(h, rows, np.zeros((len(h), 3)), local, half, planned, points,
                              None, ctx)
    for got, kept, behind in ((advance, grip, None), (settled, held, planned)):
        expected_advance, expected_grip = reach_reference(h, local, half, planned,
                                                          points.astype(float), ctx.hand,
                                                          behind)
        come = np.isfinite(got)
        assert (got[come] < planned[come] - 0.01).sum() > 3 and (kept > 0.005).sum() > 10
        np.testing.assert_array_equal(come, np.isfinite(expected_advance))
        np.testing.assert_allclose(got[come], expected_advance[come], atol=1e-6)
        np.testing.assert_allclose(kept, expected_grip, atol=1e-6)
    assert (~np.isfinite(advance)).sum() > 3  # the other box in the hand at the stand-off
    assert (~np.isfinite(settled)).sum() > (~np.isfinite(advance)).sum()  # or on the way back


def test_a_hand_comes_in_only_from_a_stand_off_clear_of_the_object_and_a_clear_way_back():
    """A hand stopped short keeps its stand-off the planned distance behind where it stops,
    so the way back there must hold no point of the object (the frying pan of the scanned
    confirmation: its palm at the stand-off in the pan's far wall); nor may the hand hold a
    point at the stand-off itself. In the hand's frame (z along the approach, the fingertips
    at 0, a 6 cm palm from -0.11 to -0.05): a stopper 3 cm ahead of a fingertip, and a wall
    behind the palm."""
    from boxgrasp.filters import STOP_SHORT, _hand_frame_parts, _reach, _reach_points

    box = Box(np.array([0.0, 0.0, 0.04]), EYE, np.array([0.04, 0.04, 0.08]))
    ctx = context([box], up=(0.0, 0.0, 1.0), hand=Hand(palm_depth=0.06))
    h = generate([box], finger_length=0.05, preshape="backup", max_opening=0.08,
                 clearance=0.005, standoff=0.1).take([0])
    local, half = _hand_frame_parts(h, ctx.hand)
    finger = local[0, 1, 1]  # a finger's centre across the closing

    planned = np.array([0.1])

    def reach(*where, back=True):
        frame = np.array([[0.0, finger, 0.03], *where])  # the stopper first
        world = (h.standoff[0] + frame @ h.rotation[0].T).astype(np.float32)
        if not back:  # one pass from the stand-off
            return _reach_points(h.rotation, h.standoff, local, half, h.opening, planned,
                                 world, ctx.hand)[0][0]
        return _reach(h, np.array([0]), np.zeros((1, 3)), local, half, planned, world, None,
                      ctx)[0][0]

    stop = 0.03 - STOP_SHORT
    assert np.isclose(reach(), stop, atol=1e-6)  # the stopper alone
    # The new stand-off is 0.1 - 0.028 behind the old one: a wall 4 cm behind the palm is in
    # the way back, one 8 cm behind is not.
    assert reach([0.0, 0.0, -0.15]) == -np.inf
    assert np.isclose(reach([0.0, 0.0, -0.19]), stop, atol=1e-6)
    assert np.isclose(reach([0.0, 0.0, -0.15], back=False), stop, atol=1e-6)  # not asked
    assert reach([0.0, 0.0, -0.08], back=False) == -np.inf  # in the palm at the stand-off
    assert np.isclose(reach([0.2, 0.0, -0.15]), stop, atol=1e-6)  # beside the palm: clear

    # In a plan's filters: a 3 cm box's side grasps from +x, with a wall of the object where
    # their palms are at the stand-off (as the pan's far side was), are the collision
    # filter's, and say why; without the wall they are kept.
    rng = np.random.default_rng(5)
    part = Box(np.array([0.0, 0.0, 0.08]), EYE, np.array([0.03, 0.04, 0.06]))
    own = part.center + (rng.random((3000, 3)) - 0.5) * part.extents
    wall = np.c_[rng.uniform(0.15, 0.16, 3000), rng.uniform(-0.1, 0.1, 3000),
                 rng.uniform(0.0, 0.15, 3000)]  # the palms at the stand-off: x 0.135-0.195
    for points, blocked in ((own, False), (np.concatenate([own, wall]), True)):
        ctx = context([part], viewpoint=(1.0, 0.0, 0.5), up=(0, 0, 1), support=0.0)
        ctx.points = points.astype(np.float32)
        h = hypotheses([part], ctx)
        found, _ = run_all(h, ctx)
        # (those whose palm, upright, would reach under the table are the support filter's)
        side = np.flatnonzero((h.approach[:, 0] < -0.99) & ~found["support"].removed)
        assert len(side) and found["collision"].removed[side].all() == blocked
        if blocked:
            assert "would start in the object itself" in found["collision"].reasons[side[0]]
        else:
            assert not found["collision"].removed[side].any()


def test_a_pincher_on_a_thin_box_keeps_its_grip_through_the_noise_of_the_top():
    """A pincher goes half a thin box's depth down. On a rim band 1.5 cm high seen with 1 mm
    of depth noise, the box reaches up to the highest point, so the fingers find a little
    less than that half of material between them: the grip a pincher on a box this thin
    needs (80 % of its half) keeps the grasp, and a hand stopped on the top with less is
    still refused."""
    from boxgrasp.filters import THIN_GRIP

    rng = np.random.default_rng(0)
    count = 4000
    top = np.c_[rng.uniform(-0.06, 0.06, count), rng.uniform(-0.0125, 0.0125, count),
                0.015 + rng.normal(0, 0.001, count)]
    walls = np.c_[rng.uniform(-0.06, 0.06, count), rng.choice([-0.0125, 0.0125], count),
                  rng.uniform(0, 0.015, count)]
    points = np.concatenate([top, walls])
    band = [Box.enclosing(points, EYE)]
    ctx = context(band, viewpoint=(0.3, -0.3, 0.4), up=(0, 0, 1), support=0.0)
    ctx.points = points.astype(np.float32)
    h = hypotheses(band, ctx, "pincher")
    across = pick(h, 0, 4, 90)  # top-down (+z face), closing across the band
    assert abs(h.closing[across][1]) == 1
    found, _ = run_all(h, ctx)
    depth = band[0].extents[2]
    assert depth < 0.02
    assert THIN_GRIP * depth <= ctx.grip[across] < depth / 2  # less than the planned half
    assert not found["collision"].removed[across]
    # Stopped on the top by a 5 mm ridge: a grip of 2-3 mm is not one.
    ridge = np.c_[rng.uniform(-0.06, 0.06, 500), np.full(500, 0.0125 + 0.012),
                  rng.uniform(0.015, 0.020, 500)]
    ctx.points = np.concatenate([points, ridge]).astype(np.float32)
    ctx.grip = ctx.stopped = None
    ctx._hand_parts = None
    h = hypotheses(band, ctx, "pincher")
    found, _ = run_all(h, ctx)
    assert found["collision"].removed[across]


def test_palm_clearance_keeps_the_palm_that_far_from_the_object():
    """``filters.collision.palm_clearance``: a bottle taken from above by its body under the
    neck, every pre-grasp's palm face at least the clearance short of the object's points in
    the palm's cross-section (by default, none: the palm comes as near as the fingers)."""
    from scipy.spatial.transform import Rotation

    from boxgrasp.plan import prepare
    from boxgrasp.teacher.render import TABLE_CAMERA, TABLE_RANGE, drop

    world, _ = drop("bottle_like", seed=0)
    try:
        view = {"depth": world.depth_image(TABLE_CAMERA), "up": [0, 0, 1],
                "calibration": TABLE_CAMERA.world_calibration(), "stereo": TABLE_RANGE}
    finally:
        world.close()
    prepared = prepare(**view, max_results=50, filters={"quality": {"enabled": False}})[0]
    hand = Hand()

    def least_gap(clearance):
        plan = prepared.select(filters={"collision": {"palm_clearance": clearance}})
        assert plan.pregrasps, plan.explanation
        gaps = []
        for g in plan.pregrasps:
            local = (prepared.points - g.position) @ Rotation.from_quat(g.quaternion).as_matrix()
            ahead = ((np.abs(local[:, 0]) <= hand.palm_thickness / 2)
                     & (np.abs(local[:, 1]) <= hand.palm_width / 2)
                     & (local[:, 2] >= -hand.finger_length - hand.palm_depth))
            if ahead.any():
                gaps.append(local[ahead, 2].min() + hand.finger_length)
        return min(gaps)

    assert least_gap(0.0) < 0.005  # some palm comes within half a centimetre
    assert least_gap(0.01) >= 0.01 - 1e-3
