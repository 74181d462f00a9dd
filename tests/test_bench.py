"""The benchmarks time what their targets state: one BLAS thread."""

import ast
from pathlib import Path

import pytest

BENCH = Path(__file__).parent.parent / "bench"
TIMED = sorted(p for p in BENCH.glob("*.py")
               if "_timing" in p.read_text() and p.name != "_timing.py")
#: Modules that load numpy's BLAS (OpenBLAS reads its thread count when it loads).
LOADS_BLAS = ("numpy", "scipy", "boxgrasp", "clients", "httpx", "torch")


@pytest.mark.parametrize("path", TIMED, ids=lambda p: p.name)
def test_a_timed_benchmark_sets_one_thread_before_numpy_loads(path):
    """``bench/_timing`` sets ``OPENBLAS_NUM_THREADS=1`` when it is imported; imported after
    numpy, the benchmark would time two threads."""
    first_blas = timing = None
    for node in ast.parse(path.read_text()).body:  # the module's own, top-level imports
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        else:
            continue
        if timing is None and any(n == "_timing" for n in names):
            timing = node.lineno
        if first_blas is None and any(n.split(".")[0] in LOADS_BLAS for n in names):
            first_blas = node.lineno
    assert timing is not None, f"{path.name} times with _timing but does not import it"
    assert first_blas is None or timing < first_blas, (
        f"{path.name}: _timing (line {timing}) after a module that loads BLAS "
        f"(line {first_blas})")
    assert len(TIMED) >= 8


def test_a_page_written_again_keeps_what_was_written_after_its_figures():
    import importlib.util

    # Loaded from its file: bench/ on sys.path would shadow the service package (its
    # bench/service.py) for every process started after it.
    spec = importlib.util.spec_from_file_location("bench_page", BENCH / "page.py")
    page_module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(page_module)
    written_after_the_figures = page_module.written_after_the_figures

    page = ("# Title\n\nWhat it measures.\n\n## The figures\n\n```\nmedian 5.2x\n```\n\n"
            "## Against the tree before\n\nA note.\n\n## Another change\n\nMore.\n")
    kept = written_after_the_figures(page)
    assert kept == "## Against the tree before\n\nA note.\n\n## Another change\n\nMore.\n"
    assert written_after_the_figures("# Title\n\n## The figures\n\n```\n5x\n```\n") == ""
    assert written_after_the_figures("# A page without figures\n\n## Notes\n") == ""


def _paired():
    """``bench/paired.py`` as a module (it imports ``against`` from ``bench/``)."""
    import importlib.util
    import sys

    sys.path.insert(0, str(BENCH))
    try:
        spec = importlib.util.spec_from_file_location("bench_paired", BENCH / "paired.py")
        paired = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(paired)
    finally:
        sys.path.remove(str(BENCH))
    return paired


def test_the_paired_summary_counts_which_quality_rule_answered():
    """Each tree's quality rule is counted over the scenes it planned, and the scenes where
    the two trees' rules differ are named; records of a tree without the field (an older
    commit, an empty plan) are not counted as either."""
    paired = _paired()
    records = [
        {"object": "mug", "seed": 0, "ref": "lifted", "this": "lifted", "same_grasp": True,
         "ref_rule": "threshold", "this_rule": "threshold"},
        {"object": "mug", "seed": 1, "ref": "lifted", "this": "dropped", "same_grasp": False,
         "ref_rule": "threshold", "this_rule": "fallback"},
        {"object": "duck", "seed": 2, "ref": "dropped", "this": "lifted", "same_grasp": False,
         "ref_rule": "fallback", "this_rule": "fallback"},
        {"object": "duck", "seed": 3, "ref": "empty", "this": "empty"},
    ]
    text = paired.summary(records)
    assert "changed outcome: +1 -1" in text
    assert ("the fallback answered: ref 1, this 2 of 3 planned scenes; the rule differs in 1 "
            "(mug s1)") in text
    older = [{k: v for k, v in r.items() if not k.endswith("_rule")} for r in records]
    assert "fallback answered" not in paired.summary(older)


def test_a_jittered_pregrasp_is_the_same_grasp_off_by_a_bounded_seeded_error():
    """``bench/paired.py --jitter``: the k-th error of a scene is the same for any grasp
    (both trees' grasps meet the same errors), within the millimetres and degrees asked, and
    the hand's frame, approach and stand-off turn together about the tool centre."""
    from types import SimpleNamespace

    import numpy as np
    from scipy.spatial.transform import Rotation

    paired = _paired()
    frame = Rotation.from_euler("xyz", [170, 10, 30], degrees=True)
    approach = frame.apply([0, 0, 1])
    grasp = SimpleNamespace(position=[0.1, 0.0, 0.05], quaternion=frame.as_quat().tolist(),
                            approach=approach.tolist(),
                            standoff=(np.array([0.1, 0.0, 0.05]) - 0.1 * approach).tolist(),
                            preshape="pincher", opening=0.06)
    moved = [paired.jittered(grasp, "random/070:3", k, 3.0, 3.0) for k in range(20)]
    assert moved[4] == paired.jittered(grasp, "random/070:3", 4, 3.0, 3.0)
    assert moved[4] != paired.jittered(grasp, "random/070:4", 4, 3.0, 3.0)
    shifts = [np.linalg.norm(np.subtract(m["position"], grasp.position)) for m in moved]
    turns = [np.degrees((Rotation.from_quat(m["quaternion"]) * frame.inv()).magnitude())
             for m in moved]
    assert 0 < min(shifts) and max(shifts) <= 0.003 + 1e-12
    assert 0 < min(turns) and max(turns) <= 3.0 + 1e-9
    assert len({round(s, 9) for s in shifts}) == 20  # each error its own
    for m in moved:
        z = Rotation.from_quat(m["quaternion"]).apply([0, 0, 1])
        np.testing.assert_allclose(z, m["approach"], atol=1e-12)
        np.testing.assert_allclose(np.subtract(m["standoff"], m["position"]),
                                   -0.1 * np.asarray(m["approach"]), atol=1e-12)
        assert (m["preshape"], m["opening"]) == ("pincher", 0.06)
    # Another grasp of the same scene meets the same k-th error.
    other = SimpleNamespace(**{**vars(grasp), "position": [0.0, 0.1, 0.02],
                               "standoff": (np.array([0.0, 0.1, 0.02]) - 0.1 * approach).tolist()})
    again = paired.jittered(other, "random/070:3", 7, 3.0, 3.0)
    np.testing.assert_allclose(np.subtract(again["position"], other.position),
                               np.subtract(moved[7]["position"], grasp.position), atol=1e-15)
    assert again["quaternion"] == moved[7]["quaternion"]


def test_the_pad_profile_summary_counts_the_flagged_and_what_ordering_them_last_changes(
        tmp_path, capsys):
    """``bench/pad_profile.py --summary``: how often the flagged executions held, and the
    first tries had the flagged ones gone last among a scene's three (here one scene's
    flagged first grasp dropped, its second held: 1 -> 2 of 2)."""
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location("bench_pad_profile",
                                                  BENCH / "pad_profile.py")
    profile = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(profile)
    rows = [{"name": "a", "seed": 0, "rank": 0, "flare": 3.5, "length": 0.004, "ok": False},
            {"name": "a", "seed": 0, "rank": 1, "flare": 0.2, "length": 0.012, "ok": True},
            {"name": "b", "seed": 0, "rank": 0, "flare": 0.0, "length": 0.02, "ok": True}]
    path = tmp_path / "rows.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    profile.summary(str(path))
    out = capsys.readouterr().out
    assert out.splitlines()[0] == "3 executions, 0.667 held"
    assert ("flare > 3.0, contact <= 4 mm: 1 flagged, 0.00 held (the rest 1.000); first tries "
            "of 2 scenes with the flagged last among three: 1 -> 2") in out


def test_an_object_under_a_shelf_is_grasped_from_a_stand_off_that_clears_it():
    """``bench/paired.py --shelf``: a tea box with a board 12.6 cm over its top (seen by the
    camera and sent as a scene box). The plan is made for the box alone (the shelf is an
    object of its own, not joined to it; the default choice of object passes over the shelf,
    furniture, for it), its first grasp comes from above with the stand-off
    brought in under the board, the hand meets the board nowhere on its way in, and with the
    board taken away the grasp lifts the box in pybullet."""
    import numpy as np

    from boxgrasp.plan import prepare
    from boxgrasp.teacher.hands import HANDS, execute
    from boxgrasp.teacher.render import TABLE_CAMERA, drop

    paired = _paired()
    name, seed = "household/lipton_tea", 1
    scene, body = drop(name, seed)
    try:
        hand = HANDS["panda"](scene.client)
        state = scene.p.saveState(physicsClientId=scene.client)
        shelf, more = paired.add_shelf(scene, body, f"{name}:{seed}")
        assert more["scene_boxes"][0]["extents"] == list(paired.SHELF["extents"])
        depth = scene.depth_image(TABLE_CAMERA)  # each image has its own noise
        plan = paired.plan_view(prepare, depth, **more)
        assert plan.scene["objects"] == 2
        # Without the object's point the default choice passes over the shelf for the box.
        default = paired.plan_view(prepare, depth, scene_boxes=more["scene_boxes"])
        assert default.scene["furniture"] == [1 - plan.scene["object"]]
        assert default.scene["object"] == plan.scene["object"]
        assert default.pregrasps[0] == plan.pregrasps[0]
        first = plan.pregrasps[0]
        assert np.allclose(first.approach, [0, 0, -1], atol=0.05)
        assert np.linalg.norm(np.subtract(first.standoff, first.position)) < 0.1 - 1e-6
        assert not paired.crosses(scene, hand, body, first)
        scene.p.removeBody(shelf, physicsClientId=scene.client)
        scene.p.restoreState(state, physicsClientId=scene.client)
        outcome = execute(hand, body, first)
    finally:
        scene.close()
    assert outcome.success, outcome.reason


def test_an_empty_plan_under_a_shelf_says_the_shelf_is_in_the_way():
    """A marker lying under a board 11.9 cm over it: from above the hand meets the board even
    with its stand-off brought in to a quarter, and from the side it would go under the table.
    The empty plan's explanation says another object's box is in the way, not only that the
    hand runs into something."""
    from boxgrasp.plan import prepare
    from boxgrasp.teacher.render import TABLE_CAMERA, drop

    paired = _paired()
    name, seed = "household/large_marker", 0
    scene, body = drop(name, seed)
    try:
        _, more = paired.add_shelf(scene, body, f"{name}:{seed}")
        plan = paired.plan_view(prepare, scene.depth_image(TABLE_CAMERA), **more)
    finally:
        scene.close()
    assert not plan.pregrasps
    assert "the collision filter removed the last" in plan.explanation
    assert "would meet another object's box" in plan.explanation
    assert "brought in to 0.025 m" in plan.explanation


def test_an_object_in_a_tray_is_planned_for_alone_and_lifted_out_of_it():
    """``bench/paired.py --tray``: a tea box in a 34 cm tray, the camera seeing both. The
    plan is made for the box alone (the tray carries it: an object of its own, its walls the
    obstacles; the default choice of object passes over the tray, furniture, for it), the
    box's support is the tray's bottom, the first grasp's way in meets no wall, and it lifts
    the box out of the tray in pybullet. The bench's crossing test finds the grasp moved onto
    a wall, and not the fingertips 1 mm into the bottom the box stands on."""
    from boxgrasp.plan import prepare
    from boxgrasp.teacher.hands import HANDS, execute
    from boxgrasp.teacher.render import TABLE_CAMERA

    paired = _paired()
    scene, body, more = paired.drop_in_tray("household/lipton_tea", 1)
    try:
        hand = HANDS["panda"](scene.client)
        state = scene.p.saveState(physicsClientId=scene.client)
        depth = scene.depth_image(TABLE_CAMERA)  # each image has its own noise
        plan = paired.plan_view(prepare, depth, **more)
        assert plan.scene["objects"] == 2
        # Without the object's point the default choice passes over the tray for the box.
        default = paired.plan_view(prepare, depth)
        assert default.scene["furniture"] == [1 - plan.scene["object"]]
        assert default.scene["object"] == plan.scene["object"]
        assert default.pregrasps[0] == plan.pregrasps[0]
        assert abs(plan.scene["support_height"] - paired.TRAY["thick"]) < 0.003
        first = plan.pregrasps[0]
        assert not paired.crosses(scene, hand, body, first)
        # The same grasp moved onto the tray's wall does cross it (the bottom, which the
        # box stands on, is no more crossed than the table).
        low, high = scene.p.getAABB(body, physicsClientId=scene.client)
        wall = (low[0] + high[0]) / 2 + paired.TRAY["inner"] / 2 - first.position[0]
        moved = first.model_copy(update={
            "position": [first.position[0] + wall, *first.position[1:]],
            "standoff": [first.standoff[0] + wall, *first.standoff[1:]]})
        assert paired.crosses(scene, hand, body, moved)
        # Lowered until the fingertips are 1 mm into the bottom, as into a table under an
        # object lying on it: not a crossing.
        p, client = scene.p, scene.client
        bottom = next(o for o in range(p.getNumBodies(physicsClientId=client))
                      if o not in (hand.body, body, scene.table) and abs(
                          p.getAABB(o, physicsClientId=client)[1][2] - paired.TRAY["thick"])
                      < 1e-6)
        hand.reset(first.position, list(first.quaternion), first.preshape, first.opening)
        p.performCollisionDetection(physicsClientId=client)
        down = min(c[8] for c in p.getClosestPoints(hand.body, bottom, 0.3,
                                                    physicsClientId=client)) + 0.001
        lowered = first.model_copy(update={
            "position": [*first.position[:2], first.position[2] - down],
            "standoff": [*first.standoff[:2], first.standoff[2] - down]})
        assert not paired.crosses(scene, hand, body, lowered)
        scene.p.restoreState(state, physicsClientId=scene.client)
        outcome = execute(hand, body, first)
    finally:
        scene.close()
    assert outcome.success, outcome.reason
