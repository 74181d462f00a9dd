"""Grasps of real objects at their true size, from one rendered depth view (issue 14): the rim
of a cup wider than the hand, a can a few millimetres narrower than the hand's opening, an
upright cup with the fingers kept above the table, and empty plans that say which filter and
by how much."""

import importlib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from boxgrasp.plan import plan_images, prepare
from boxgrasp.ranking import TAPER_LIMIT
from boxgrasp.schema import EDGE_BAND, Hand
from boxgrasp.teacher.hands import PandaHand, execute, execute_each
from boxgrasp.teacher.render import TABLE_CAMERA, TABLE_RANGE, drop
from boxgrasp.teacher.render import Scene as World


def view_of(world) -> dict:
    """One depth image of ``world`` from the robot's camera, as :func:`plan_images`' keyword
    arguments with `up`: planned several ways, the same noisy image each time."""
    return {"depth": world.depth_image(TABLE_CAMERA),
            "calibration": TABLE_CAMERA.world_calibration(), "up": [0, 0, 1],
            "stereo": TABLE_RANGE}


def depth_plan(world, **options):
    """What the simulated robot's camera sees of ``world``, planned with `up` and the defaults."""
    return plan_images(**view_of(world), **options)


def one_view(name: str) -> dict:
    """:func:`view_of` object ``name`` dropped at seed 0."""
    world, _ = drop(name, seed=0)
    try:
        return view_of(world)
    finally:
        world.close()


def hand_corners(grasp, hand: Hand) -> np.ndarray:
    """The corners ``(24, 3)`` of the palm and the two open fingers of a pre-grasp, as the
    planner models the hand."""
    frame = Rotation.from_quat(grasp.quaternion).as_matrix()
    fw, fl = hand.finger_width, hand.finger_length
    side = grasp.opening / 2 + fw / 2
    parts = [((0, 0, -(fl + hand.palm_depth / 2)),
              (hand.palm_thickness / 2, hand.palm_width / 2, hand.palm_depth / 2)),
             ((0, side, -fl / 2), (fw / 2, fw / 2, fl / 2)),
             ((0, -side, -fl / 2), (fw / 2, fw / 2, fl / 2))]
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    local = np.concatenate([np.asarray(c) + signs * np.asarray(e) for c, e in parts])
    return np.asarray(grasp.position) + local @ frame.T


@pytest.fixture(scope="module")
def cup():
    """An upright cup wider than the 8 cm hand (10.6 x 8 cm with its handle), and its plan."""
    world, body = drop("household/orange_cup", seed=0)
    result = depth_plan(world)
    yield world, body, result
    world.close()


def test_a_cup_wider_than_the_hand_is_grasped_by_its_rim_or_handle(cup):
    world, body, result = cup
    assert result.pregrasps, result.explanation
    first = result.pregrasps[0]
    box = result.boxes[first.box]
    whole = [b for b in result.boxes if b.whole][0]
    assert min(whole.extents[:2]) > 0.08  # nothing fits around the cup itself
    # A part: an edge band (the rim) or a part much smaller than the cup (the handle).
    assert box.parent is not None or box.volume < 0.3 * whole.volume
    assert first.width < 0.04  # a wall between the fingers, not the cup
    outcome = execute(PandaHand(world.client), body, first)
    assert outcome.success, outcome.reason


def test_an_upright_cup_keeps_the_fingers_above_the_table(cup):
    _, _, result = cup
    floor = result.scene["support_height"] + 0.005  # filters.support.clearance
    for grasp in result.pregrasps:
        assert hand_corners(grasp, Hand())[:, 2].min() >= floor - 1e-6


def test_a_can_a_little_narrower_than_the_hand_is_grasped():
    """7.5 cm across: 5 mm less than the Panda opens. The clearance the hand keeps shrinks to
    what it needs (2 mm each side) instead of refusing it, and the can is lifted within the
    three tries a controller makes (the simulated-hand client's protocol). The first choice of
    the context model here is a top-down squeeze across an end band, off the can's axis, which
    pushes the can away; the side grasp after it holds."""
    world = World(seed=1)
    body = world.add_parts("can", [("cylinder", (0.0375, 0.12), (0, 0, 0), 0)])
    world.settle()
    try:
        result = depth_plan(world)
        assert result.pregrasps, result.explanation
        first = result.pregrasps[0]
        assert 0.07 < first.width <= 0.08 - 2 * 0.002
        assert first.opening == pytest.approx(0.08)  # as far as it opens
        outcomes = execute_each(PandaHand(world.client), body, result.pregrasps[:3],
                                until_held=True)
    finally:
        world.close()
    assert outcomes[-1].success, [o.reason for o in outcomes]


def test_an_empty_plan_names_the_filter_and_the_numbers():
    """A 9 x 11 x 4 cm carton lying flat is too wide for the 8 cm hand everywhere but across
    its height, and there the lower finger would go under the table."""
    world = World(seed=0)
    world.add_box("carton", (0.09, 0.114, 0.039))
    world.settle()
    try:
        result = depth_plan(world, filters={"quality": {"enabled": False}})
    finally:
        world.close()
    assert result.pregrasps == []
    explanation = result.explanation
    assert "the support filter removed the last" in explanation, explanation
    least = float(explanation.split("the least by ")[1].split(" m")[0])
    assert 0 < least < 0.15  # how far under the table the hand (its 20 cm palm) would go
    assert "0.005 m above the plane" in explanation
    # Why: from above, every approach needed more than the hand opens; the carton is low.
    assert "from above, the size filter removed every approach first" in explanation
    need = float(explanation.split("the least opening they need is ")[1].split(" m")[0])
    assert 0.09 <= need < 0.1 and "the hand opens 0.080 m" in explanation
    high = float(explanation.split("the object rises ")[1].split(" m")[0])
    assert high == pytest.approx(0.039, abs=0.006)
    assert "check `up`" not in explanation  # nothing is wrong with the request


def test_an_empty_plan_from_a_wrong_support_height_says_to_check_it():
    """An empty plan the request made: a carton the hand fits from above, with
    ``filters.support.height`` set above it (a wrong table height), loses every approach to
    the support filter, those from above too, so the plan says to check ``up`` and the
    height, not that the object is too wide."""
    world = World(seed=0)
    world.add_box("carton", (0.05, 0.06, 0.04))
    world.settle()
    try:
        result = depth_plan(world, filters={"support": {"height": 0.1}})
    finally:
        world.close()
    assert result.pregrasps == [], result.pregrasps[:1]
    assert "the support filter removed the last" in result.explanation, result.explanation
    assert "check `up` and filters.support.height" in result.explanation
    assert "from above, the size filter" not in result.explanation


def test_an_edge_band_across_a_gap_is_two_parts():
    """A box wider than the hand whose end band holds two pieces 10 cm apart (a frame's two
    bars, as a lying clamp shows them): each is an edge part of its own, centred on its
    material — one band across the gap would put the grasp in the air between them."""
    from boxgrasp.box import Box
    from boxgrasp.decompose import Decomposition, Part
    from boxgrasp.plan import candidates, parse_request

    rng = np.random.default_rng(0)
    # A 20 x 16 x 3 cm slab's outline: at x = +0.09 two bar ends (y = ±0.06, 2 cm wide).
    ends = [np.c_[rng.uniform(0.08, 0.10, 400), rng.uniform(y - 0.01, y + 0.01, 400),
                  rng.uniform(0, 0.03, 400)] for y in (-0.06, 0.06)]
    rest = np.c_[rng.uniform(-0.10, 0.05, (3000, 1)), rng.uniform(-0.08, 0.08, (3000, 1)),
                 rng.uniform(0, 0.03, (3000, 1))]
    points = np.concatenate([*ends, rest])
    box = Box.enclosing(points, np.eye(3))
    part = Part(0, box, np.arange(len(points)))
    decomposition = Decomposition((part,), (), np.zeros(0, int), 0.93, 30, root=part)
    request = parse_request(up=[0, 0, 1], viewpoint=[0.5, 0.3, 0.5])
    parts, _, parents, _ = candidates(decomposition, points, request, None)
    at_end = [p.box for p, parent in zip(parts, parents, strict=True)
              if parent >= 0 and p.box.center[0] > 0.07]
    assert at_end
    assert not [b for b in at_end if abs(b.center[1]) < 0.04]  # none in the gap
    for y in (-0.06, 0.06):  # each bar end its own part
        assert [b for b in at_end if abs(b.center[1] - y) < 0.01 and b.extents[1] < 0.03]


def test_a_single_box_that_leans_gets_the_upright_box_beside_it():
    """One view of a thin object lying flat (a fork: its tines curve) can fit one box rolled
    26° off level, whose top-down grasps put a finger under the table. The upright box
    around the object is then a candidate too; a single box that stands is left alone."""
    from scipy.spatial.transform import Rotation as R

    from boxgrasp.box import Box
    from boxgrasp.decompose import Decomposition, Part
    from boxgrasp.mvbb import upright_box
    from boxgrasp.plan import candidates, parse_request

    rng = np.random.default_rng(0)
    points = np.c_[rng.uniform(-0.1, 0.1, 2000), rng.uniform(-0.015, 0.015, 2000),
                   rng.uniform(0, 0.018, 2000)]
    request = parse_request(up=[0, 0, 1], viewpoint=[0.4, -0.3, 0.4])
    upright = upright_box(points, [0, 0, 1], 0.0)
    for angle, added in ((26.0, True), (5.0, False)):
        rolled = R.from_euler("x", angle, degrees=True).as_matrix()
        part = Part(0, Box.enclosing(points, rolled), np.arange(len(points)))
        decomposition = Decomposition((part,), (), np.zeros(0, int), 0.93, 30, root=part)
        parts, whole, _, _ = candidates(decomposition, points, request, upright)
        assert (whole is not None) == added, angle
        if added:
            assert parts[whole].box is upright
            assert abs(parts[whole].box.rotation[:, 2] @ [0, 0, 1]) > 0.999


def test_a_plate_rim_the_fitted_opening_cannot_grip_is_grasped_opened_wider():
    """A 26 cm dinner plate (3.3 cm high, a sloped rim): the hand opened to the edge band's
    width puts its inner finger on the slope, stopped before it grips 1 cm of the rim, so
    every hypothesis goes. With ``widen: never`` the plan is empty; by default the plan is
    made again with the hand opened wider, the inner finger down beside the wall, and says so."""
    view = one_view("household/plate")  # one noisy image for every plan below
    strict = plan_images(**view, filters={"collision": {"widen": "never"}})
    result = plan_images(**view)
    assert strict.pregrasps == []
    assert result.pregrasps, result.explanation
    assert "opened wider, up to max_opening 0.080 m" in result.explanation
    assert strict.explanation in result.explanation  # the first selection's reason, kept
    # The selection made again is the one `widen: always` makes (it takes the widened hands
    # the first selection found when it asked whether any would grip).
    always = plan_images(**view, filters={"collision": {"widen": "always"}})
    assert [g.model_dump() for g in result.pregrasps] == [g.model_dump()
                                                          for g in always.pregrasps]
    clearance = 0.002  # filters.size.min_clearance: the least the fitted opening leaves
    for grasp in result.pregrasps:
        assert grasp.width + 2 * clearance < grasp.opening <= 0.08 + 1e-9
        corners = hand_corners(grasp, Hand())
        assert corners[:, 2].min() > 0.004  # the fingertips above the table


def test_a_bar_whose_middle_a_stem_joins_is_grasped_beside_the_stem():
    """An I-shaped slab lying flat (random/200 at true size: two 2.5 cm bars 9.5 cm long, a
    3.3 cm stem between them, 3.3 cm high): the slab is wider than the hand every way, and a
    hand at the middle of a bar puts its inner finger on the stem, so every hypothesis goes.
    By default the plan is made again with the hands moved along the bar, the inner finger
    down beside the stem; the first of them lifts the slab in pybullet."""
    world, body = drop("random/200", seed=0)
    try:
        view = view_of(world)
        strict = plan_images(**view, filters={"collision": {"widen": "never"}})
        result = plan_images(**view)
        assert strict.pregrasps == []
        assert result.pregrasps, result.explanation
        assert "moved along the face" in result.explanation
        boxes = {b.id: b for b in result.boxes}
        for grasp in result.pregrasps:
            box = boxes[grasp.box]
            frame = Rotation.from_quat(grasp.quaternion).as_matrix()
            offset = np.asarray(grasp.position) - np.asarray(box.center)
            along = abs(offset @ frame[:, 0])  # across the closing, on the face
            assert along > 0.01, (grasp.box, along)  # not at the face's middle
            assert hand_corners(grasp, Hand())[:, 2].min() > 0.004  # above the table
        outcome = execute(PandaHand(world.client), body, result.pregrasps[0])
    finally:
        world.close()
    assert outcome.success, outcome.reason


def test_a_bar_seen_deeper_than_it_is_is_grasped_on_less_of_it():
    """The same slab at seed 4: its near bar is seen 4 cm deep, wider than it is, and opened
    wider or moved beside the stem the hand closes on 7-8 mm of it, short of the 1 cm
    (``filters.collision.min_grip``) a grip needs: every hypothesis goes. The plan is then
    made again on half of that, and says so; its first grasp lifts the slab in pybullet."""
    world, body = drop("random/200", seed=4)
    try:
        view = view_of(world)
        strict = plan_images(**view, filters={"collision": {"widen": "never"}})
        result = plan_images(**view, task="pick", max_results=3)
        assert strict.pregrasps == []
        assert result.pregrasps, result.explanation
        assert "with 0.010 m of the object between its fingers" in result.explanation
        assert "a grip on 0.005 m is allowed" in result.explanation
        assert "shallow_selection" in result.timings
        # The same setting asked for: the same pre-grasps, with no selection made again.
        asked = plan_images(**view, task="pick", max_results=3,
                            filters={"collision": {"widen": "always", "min_grip": 0.005}})
        assert [g.model_dump() for g in asked.pregrasps] == [g.model_dump()
                                                             for g in result.pregrasps]
        outcome = execute(PandaHand(world.client), body, result.pregrasps[0])
    finally:
        world.close()
    assert outcome.success, outcome.reason


def test_a_rounded_end_is_grasped_on_a_narrower_edge_band():
    """random/070 at seed 0, a low rounded blob (10.5 x 9.4 x 3.6 cm) wider than the hand every
    way: across a 2.5 cm edge band the inner finger lands on the blob, along one the band is
    longer than the hand opens, and nothing else grips either. The plan is then made again
    with bands half as deep (a rounded end's tip, shorter than the band behind it, which the
    fingers close along), and says so; its first grasp lifts the blob in pybullet."""
    world, body = drop("random/070", seed=0)
    try:
        view = view_of(world)
        result = plan_images(**view, task="pick", max_results=3)
        assert result.pregrasps, result.explanation
        assert "no hand keeps a grasp on an edge band of 0.0250 m" in result.explanation
        assert "bands of 0.0125 m are taken off the ends" in result.explanation
        assert "narrow_band_selection" in result.timings
        # Not made again (the teacher's selections, box by box): empty, on the 2.5 cm bands.
        kept = prepare(**view, task="pick", max_results=3)[0].select(narrow=False)
        assert kept.pregrasps == []
        first = result.pregrasps[0]
        box = result.boxes[first.box]
        parts = [b for b in result.boxes if b.parent is None]  # the decomposition's, the same
        assert [b.model_dump() for b in kept.boxes[:len(parts)]] == [b.model_dump()
                                                                     for b in parts]
        assert not any(np.allclose(b.extents, box.extents) for b in kept.boxes)
        assert box.parent is not None and min(box.extents) <= 0.0125 + 1e-9
        # Bands that deep asked for: the same pre-grasps, with no band selection made again.
        asked = plan_images(**view, task="pick", max_results=3, edge_band=0.0125)
        assert "narrow_band_selection" not in asked.timings
        assert [g.model_dump() for g in asked.pregrasps] == [g.model_dump()
                                                             for g in result.pregrasps]
        outcome = execute(PandaHand(world.client), body, first)
    finally:
        world.close()
    assert outcome.success, outcome.reason


def test_a_blob_squeezed_out_by_a_narrowing_flank_is_grasped_on_a_flat_one():
    """random/145 at seed 0: the model's first grasp closes the pads on a flank that narrows
    across them (a taper over 1.5) and the blob slips out; ranked after the grasps on flat
    flanks (``taper_last``), the first is one of those, and it lifts the blob in pybullet.
    (random/120 was this scene until the model learnt to put it last itself.)"""
    world, body = drop("random/145", seed=0)
    try:
        view = view_of(world)
        model = plan_images(**view, task="pick", max_results=3, taper_last=False)
        result = plan_images(**view, task="pick", max_results=3)
        assert model.pregrasps[0].scores.taper > TAPER_LIMIT
        first = result.pregrasps[0]
        assert first.scores.taper <= TAPER_LIMIT
        assert first.hypothesis != model.pregrasps[0].hypothesis
        steep, flat = execute_each(PandaHand(world.client), body, [model.pregrasps[0], first])
    finally:
        world.close()
    assert not steep.success
    assert flat.success, flat.reason


def test_pads_on_a_ridge_under_a_shoulder_flare_and_on_a_wall_do_not():
    """``ranking.pad_flare`` on a bottle's points (a 7 cm body up to 13 cm, a shoulder
    narrowing to 2.4 cm by 15 cm): pads from above with their tips at 13.3 cm close on the
    body's last 4 mm and the width falls behind them (the flare, over 1.5); at 10 cm they
    close on the wall along their length (a contact longer than one bin)."""
    from types import SimpleNamespace

    from boxgrasp.ranking import FLARE_BIN, pad_flare

    angle = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    heights = np.arange(0, 0.15, 0.0005)
    radius = np.where(heights <= 0.13, 0.035, 0.035 - (heights - 0.13) * 1.15)
    points = np.concatenate([np.column_stack([r * np.cos(angle), r * np.sin(angle),
                                              np.full_like(angle, z)])
                             for r, z in zip(radius, heights, strict=True)])
    down = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]])  # x across, y closing, z approach
    hands = SimpleNamespace(rotation=np.stack([down, down]),
                            position=np.array([[0, 0, 0.133], [0, 0, 0.1]]),
                            opening=np.array([0.08, 0.08]))
    flare, contact = pad_flare(hands, np.arange(2), points, Hand())
    assert flare[0] > TAPER_LIMIT and contact[0] <= FLARE_BIN + 1e-9
    assert contact[1] > FLARE_BIN


def test_a_bottle_taken_under_its_shoulder_is_grasped_on_its_wall():
    """A bottle (generated, bottle seed 41) at scene seed 2: the model's first grasp closes
    the pads on the body's edge under the shoulder and the bottle slips out; ranked after the
    others (``flare_last``), the first grasp lifts it in pybullet. (Bottle seed 37 was this
    scene until the model learnt to put it last itself.)"""
    import tempfile
    from pathlib import Path

    from boxgrasp.teacher import generated

    folder = Path(tempfile.mkdtemp()) / "bottle"
    generated.write_object(generated.bottle(np.random.default_rng(41)), folder, "bottle")
    world, body = drop(str(folder / "model.urdf"), seed=2)
    try:
        prepared = prepare(**view_of(world), task="pick", max_results=3)[0]
        model, result = prepared.select(flare_last=False), prepared.select()
        first = result.pregrasps[0]
        assert first.hypothesis != model.pregrasps[0].hypothesis
        assert model.pregrasps[0].scores.flare > TAPER_LIMIT >= first.scores.flare
        ridge, wall = execute_each(PandaHand(world.client), body, [model.pregrasps[0], first])
    finally:
        world.close()
    assert not ridge.success
    assert wall.success, wall.reason


def test_a_plan_that_grips_at_the_fitted_opening_is_not_widened():
    """The fallback changes only empty plans: an upright cup's plan is the same with
    ``widen: never`` and by default, every hand opened to what its box needs."""
    view = one_view("household/orange_cup")  # one noisy image for every plan below
    strict = plan_images(**view, filters={"collision": {"widen": "never"}})
    result = plan_images(**view)
    assert result.pregrasps
    assert [g.model_dump() for g in result.pregrasps] == [g.model_dump()
                                                          for g in strict.pregrasps]
    assert "opened wider" not in (result.explanation or "")
    # Opened wider in every plan, some of the hands the cup's body stopped short grip.
    collision = lambda p: next(s for s in p.stages if s.name == "collision")  # noqa: E731
    wide = plan_images(**view, filters={"collision": {"widen": "always"}})
    assert collision(wide).removed < collision(strict).removed
    assert collision(wide).kept > collision(strict).kept


def test_an_empty_plan_is_not_made_again_on_bands_that_narrowing_leaves_as_long(monkeypatch):
    """A book lying flat keeps no grasp (the independent search finds none either): its edge
    bands are as long at half the depth, so the plan is not made again on them (that found
    nothing and cost some 70 ms of the empty plan). A blob's rounded end is: see
    ``test_a_rounded_end_is_grasped_on_a_narrower_edge_band``."""
    planning = importlib.import_module("boxgrasp.plan")
    view = one_view("household/book_1")
    bands = []
    select = planning.select

    def counted(points, decomposition, request, **options):
        bands.append(request.edge_band)
        return select(points, decomposition, request, **options)

    monkeypatch.setattr(planning, "select", counted)
    result = plan_images(**view)
    assert result.pregrasps == [] and result.explanation
    assert bands and set(bands) == {EDGE_BAND}
    monkeypatch.setattr(planning, "_narrower_fits", lambda *args: True)
    bands.clear()
    again = plan_images(**view)
    assert again.pregrasps == [] and EDGE_BAND * planning.NARROW_BAND in bands


def test_pad_flare_visits_the_points_each_hand_would_by_brute_force():
    """``pad_flare`` sorts the points into a grid and looks at the cells each hand's region
    meets; on random hands in a dense random cloud it gives what visiting every point for
    every hand gives (a numpy computation of the same measure)."""
    from types import SimpleNamespace

    from boxgrasp.ranking import FLARE_BEHIND, FLARE_BEYOND, FLARE_BIN, FLARE_CONTACT, pad_flare

    rng = np.random.default_rng(3)
    points = (rng.normal(size=(20000, 3)) * [0.03, 0.02, 0.04]).astype(np.float32)
    count = 40
    hands = SimpleNamespace(rotation=Rotation.random(count, random_state=3).as_matrix(),
                            position=rng.normal(size=(count, 3)) * 0.02,
                            opening=rng.uniform(0.02, 0.08, count))
    hand = Hand()
    flare, contact = pad_flare(hands, np.arange(count), points, hand)
    bins = int(np.ceil((FLARE_BEYOND + hand.finger_length) / FLARE_BIN - 1e-6))
    expected_flare, expected_contact = np.zeros(count), np.zeros(count)
    for r in range(count):
        local = (points.astype(float) - hands.position[r]) @ hands.rotation[r]
        inside = ((np.abs(local[:, 0]) <= 0.625 * hand.finger_width)
                  & (np.abs(local[:, 1]) <= hands.opening[r] / 2)
                  & (local[:, 2] <= FLARE_BEYOND) & (local[:, 2] >= -hand.finger_length))
        k = np.clip(np.floor((FLARE_BEYOND - local[inside, 2]) / FLARE_BIN).astype(int), 0,
                    bins - 1)
        width = np.full(bins, np.nan)
        for b in range(bins):
            if (k == b).sum() >= 2:
                width[b] = np.ptp(local[inside, 1][k == b])
        if np.isnan(width).all():
            continue
        touching = np.flatnonzero(width >= np.nanmax(width) - FLARE_CONTACT)
        expected_contact[r] = (touching.max() - touching.min() + 1) * FLARE_BIN
        behind = [j for j in range(touching.max() + 1,
                                   min(touching.max() + FLARE_BEHIND, bins - 1) + 1)
                  if not np.isnan(width[j])]
        if behind:
            expected_flare[r] = ((np.nanmax(width) - width[behind[-1]])
                                 / ((behind[-1] - touching.max()) * FLARE_BIN))
    assert (expected_flare > 0).sum() >= 10  # the cloud reaches most hands' pads
    np.testing.assert_allclose(flare, expected_flare, atol=1e-3)
    np.testing.assert_allclose(contact, expected_contact)
