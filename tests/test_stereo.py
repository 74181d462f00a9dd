"""Stereo pairs and depth images rendered in pybullet (TinyRenderer, DIRECT) → object points
and plans, against the renderer's exact depth and segmentation."""

import numpy as np
import pytest

from boxgrasp import InputError
from boxgrasp.box import Box
from boxgrasp.plan import plan_images
from boxgrasp.segment import choose, cluster, fit_plane, furniture, segment
from boxgrasp.stereo import disparity, matcher_parameters, points_from_disparity, trim_edges
from boxgrasp.teacher.render import Scene, StereoCamera

#: About 0.6 m from the duck, looking down at 40°.
CAMERA = StereoCamera(eye=(0.38, -0.3, 0.37))
RANGE = {"near": 0.3, "far": 1.5}
WIDE_HAND = {"max_opening": 0.15, "finger_length": 0.07}


@pytest.fixture(scope="module")
def scene():
    world = Scene(seed=1)
    duck = world.add_mesh("paper_duck", (0.0, 0.0), yaw=0.5)
    box = world.add_box("box", (0.04, 0.03, 0.05), (0.15, 0.12), yaw=0.3)
    world.settle()
    left, right, depth, mask = world.stereo(CAMERA)
    yield {"left": left, "right": right, "depth": depth, "mask": mask, "duck": duck,
           "box": box}
    world.close()


def calibration(world=True):
    out = CAMERA.calibration()
    if world:
        out["camera_to_world"] = CAMERA.camera_to_world().tolist()
    return out


def test_matcher_parameters():
    c = CAMERA.calibration()
    p = matcher_parameters(640, c["fx"], c["baseline"], **RANGE)
    assert p["numDisparities"] % 16 == 0
    assert p["minDisparity"] <= c["fx"] * c["baseline"] / 1.5
    assert p["minDisparity"] + p["numDisparities"] >= c["fx"] * c["baseline"] / 0.3
    assert p["P1"] == 8 * p["blockSize"] ** 2 and p["P2"] == 32 * p["blockSize"] ** 2
    assert matcher_parameters(640, 500, 0.1, uniquenessRatio=5)["uniquenessRatio"] == 5
    with pytest.raises(InputError, match="unknown stereo parameters"):
        matcher_parameters(640, 500, 0.1, bogus=1)
    with pytest.raises(InputError, match="odd"):
        matcher_parameters(640, 500, 0.1, block_size=4)


def test_stereo_depth_within_one_percent(scene):
    c = CAMERA.calibration()
    disp = disparity(scene["left"], scene["right"],
                     matcher_parameters(640, c["fx"], c["baseline"], **RANGE))
    depth = c["fx"] * c["baseline"] / disp
    on_duck = (scene["mask"] == scene["duck"]) & np.isfinite(depth)
    truth = scene["depth"][on_duck]
    assert 0.5 < np.median(truth) < 0.7  # the duck is about 0.6 m away
    error = np.abs(depth[on_duck] - truth) / truth
    assert np.median(error) < 0.01, np.median(error)
    assert on_duck.sum() > 0.8 * (scene["mask"] == scene["duck"]).sum()  # few holes


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_segmented_object_matches_the_render_mask(scene):
    c = CAMERA.calibration()
    disp = disparity(scene["left"], scene["right"],
                     matcher_parameters(640, c["fx"], c["baseline"], **RANGE))
    cloud = points_from_disparity(disp, c["fx"], c["fy"], c["cx"], c["cy"], c["baseline"],
                                  camera_to_world=CAMERA.camera_to_world(), **RANGE)
    threshold = np.maximum(0.004, 3 * cloud.depth_sigma(c["fx"], c["baseline"]))
    result = segment(cloud.points, up=[0, 0, 1], plane_threshold=threshold)
    assert len(result.objects) == 2  # the duck and the box; table noise is gone
    truth = scene["mask"].ravel() == scene["duck"]
    found = np.zeros(truth.size, bool)
    found[cloud.pixels[result.objects[0]]] = True
    seen = np.zeros(truth.size, bool)
    seen[cloud.pixels] = True
    assert iou(found & seen, truth & seen) >= 0.9  # where the matcher gave a depth
    assert iou(found, truth) >= 0.85  # holes included
    assert result.plane_points > 0.5 * len(cloud.points)
    assert abs(result.plane.normal @ [0, 0, 1]) > 0.99 and abs(result.plane.offset) < 0.005


def test_trim_edges_drops_the_band_along_a_depth_step():
    disp = np.full((20, 30), 10.0, np.float32)
    disp[:, 15:] = 14.0  # a nearer surface from column 15 on
    disp[0, 0] = np.nan
    trimmed = trim_edges(disp, radius=2, jump=1.0)
    assert np.isnan(trimmed[:, 13:17]).all()  # two pixels either side of the step
    assert np.isfinite(trimmed[1:, :13]).all() and np.isfinite(trimmed[:, 17:]).all()
    assert np.isnan(trimmed[0, 0])  # a hole stays a hole and marks no edge around it
    gentle = np.tile(np.linspace(10, 13, 30, dtype=np.float32), (20, 1))  # 0.1 px per pixel
    assert np.isfinite(trim_edges(gentle)).all()  # an oblique table is no edge
    assert trim_edges(disp, radius=0) is disp


def test_trimmed_edges_keep_the_object_inside_its_silhouette(scene):
    """Block matching smears the duck over the table behind it; trimming the edge band takes
    most of that off, and keeps most of the duck."""
    c = CAMERA.calibration()
    raw = disparity(scene["left"], scene["right"],
                    matcher_parameters(640, c["fx"], c["baseline"], **RANGE))
    truth = scene["mask"].ravel() == scene["duck"]
    found = {}
    for name, disp in (("raw", raw), ("trimmed", trim_edges(raw))):
        cloud = points_from_disparity(disp, c["fx"], c["fy"], c["cx"], c["cy"], c["baseline"],
                                      camera_to_world=CAMERA.camera_to_world(), **RANGE)
        threshold = np.maximum(0.004, 3 * cloud.depth_sigma(c["fx"], c["baseline"]))
        result = segment(cloud.points, up=[0, 0, 1], plane_threshold=threshold)
        found[name] = np.zeros(truth.size, bool)
        found[name][cloud.pixels[result.objects[0]]] = True
    outside = {name: int((f & ~truth).sum()) for name, f in found.items()}
    assert outside["trimmed"] < 0.5 * outside["raw"], outside
    assert (found["trimmed"] & truth).sum() >= 0.7 * truth.sum()


def test_stereo_to_plan_for_the_duck(scene):
    result = plan_images(left=scene["left"], right=scene["right"], calibration=calibration(),
                         up=[0, 0, 1], task="show", stereo=RANGE,
                         segmentation={"object": "all"})
    assert result.scene["objects"] == 2 and result.scene["object"] == 0
    # Every hypothesis is kept or rejected with a reason, and the Panda hand gets pre-grasps
    # on the duck (its view filled behind the surface before the decomposition).
    assert result.stages[0].kept == 24
    assert len(result.rejected) + result.stages[-1].kept == 24 * len(result.boxes)
    assert result.pregrasps, result.explanation
    assert result.points["filled_behind"] > 0
    block = result.objects[0]
    assert block.scene["object"] == 1
    assert len(block.rejected) + block.stages[-1].kept == 24 * len(block.boxes)
    for plan in (result, block):
        for grasp in plan.pregrasps:
            assert grasp.position[2] > 0  # above the table
    assert {"stereo", "scene", "decompose", "filters"} <= set(result.timings)


def test_depth_image_path(scene):
    rng = np.random.default_rng(0)
    noisy = scene["depth"] + rng.normal(scale=0.001, size=scene["depth"].shape)
    millimetres = np.round(noisy * 1000).astype(np.uint16)  # a 16-bit depth PNG's content
    result = plan_images(depth=millimetres, calibration=calibration(), up=[0, 0, 1],
                         task="show", stereo=RANGE, segmentation={"object": "all"})
    assert result.scene["objects"] == 2 and len(result.objects) == 1
    assert result.objects[0].scene["object"] == 1
    # Every hypothesis is kept or rejected with a reason; the block gets pre-grasps (the
    # duck, from noisy millimetre depth, not always: see the notes).
    for plan in (result, result.objects[0]):
        assert len(plan.rejected) + plan.stages[-1].kept == 24 * len(plan.boxes)
    assert result.pregrasps or result.explanation
    assert result.objects[0].pregrasps, result.objects[0].explanation


def test_unrectified_calibration_is_rectified_with_opencv(scene):
    c = CAMERA.calibration()
    K = [[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]]
    full = {"K1": K, "K2": K, "D1": [0] * 5, "D2": [0] * 5, "R": np.eye(3).tolist(),
            "T": [-c["baseline"], 0, 0], "camera_to_world": CAMERA.camera_to_world().tolist()}
    result = plan_images(left=scene["left"], right=scene["right"], calibration=full,
                         up=[0, 0, 1], hand=WIDE_HAND, stereo=RANGE)
    assert result.scene["objects"] == 2
    assert result.points["used"] > 0.8 * result.scene["object_pixels"]


def test_nearest_object_by_point(scene):
    result = plan_images(depth=scene["depth"], calibration=calibration(), up=[0, 0, 1],
                         stereo=RANGE, hand=WIDE_HAND,
                         segmentation={"object": "nearest", "object_point": [0.15, 0.12, 0.0]})
    assert result.scene["object"] == 1  # the box, not the (larger) duck


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"left": np.zeros((480, 640), np.uint8), "right": np.zeros((240, 320), np.uint8)},
         "right"),
        ({"left": np.zeros((240, 320), np.uint8), "right": np.zeros((240, 320), np.uint8)},
         "left"),
        ({"depth": np.zeros((480, 640, 3, 2))}, "depth"),
        ({}, "left"),
    ],
)
def test_bad_images(kwargs, field):
    with pytest.raises(InputError) as error:
        plan_images(calibration=CAMERA.calibration(), **kwargs)
    assert error.value.field == field


def test_calibration_errors():
    left = np.zeros((480, 640), np.uint8)
    with pytest.raises(InputError) as error:
        plan_images(left=left, right=left, calibration={"fx": 500, "fy": 500, "cx": 320,
                                                        "cy": 240})
    assert error.value.field == "calibration.baseline"
    with pytest.raises(InputError) as error:
        plan_images(left=left, right=left, calibration={"fx": -1})
    assert error.value.field == "calibration.fx"


def test_an_empty_table_leaves_nothing():
    world = Scene(seed=3)
    world.settle(10)
    _, depth, _ = world.render(CAMERA)
    world.close()
    with pytest.raises(InputError) as error:
        plan_images(depth=depth, calibration=calibration(), up=[0, 0, 1], stereo=RANGE)
    assert error.value.code == "nothing_left" and "plane points" in error.value.message


def test_plane_and_clusters_on_synthetic_points():
    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(-0.5, 0.5, (20000, 2)), rng.normal(scale=0.001, size=20000)]
    blobs = [rng.normal(scale=0.01, size=(500, 3)) + [x, 0, 0.05] for x in (-0.2, 0.0, 0.25)]
    points = np.concatenate([table, *blobs])
    plane = fit_plane(points, up=[0, 0, 1])
    assert plane.normal @ [0, 0, 1] > 0.999 and abs(plane.offset) < 0.001
    labels = cluster(np.concatenate(blobs), tolerance=0.02)
    assert len(np.unique(labels)) == 3
    result = segment(points, up=[0, 0, 1], min_cluster=100)
    assert [len(o) for o in result.objects] == [500, 500, 500]


def test_a_handle_seen_apart_from_its_body_is_the_bodys():
    """A pitcher's handle that the camera sees apart from the body (the joint hidden, a gap
    over the clustering tolerance) floats above the table: it is the body's part, not an
    object of its own; a box standing on the table 2 cm from the body stays apart."""
    rng = np.random.default_rng(1)
    table = np.c_[rng.uniform(-0.4, 0.4, (30000, 2)), rng.normal(scale=0.001, size=30000)]
    angle = rng.uniform(0, 2 * np.pi, 6000)
    body = np.c_[0.06 * np.cos(angle), 0.06 * np.sin(angle), rng.uniform(0.005, 0.24, 6000)]
    handle = np.c_[rng.uniform(0.075, 0.085, 800), rng.normal(scale=0.003, size=800),
                   rng.uniform(0.10, 0.20, 800)]  # 1.5 cm from the body, 10 cm up
    box = np.c_[rng.uniform(-0.03, 0.03, (1500, 2)) + [-0.11, 0], rng.uniform(0.005, 0.05,
                                                                               1500)]
    result = segment(np.concatenate([table, body, handle, box]), up=[0, 0, 1], min_cluster=100)
    assert sorted(len(o) for o in result.objects) == [1500, 6800]
    without = segment(np.concatenate([table, body, box]), up=[0, 0, 1], min_cluster=100)
    assert sorted(len(o) for o in without.objects) == [1500, 6000]


def test_a_shelf_over_an_object_is_not_part_of_it():
    """A shelf board 10 cm over a box covers the box's whole footprint; it floats, far above
    the box in every cell they share: two objects, not one 40 cm box. A head 1.5 cm over its
    body (its neck hidden, a gap over the clustering tolerance) is still the body's."""
    rng = np.random.default_rng(2)
    table = np.c_[rng.uniform(-0.4, 0.4, (30000, 2)), rng.normal(scale=0.001, size=30000)]
    box = np.c_[rng.uniform(-0.03, 0.03, (3000, 2)), rng.uniform(0.005, 0.08, 3000)]
    shelf = np.c_[rng.uniform(-0.2, 0.2, 8000), rng.uniform(-0.15, 0.15, 8000),
                  rng.uniform(0.18, 0.20, 8000)]
    points = np.concatenate([table, box, shelf])
    result = segment(points, up=[0, 0, 1], min_cluster=100)
    assert sorted(len(o) for o in result.objects) == [3000, 8000]
    # Sent as a scene box (the robot knows its furniture), the shelf is furniture: the
    # default choice, `largest`, passes over it for the box. Unsent, it is an object as any.
    board = int(np.argmax([len(o) for o in result.objects]))
    known = [Box(np.array([0, 0, 0.19]), np.eye(3), np.array([0.4, 0.3, 0.02]))]
    passed = furniture(result, points, known)
    assert passed == [board] and furniture(result, points) == []
    assert [len(result.objects[i]) for i in choose(result, points, passed=passed)] == [3000]
    assert [len(result.objects[i]) for i in choose(result, points)] == [8000]
    head = np.c_[rng.uniform(-0.02, 0.02, (600, 2)), rng.uniform(0.095, 0.12, 600)]
    result = segment(np.concatenate([table, box, head]), up=[0, 0, 1], min_cluster=100)
    assert [len(o) for o in result.objects] == [3600]


def test_an_object_in_a_tray_is_an_object_of_its_own_standing_on_the_trays_bottom():
    """A box standing in a tray (a 30 cm bottom 1 cm over the table, 6 cm walls): the
    clustering joins them (the box rests on the bottom); the bottom carries it, so the box is
    an object of its own, its support the bottom's height, the tray the object that carries
    it, and the tray's obstacle boxes for it are columns of its walls, none holding the box.
    A tool lying across most of the bottom is split off as well. A book lying on the table
    (its top face is as wide, but nothing stands on it) is not split."""
    from boxgrasp.scene import column_boxes

    rng = np.random.default_rng(3)
    table = np.c_[rng.uniform(-0.4, 0.4, (30000, 2)), rng.normal(scale=0.001, size=30000)]
    bottom = np.c_[rng.uniform(-0.15, 0.15, (12000, 2)), rng.normal(0.01, 0.001, 12000)]
    angle = rng.uniform(0, 2 * np.pi, 6000)
    ring = np.c_[0.15 * np.sign(np.cos(angle)) * np.minimum(1, np.abs(np.cos(angle)) * 2),
                 0.15 * np.sign(np.sin(angle)) * np.minimum(1, np.abs(np.sin(angle)) * 2),
                 rng.uniform(0.01, 0.07, 6000)]
    box = np.c_[rng.uniform(-0.03, 0.03, 2000), rng.uniform(-0.02, 0.02, 2000),
                rng.uniform(0.012, 0.09, 2000)]
    result = segment(np.concatenate([table, bottom, ring, box]), up=[0, 0, 1],
                     min_cluster=100)
    assert len(result.objects) == 2
    inner = next(i for i, o in enumerate(result.objects) if len(o) < 3000)
    assert len(result.objects[inner]) >= 1900  # the box, less what lies on the bottom's layer
    assert abs(result.support_of(inner) - 0.01) < 0.002
    carrier = result.carrier_of(inner)
    assert carrier == 1 - inner and result.carrier_of(carrier) is None
    points = np.concatenate([table, bottom, ring, box])
    # The tray is furniture: the default choice, `largest`, passes over it for the box.
    assert furniture(result, points) == [carrier] and choose(result, points) == [inner]
    assert choose(result, points, "all") == [0, 1]
    walls = column_boxes(points[result.objects[carrier]], result.plane,
                         result.support_of(inner), 0.004)
    assert len(walls) > 20
    for wall in walls:  # none holds the box's centre
        local = (np.array([0.0, 0.0, 0.05]) - wall.center) @ np.array(wall.rotation)
        assert (np.abs(local) > np.array(wall.extents) / 2).any()
    # A tool lying turned in the tray, 23 cm across of its 30 cm bottom, is an object too.
    along = rng.uniform(-0.115, 0.115, 3000)
    tool = np.c_[along * 0.8 + rng.uniform(-0.01, 0.01, 3000),
                 along * 0.6 + rng.uniform(-0.01, 0.01, 3000), rng.uniform(0.012, 0.04, 3000)]
    long = np.concatenate([table, bottom, ring, tool])
    carried = segment(long, up=[0, 0, 1], min_cluster=100)
    assert len(carried.objects) == 2 and choose(carried, long) == [
        next(i for i, o in enumerate(carried.objects) if len(o) < 3000)]
    book = np.c_[rng.uniform(-0.1, 0.1, (8000, 2)) * [1, 0.75], rng.normal(0.03, 0.001, 8000)]
    sides = np.c_[rng.uniform(-0.1, 0.1, 1500), np.full(1500, -0.075),
                  rng.uniform(0.0, 0.03, 1500)]
    alone = segment(np.concatenate([table, book, sides]), up=[0, 0, 1], min_cluster=100)
    assert len(alone.objects) == 1 and alone.support_of(0) is None


def test_a_plain_checkered_floor_leaves_no_streaks():
    """pybullet's plain checkered floor, no texture added (a real table is that plain): the
    matcher carries the duck's disparity along its rows over the floor. Without the texture
    check those streaks joined the duck into one 51 cm object; with it the object is the duck
    the depth camera sees."""
    import os

    import pybullet_data

    angle = np.radians(52)  # 0.6 m away, 52° down
    camera = StereoCamera(eye=(0.6 * np.cos(angle) * np.cos(-0.6),
                               0.6 * np.cos(angle) * np.sin(-0.6), 0.6 * np.sin(angle)),
                          target=(0.0, 0.0, 0.03))
    world = Scene(seed=0)
    world.p.removeBody(world.table, physicsClientId=world.client)
    world.p.loadURDF(os.path.join(pybullet_data.getDataPath(), "plane.urdf"),
                     physicsClientId=world.client)
    world.add_mesh("paper_duck", (0.0, 0.0), yaw=0.5)
    world.settle()
    left, right, depth, _ = world.stereo(camera)
    world.close()
    calib = {**camera.calibration(), "camera_to_world": camera.camera_to_world().tolist()}
    options = {"up": [0, 0, 1], "stereo": RANGE, "hand": WIDE_HAND}
    truth = [b for b in plan_images(depth=depth, calibration=calib, **options).boxes
             if b.whole][0]
    streaky = plan_images(left=left, right=right, calibration=calib,
                          **{**options, "stereo": {**RANGE, "min_texture": 0}})
    assert max(max(b.extents) for b in streaky.boxes) > 0.3  # the streaks, unchecked
    result = plan_images(left=left, right=right, calibration=calib, **options)
    (whole,) = [b for b in result.boxes if b.whole]
    assert np.allclose(whole.extents, truth.extents, atol=0.015)
    assert np.allclose(whole.center, truth.center, atol=0.01)
    assert result.scene["objects"] == 1
