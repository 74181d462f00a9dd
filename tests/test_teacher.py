"""The teacher's pieces: GraspIt!-style quality from contacts, and the floating Panda hand
executing pre-grasps planned from a rendered depth image (real pybullet physics)."""

import os

import numpy as np
import pytest

from boxgrasp.plan import plan_images
from boxgrasp.teacher.hands import PandaHand, execute
from boxgrasp.teacher.quality import contact_wrenches, grasp_quality
from boxgrasp.teacher.render import Scene, StereoCamera

PATCH = [[0.02, 0.01, 0.01], [0.02, -0.01, -0.01], [-0.02, 0.01, -0.01], [-0.02, -0.01, 0.01]]
INWARD = [[-1, 0, 0], [-1, 0, 0], [1, 0, 0], [1, 0, 0]]


def test_force_closure_of_two_finger_patches():
    quality = grasp_quality(PATCH, INWARD, [0, 0, 0], 0.035)
    assert quality.force_closure and quality.eps > 0.05 and quality.vol > 0
    assert not grasp_quality(PATCH[:1], INWARD[:1], [0, 0, 0], 0.035).force_closure
    frictionless = grasp_quality(PATCH, INWARD, [0, 0, 0], 0.035, friction=0.0)
    assert frictionless.eps < quality.eps
    # More friction, a larger wrench space.
    assert grasp_quality(PATCH, INWARD, [0, 0, 0], 0.035, friction=0.8).vol > quality.vol


def test_wrenches_are_cone_edges_with_scaled_torques():
    wrenches = contact_wrenches(np.array([[0.0, 0, 0.01]]), np.array([[0.0, 0, -1]]),
                                np.zeros(3), 0.02, friction=0.5, edges=8)
    assert wrenches.shape == (8, 6)
    assert np.allclose(wrenches[:, 2], -1)  # unit normal component
    assert np.allclose(np.linalg.norm(wrenches[:, :2], axis=1), 0.5)  # on the cone
    assert np.allclose(wrenches[:, 3:], np.cross([0, 0, 0.01], wrenches[:, :3]) / 0.02)


@pytest.fixture(scope="module")
def block_scene():
    world = Scene(seed=2)
    block = world.add_box("block", (0.05, 0.04, 0.06), (0.0, 0.0), yaw=0.4)
    world.p.changeDynamics(block, -1, lateralFriction=1.0, physicsClientId=world.client)
    world.settle()
    camera = StereoCamera(eye=(0.38, -0.3, 0.37))
    _, depth, _ = world.render(camera)
    calibration = {**camera.calibration(), "camera_to_world": camera.camera_to_world().tolist()}
    plan = plan_images(depth=depth, calibration=calibration, up=[0, 0, 1],
                       stereo={"near": 0.3, "far": 1.5})
    hand = PandaHand(world.client)
    state = world.p.saveState(physicsClientId=world.client)
    yield world, block, plan, hand, state
    world.close()


def test_planned_grasps_lift_the_block(block_scene):
    world, block, plan, hand, state = block_scene
    assert plan.pregrasps
    outcomes = []
    for grasp in plan.pregrasps[:3]:
        world.p.restoreState(state, physicsClientId=world.client)
        outcomes.append(execute(hand, block, grasp))
    assert all(o.success and o.code == "lifted" for o in outcomes), outcomes
    assert all(0.14 < o.lifted < 0.17 for o in outcomes)
    assert all(0.03 < o.width < 0.06 for o in outcomes)  # closed on the block


def test_an_execution_from_a_restored_state_ends_the_same_whatever_ran_before():
    """From one restored state one pre-grasp ends the same way, bit for bit, whether other
    grasps were executed before it or not: the contact solver's memory (which the saved state
    does not hold) is dropped first. Without that, the duck resting where it was saved is
    kicked in the first step after a restore that follows other executions, and comes to rest
    elsewhere. A paired trial or a teacher label must not depend on the order its grasps ran
    in."""
    from boxgrasp.plan import prepare
    from boxgrasp.teacher.hands import HANDS
    from boxgrasp.teacher.render import TABLE_CAMERA, TABLE_RANGE, drop

    world, duck = drop("duck", 3, 0)
    try:
        hand = HANDS["panda"](world.client)
        depth = world.depth_image(TABLE_CAMERA)
        state = world.p.saveState(physicsClientId=world.client)
        grasps = prepare(depth=depth, calibration=TABLE_CAMERA.world_calibration(),
                         up=[0, 0, 1], stereo=TABLE_RANGE, max_results=3)[0].select().pregrasps

        def run(grasp):
            world.p.restoreState(state, physicsClientId=world.client)
            outcome = execute(hand, duck, grasp)
            pose = world.p.getBasePositionAndOrientation(duck, physicsClientId=world.client)
            return outcome.code, outcome.lifted, outcome.quality.eps, pose

        first = run(grasps[0])
        for grasp in grasps[1:3]:
            run(grasp)
        assert run(grasps[0]) == first
    finally:
        world.close()


def test_a_grasp_beside_the_object_closes_on_nothing(block_scene):
    world, block, plan, hand, state = block_scene
    world.p.restoreState(state, physicsClientId=world.client)
    grasp = plan.pregrasps[0].model_dump()
    shift = np.array([0.2, 0.2, 0.0])
    for key in ("position", "standoff", "target"):
        grasp[key] = (np.asarray(grasp[key]) + shift).tolist()
    outcome = execute(hand, block, grasp)
    assert not outcome.success and outcome.code == "no_contact"
    assert outcome.width < 0.005


def test_a_start_in_collision_is_rejected(block_scene):
    world, block, plan, hand, state = block_scene
    world.p.restoreState(state, physicsClientId=world.client)
    grasp = plan.pregrasps[0].model_dump()
    grasp["standoff"] = (np.asarray(grasp["position"]) - [0, 0, 0.08]).tolist()  # in the table
    outcome = execute(hand, block, grasp)
    assert outcome.code == "start_in_collision" and not outcome.success


def test_pad_contacts_make_a_parallel_grasp_force_closure(block_scene):
    world, block, plan, hand, state = block_scene
    world.p.restoreState(state, physicsClientId=world.client)
    outcome = execute(hand, block, plan.pregrasps[0], lift=0.0, hold_s=0.0, shake_s=0.0)
    points, _ = hand.contacts(block)
    patch, normals = hand.pad_contacts(block)
    assert len(patch) > len(points) >= 2  # pybullet's one point a finger, and the pads
    assert np.allclose(np.linalg.norm(normals, axis=1), 1)
    assert outcome.quality.force_closure and outcome.quality.eps > 0.05


def test_the_three_finger_hand_wraps_or_pinches(block_scene):
    from boxgrasp.teacher.hands import ThreeFingerHand

    world, block, _, panda, state = block_scene
    world.p.restoreState(state, physicsClientId=world.client)
    panda.reset([1.0, 1.0, 1.0], [0, 0, 0, 1])  # its anchor too: out of the way
    hand = ThreeFingerHand(world.client)
    state = world.p.saveState(physicsClientId=world.client)
    # The pre-shapes differ in the fingers: power opens them straight and wide, precision
    # turns the tips in.
    power, precision = hand.shape("backup"), hand.shape("pincher")
    assert power[0] < 0 and power[1] == 0 and precision[1] > 0.3
    camera = StereoCamera(eye=(0.38, -0.3, 0.37))
    calibration = {**camera.calibration(), "camera_to_world": camera.camera_to_world().tolist()}
    _, depth, _ = world.render(camera)
    lifted = {}
    for preshape in ("backup", "pincher"):
        plan = plan_images(depth=depth, calibration=calibration, up=[0, 0, 1],
                           stereo={"near": 0.3, "far": 1.5}, preshape=preshape,
                           hand=ThreeFingerHand.PLANNER)
        outcomes = []
        for grasp in plan.pregrasps[:3]:
            world.p.restoreState(state, physicsClientId=world.client)
            outcomes.append(execute(hand, block, grasp))
        lifted[preshape] = sum(o.success for o in outcomes)
        # Closing on the block leaves the fingers apart by about its size, not shut.
        assert any(0.03 < o.width < 0.12 for o in outcomes if o.success) or not lifted[preshape]
    assert lifted["backup"] >= 2 and lifted["backup"] + lifted["pincher"] >= 3, lifted


def test_a_hand_urdf_is_written_once_for_every_process(tmp_path):
    """Every process that builds a hand loads the same file, named by its content in this
    user's folder of the temporary directory: runs of the simulated client with many worker
    processes leave one file per hand, not a folder per process."""
    import subprocess
    import sys

    env = {**os.environ, "TMPDIR": str(tmp_path)}
    code = ("from boxgrasp.teacher.hands import _urdf; "
            "print(_urdf('panda_hand')); print(_urdf('three_finger'))")
    runs = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                           text=True, check=True).stdout.split() for _ in range(3)]
    assert runs[0] == runs[1] == runs[2]
    assert all(os.path.isfile(path) for path in runs[0])
    everything = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert sorted(map(str, everything)) == sorted(runs[0])  # nothing else left behind
    assert "<robot" in open(runs[0][0]).read()
