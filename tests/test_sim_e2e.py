"""End to end: the simulated-hand client against the real service process (uvicorn + zenoh on
loopback): a depth image out of a pybullet camera, over the network, a pre-grasp back, the
Panda hand closes, lifts 15 cm, holds and shakes. Thresholds (CASES) are one trial under a
full score, up to 3 tries each (the validation run in bench/results/sim_eval.txt lifts 97 % of
its objects); they fail when planning breaks: the same client executing random poses
instead of plans lifts at most 2 of 6."""

import tempfile
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_service_live import launch, stop

from boxgrasp.teacher.hands import PandaHand, execute
from clients.sim import Planner, build, contact_sheet, trial


@pytest.fixture(scope="module")
def service():
    running = launch(workers=2, queue_depth=4)
    yield running
    stop(running["process"])


#: (transport, input, objects, seeds, least lifted): a primitive, a composition, a cup and a
#: plate wider than the hand (grasped by the rim) and a held-out random_urdfs object, at their
#: true size, over HTTP; the primitives over zenoh and from stereo.
CASES = {
    "http-depth": ("http", "depth", ("block", "mug_like", "household/orange_cup",
                                     "household/square_plate_1", "random/010"), 2, 9),
    "zenoh-depth": ("zenoh", "depth", ("block", "cube"), 2, 4),
    "http-stereo": ("http", "stereo", ("block", "can"), 2, 3),
}


@pytest.mark.parametrize("case", list(CASES))
def test_planned_grasps_lift_the_objects(service, case):
    transport, source, objects, seeds, least = CASES[case]
    via = service["base"] if transport == "http" else f"zenoh:{service['zenoh']}"
    planner = Planner(via)
    shots: list = []
    try:
        trials = [trial(name, planner, seed=seed, pictures=shots, source=source)
                  for name in objects for seed in range(seeds)]
    finally:
        planner.close()
    assert len(shots) == len(trials) and shots[0].shape == (480, 640, 3)
    if case == "http-depth":
        sheet = Path(tempfile.mkdtemp()) / "sheet.png"
        contact_sheet(shots, [t.object for t in trials], sheet, columns=2)
        assert sheet.stat().st_size > 10_000
    lifted = sum(t.success for t in trials)
    assert lifted >= least, [(t.object, [o["code"] for o in t.outcomes], t.explanation)
                             for t in trials]


def test_an_object_the_service_cannot_see_is_a_failed_trial_not_a_crash(service, tmp_path):
    """A 2 mm card lies within the table plane's threshold: the service answers 422 (nothing
    left after segmentation), and an evaluation of many objects goes on."""
    card = tmp_path / "card.urdf"
    card.write_text(
        '<robot name="card"><link name="card"><inertial><mass value="0.01"/><inertia ixx="1e-6"'
        ' ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial><collision><geometry>'
        '<box size="0.06 0.04 0.002"/></geometry></collision><visual><geometry>'
        '<box size="0.06 0.04 0.002"/></geometry></visual></link></robot>')
    planner = Planner(service["base"])
    try:
        result = trial(str(card), planner, seed=0)
    finally:
        planner.close()
    assert not result.success and result.tries == 0 and not result.outcomes
    assert result.explanation.startswith("nothing_left: no object left after segmentation")


def test_random_poses_do_not_lift(service):
    """The control: poses drawn at random around the object (what a broken planner returns)."""
    lifted = 0
    for seed in range(6):
        scene, body = build("block", seed)
        hand = PandaHand(scene.client)
        rng = np.random.default_rng(seed)
        rotation = Rotation.random(random_state=rng)
        center = np.asarray(scene.p.getBasePositionAndOrientation(
            body, physicsClientId=scene.client)[0])
        approach = rotation.as_matrix()[:, 2]
        position = center + rng.normal(scale=0.03, size=3)
        grasp = {"position": position.tolist(), "quaternion": rotation.as_quat().tolist(),
                 "approach": approach.tolist(),
                 "standoff": (position - 0.1 * approach).tolist(), "preshape": "backup"}
        lifted += execute(hand, body, grasp).success
        scene.close()
    assert lifted <= 2, lifted


def test_the_table_counts_successes_and_first_tries():
    from clients.sim import Trial, table

    trials = [Trial("duck", "boxgrasp", True, 1, 90.0), Trial("duck", "boxgrasp", True, 3, 80.0),
              Trial("duck", "boxgrasp", False, 3, 70.0), Trial("mug", "random", True, 2, 60.0)]
    rows = {(r["object"], r["method"]): r for r in table(trials)}
    duck = rows["duck", "boxgrasp"]
    assert (duck["trials"], duck["success"], duck["first"]) == (3, 2, 1)
    assert duck["success_rate"] == pytest.approx(2 / 3)
    assert duck["first_try_rate"] == pytest.approx(1 / 3)
    assert duck["mean_tries"] == pytest.approx(7 / 3) and duck["plan_ms"] == 80.0
    assert rows["all", "random"]["first_try_rate"] == 0.0
    assert list(rows)[-1][0] == "all"  # the totals come last


def test_the_comparison_pairs_trials_by_object_and_seed():
    from clients.sim import Trial, compare

    trials = [Trial("duck", "boxgrasp", True, 1, 0, seed=0),
              Trial("duck", "boxgrasp", True, 2, 0, seed=1),
              Trial("duck", "random", False, 3, 0, seed=0),
              Trial("duck", "random", True, 1, 0, seed=1),
              Trial("mug", "random", True, 1, 0, seed=0)]  # no boxgrasp twin: left out
    (row,) = compare(trials)
    assert row["method"] == "random" and row["pairs"] == 2
    assert row["success_gain"] == pytest.approx(0.5)  # (1 - 0 + 1 - 1) / 2
    assert row["first_try_gain"] == pytest.approx(0.0)  # (1 - 0 + 0 - 1) / 2
    assert row["success_low"] <= row["success_gain"] <= row["success_high"]
    # One object: resampling objects can only give its own mean back.
    assert row["objects"] == 1
    assert row["success_low_objects"] == row["success_high_objects"] == pytest.approx(0.5)


def test_a_saved_evaluation_is_reported_again(tmp_path, capsys):
    import json
    from dataclasses import asdict

    from clients.sim import Trial, main

    trials = [Trial(name, method, ok, 1, 10.0, seed=seed)
              for name in ("duck", "mug") for seed in range(3)
              for method, ok in (("boxgrasp", True), ("random", seed == 0))]
    saved = tmp_path / "run.json"
    saved.write_text(json.dumps({"trials": [asdict(t) for t in trials]}))
    assert main(["report", str(saved), "--out", str(tmp_path / "again.json")]) == 0
    printed = capsys.readouterr().out
    assert "boxgrasp - random over 6 paired trials of 2 objects" in printed
    again = json.loads((tmp_path / "again.json").read_text())
    assert again["comparison"][0]["success_gain"] == pytest.approx(4 / 6)
    assert len(again["trials"]) == 12
    assert main(["report", str(saved), "--against", "random"]) == 0
    assert "random - boxgrasp over 6 paired trials" in capsys.readouterr().out


def test_an_unreachable_service_ends_a_parallel_evaluation_with_its_error():
    """Worker processes' errors reach the parent: ``--jobs 2`` against a port nobody listens
    on exits with the client's 503 ``unreachable`` instead of hanging the pool (the error
    must survive pickling)."""
    import pickle
    import socket
    import subprocess
    import sys

    from clients.client import PlanError

    error = pickle.loads(pickle.dumps(PlanError(503, "unreachable", "gone", "points", 1.5)))
    assert (error.status, error.code, error.message, error.field, error.retry_after) == (
        503, "unreachable", "gone", "points", 1.5)
    with socket.socket() as probe:  # a free port, closed again: nothing listens on it
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    run = subprocess.run(
        [sys.executable, "-m", "clients.sim", "eval", "--objects", "block", "--trials", "2",
         "--tries", "1", "--methods", "boxgrasp", "--jobs", "2", "--via",
         f"http://127.0.0.1:{port}"], capture_output=True, text=True, timeout=120,
        cwd=Path(__file__).parent.parent)
    assert run.returncode != 0
    assert "503 unreachable" in run.stderr


def test_a_trial_that_hangs_is_stopped_and_listed_not_counted(tmp_path):
    """A service that takes the connection and never answers (a socket listening, nothing
    reading it): the trial's worker is stopped after ``--trial-timeout``, the trial is listed
    as unfinished in the output and the JSON, it is counted neither way, and the exit status
    is 1, long before the client's own 30 s timeout."""
    import json
    import socket
    import subprocess
    import sys
    import time

    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        port = silent.getsockname()[1]
        start = time.monotonic()
        run = subprocess.run(
            [sys.executable, "-m", "clients.sim", "eval", "--objects", "block", "--trials", "1",
             "--tries", "1", "--methods", "boxgrasp", "--trial-timeout", "4", "--via",
             f"http://127.0.0.1:{port}", "--json", str(tmp_path / "eval.json")],
            capture_output=True, text=True, timeout=120, cwd=Path(__file__).parent.parent)
        took = time.monotonic() - start
    assert run.returncode == 1, run.stderr
    assert "unfinished: block boxgrasp seed 0: timed_out" in run.stdout
    assert took < 25
    saved = json.loads((tmp_path / "eval.json").read_text())
    assert saved["trials"] == [] and saved["rows"] == []
    assert [(u["object"], u["status"]) for u in saved["unfinished"]] == [("block", "timed_out")]


def test_the_options_method_sends_its_request_options(service):
    """``--methods options --options JSON``: the defaults with those options over them, on the
    same scene. A 1° approach cone about a sideways axis leaves a block nothing, and the
    service's explanation names that filter; the defaults lift the same block."""
    planner = Planner(service["base"])
    try:
        cone = {"filters": {"approach_cone": {"enabled": True, "max_angle_deg": 1,
                                              "direction": [1, 0, 0]}}}
        narrowed = trial("block", planner, method="options", seed=0, tries=1,
                         request_options=cone)
        default = trial("block", planner, method="boxgrasp", seed=0, tries=1,
                        request_options=cone)  # only the method `options` reads them
    finally:
        planner.close()
    assert not narrowed.outcomes and "approach_cone" in narrowed.explanation
    assert default.success


@pytest.mark.parametrize("argv, message", [
    (["--methods", "options"], "--options goes with the method `options`"),
    (["--methods", "boxgrasp", "--options", "{}"], "--options goes with the method `options`"),
    (["--methods", "boxgrasp,nope"], "--methods: nope not one of"),
    (["--methods", "options", "--options", "[1]"], "a JSON object of request options"),
    (["--methods", "options", "--options", '{"hand": {}}'], "hand: set by the client"),
    (["--methods", "options", "--options", '{"filters": {"collision": {"widen": "often"}}}'],
     "filters.collision.widen: Input should be"),
])
def test_bad_eval_options_are_usage_errors_naming_the_flag(argv, message, capsys):
    from clients.sim import main

    with pytest.raises(SystemExit) as exit_:
        main(["eval", "--objects", "block", "--via", "http://127.0.0.1:1", *argv])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err
