"""The scene step (boxgrasp.scene): every input — a whole camera cloud, an object's own points,
an organized cloud, a depth image — takes one road: points → support plane → objects → the
chosen one, filled behind when it is one camera's view."""

import numpy as np
import pytest

from boxgrasp import InputError, plan
from boxgrasp.box import plane_basis
from boxgrasp.plan import plan_images
from boxgrasp.scene import from_points, hidden_share
from boxgrasp.segment import _carries, _extents, fit_plane
from boxgrasp.stereo import points_from_depth
from boxgrasp.teacher.clouds import load_mesh, surface_points, view_cloud
from boxgrasp.teacher.render import Scene, StereoCamera

import shapes

CAMERA = StereoCamera(eye=(0.38, -0.3, 0.37))
RANGE = {"near": 0.3, "far": 1.5}


@pytest.fixture(scope="module")
def table_scene():
    """A duck and a block on the table, and the depth camera's image of them."""
    world = Scene(seed=2)
    duck = world.add_mesh("paper_duck", (0.0, 0.0), yaw=0.4)
    block = world.add_box("block", (0.05, 0.04, 0.06), (0.14, 0.1), yaw=0.2)
    world.settle()
    depth = world.depth_image(CAMERA)
    _, _, mask = world.render(CAMERA)
    world.close()
    c = CAMERA.calibration()
    cloud = points_from_depth(depth, c["fx"], c["fy"], c["cx"], c["cy"], depth_scale=0.001,
                              camera_to_world=CAMERA.camera_to_world(), **RANGE)
    return {"depth": depth, "cloud": cloud, "mask": mask, "duck": duck, "block": block}


def calibration():
    return {**CAMERA.calibration(), "camera_to_world": CAMERA.camera_to_world().tolist()}


def test_a_whole_camera_cloud_takes_the_road_of_the_depth_image(table_scene):
    """The camera's cloud, table and all, as a controller sends it: the table is found and
    removed, the duck planned for, the block an obstacle — the same plan as the depth image's
    (same points, one pipeline)."""
    cloud = table_scene["cloud"]
    assert len(cloud.points) > 250_000
    eye = list(CAMERA.eye)
    from_cloud = plan(cloud.points, viewpoint=eye, up=[0, 0, 1])
    from_depth = plan_images(depth=table_scene["depth"], calibration=calibration(),
                             up=[0, 0, 1], stereo=RANGE)
    scene = from_cloud.scene
    assert scene["objects"] == 2 and scene["object"] == 0
    assert scene["plane_points"] > 0.5 * len(cloud.points)
    assert scene["support_height"] == pytest.approx(0.0, abs=0.003)  # the table top
    assert scene["one_view"] and scene["filled_behind"] and scene["hidden_share"] < 0.05
    (block,) = scene["obstacles"]
    assert np.linalg.norm(np.subtract(block["center"][:2], [0.14, 0.1])) < 0.01
    truth = table_scene["mask"].ravel()[cloud.pixels] == table_scene["duck"]
    whole = [b for b in from_cloud.boxes if b.whole][0]
    duck = cloud.points[truth]
    assert np.allclose(whole.center[:2], (duck.min(axis=0) + duck.max(axis=0))[:2] / 2,
                       atol=0.01)
    assert [b.extents for b in from_cloud.boxes] == [b.extents for b in from_depth.boxes]
    assert [g.position for g in from_cloud.pregrasps] == [
        g.position for g in from_depth.pregrasps]
    assert {k: v for k, v in from_cloud.scene.items() if k not in ("hidden_share", "pixels")} \
        == {k: v for k, v in from_depth.scene.items() if k not in ("object_pixels", "pixels")}


def test_every_object_of_a_cloud_or_the_one_nearest_a_point(table_scene):
    points = table_scene["cloud"].points
    both = plan(points, viewpoint=list(CAMERA.eye), up=[0, 0, 1],
                segmentation={"object": "all"})
    assert len(both.objects) == 1 and both.objects[0].scene["object"] == 1
    block = plan(points, viewpoint=list(CAMERA.eye), up=[0, 0, 1],
                 segmentation={"object": "nearest", "object_point": [0.14, 0.1, 0.03]})
    assert block.scene["object"] == 1
    assert len(block.scene["obstacles"]) == 1  # the duck is the block's obstacle
    for g in block.pregrasps:
        assert np.linalg.norm(np.subtract(g.target[:2], [0.14, 0.1])) < 0.05
    # A point given without a choice asks for the object nearest it.
    implied = plan(points, viewpoint=list(CAMERA.eye), up=[0, 0, 1],
                   segmentation={"object_point": [0.14, 0.1, 0.03]})
    assert implied.scene["object"] == 1
    assert [g.position for g in implied.pregrasps] == [g.position for g in block.pregrasps]
    with pytest.raises(InputError) as error:
        plan(points, viewpoint=list(CAMERA.eye), up=[0, 0, 1],
             segmentation={"object": "nearest"})
    assert error.value.field == "segmentation.object_point"


def test_the_switch_keeps_the_table(table_scene):
    """``segmentation.remove_plane=false``: no support plane is looked for, and the table's
    points stay with the objects (the largest cluster is then the table itself)."""
    points = table_scene["cloud"].points
    kept = plan(points, viewpoint=list(CAMERA.eye), up=[0, 0, 1],
                segmentation={"remove_plane": False})
    assert kept.scene["plane_points"] == 0
    assert kept.points["object"] > 0.5 * len(points)  # the table, duck and block as one


def test_an_objects_own_points_give_no_support_plane():
    """Cut out of the scene, an object's points hold planes — a box's faces, a slice through
    the duck — but none carries the rest, so nothing of the object is removed."""
    box = shapes.cloud("box", n=6000)  # all six faces
    assert fit_plane(box) is None and fit_plane(box, up=[0, 0, 1]) is None
    duck = view_cloud("paper_duck", 40_000, camera_position=(0.35, -0.25, 0.35))
    assert fit_plane(duck, up=[0, 0, 1]) is None
    result = plan(duck, viewpoint=[0.35, -0.25, 0.35], up=[0, 0, 1])
    assert result.scene["plane_points"] == 0 and result.points["object"] == len(duck)
    # With the table under it, the table is the support plane.
    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(-0.3, 0.3, (20_000, 2)), rng.normal(scale=0.001, size=20_000)]
    plane = fit_plane(np.concatenate([table, duck]), up=[0, 0, 1])
    assert plane is not None and plane.normal[2] > 0.999 and abs(plane.offset) < 0.002


def test_the_batched_under_test_decides_as_the_support_test_does():
    """fit_plane turns down, all at once, the candidate planes with points under them within
    their extent (the first test of :func:`_carries`); each verdict must be the one that test
    reaches plane by plane with np.percentile, on an object's top faces, slices through it
    and a table under it."""
    rng = np.random.default_rng(4)
    duck = view_cloud("paper_duck", 20_000, camera_position=(0.35, -0.25, 0.35))
    table = np.c_[rng.uniform(-0.3, 0.3, (6000, 2)), rng.normal(scale=0.001, size=6000)]
    verdicts = []
    for cloud in (duck, np.concatenate([table, duck]), shapes.cloud("box", n=4000)):
        points = cloud[rng.integers(0, len(cloud), 2000)]
        normals = rng.normal(size=(40, 3)) * [0.1, 0.1, 1.0]
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        anchors = points[rng.integers(0, len(points), 40)]
        heights = points @ normals.T - np.einsum("ij,ij->i", normals, anchors)
        normals[0], heights[:, 0] = (0.0, 0.0, 1.0), points[:, 2] - points[:, 2].min()
        keep = (np.abs(heights) < 0.004).sum(axis=0) >= 3
        normals, heights = normals[keep], heights[:, keep]
        under = _extents(points, heights, normals, 0.004).under
        for c, normal in enumerate(normals):
            on = np.abs(heights[:, c]) < 0.004
            flat = points @ plane_basis(normal)
            low, high = np.percentile(flat[on], [2, 98], axis=0)
            inside = ((flat >= low - 0.01) & (flat <= high + 0.01)).all(axis=1)
            assert under[c] == (((heights[:, c] <= -0.004) & inside).sum() > 0.03 * on.sum())
            if under[c]:
                assert not _carries(points, heights[:, c], normal, 0.004)
        verdicts.extend(under)
    assert any(verdicts) and not all(verdicts)


def test_a_flat_objects_own_cloud_keeps_its_top_face():
    """A book lying flat, its own points seen from above: its top face is the largest plane
    and nothing stands on it, but its sides hang under it and it is no wider than a book —
    the object's top, not a table. On a table the table is the support and the book stays."""
    rng = np.random.default_rng(2)
    top = np.c_[rng.uniform(-0.075, 0.075, (20_000, 2)) * [1, 1.45],
                0.03 + rng.normal(scale=0.0005, size=20_000)]
    side = np.c_[rng.uniform(-0.075, 0.075, 300), np.full(300, -0.109),
                 rng.uniform(0, 0.03, 300)]
    end = np.c_[np.full(200, 0.075), rng.uniform(-0.109, 0.109, 200),
                rng.uniform(0, 0.03, 200)]
    book = np.concatenate([top, side, end])
    camera = [0.35, -0.3, 0.4]
    result = plan(book, viewpoint=camera, up=[0, 0, 1])
    assert result.scene["plane_was_object_top"] is True
    assert result.points["object"] == len(book)
    assert result.scene["support_height"] == pytest.approx(0.0, abs=0.002)
    table = np.c_[rng.uniform(-0.4, 0.4, (40_000, 2)), rng.normal(scale=0.0005, size=40_000)]
    on_table = plan(np.concatenate([table, book]), viewpoint=camera, up=[0, 0, 1])
    assert "plane_was_object_top" not in on_table.scene
    assert on_table.points["object"] >= 0.95 * len(book)
    # An empty table alone is still nothing to grasp.
    with pytest.raises(InputError):
        plan(np.concatenate([table, table[:500] - [0, 0, 0.05]]), viewpoint=camera,
             up=[0, 0, 1])


def test_merged_views_and_mesh_samples_are_not_filled():
    """One camera's view is filled behind; two views merged, or points all over a mesh, are
    not (too many points hide behind others as seen from the viewpoint)."""
    eye, other = np.array([0.35, -0.25, 0.35]), np.array([-0.35, 0.25, 0.35])
    one = view_cloud("paper_duck", 40_000, camera_position=eye)
    two = np.concatenate([one, view_cloud("paper_duck", 40_000, camera_position=other)])
    everywhere = surface_points(load_mesh("paper_duck"), 40_000)
    assert hidden_share(one, eye) < 0.1 < hidden_share(two, eye)
    assert hidden_share(everywhere, eye) > 0.25
    filled = plan(one, viewpoint=eye.tolist(), up=[0, 0, 1])
    assert filled.scene["one_view"] and filled.points["filled_behind"] > 0
    for cloud in (two, everywhere):
        result = plan(cloud, viewpoint=eye.tolist(), up=[0, 0, 1])
        assert not result.scene["one_view"] and not result.scene["filled_behind"]
        assert "filled_behind" not in result.points
        assert result.points["used"] == result.points["object"]
    # The request decides when it says: merged views filled on demand.
    forced = plan(two, viewpoint=eye.tolist(), up=[0, 0, 1], fill_behind=True)
    assert forced.points["filled_behind"] > 0


def test_organized_clouds_keep_their_pixel_grid(table_scene):
    """An (H, W, 3) cloud with NaN holes (what an organized PointCloud2 carries) is one view by
    construction: the same plan as the depth image it came from."""
    cloud = table_scene["cloud"]
    height, width = table_scene["depth"].shape
    grid = np.full((height * width, 3), np.nan, np.float32)
    grid[cloud.pixels] = cloud.points
    view = from_points(grid.reshape(height, width, 3))
    assert view.organized and view.shape == (height, width)
    assert view.nonfinite == height * width - len(cloud.points)
    assert np.array_equal(view.pixels, cloud.pixels)
    result = plan(grid.reshape(height, width, 3), viewpoint=list(CAMERA.eye), up=[0, 0, 1])
    depth = plan_images(depth=table_scene["depth"], calibration=calibration(), up=[0, 0, 1],
                        stereo=RANGE)
    assert result.scene["object_pixels"] == depth.scene["object_pixels"]
    assert [g.position for g in result.pregrasps] == [g.position for g in depth.pregrasps]
    with pytest.raises(InputError) as error:
        from_points(np.zeros((4, 5, 2)))
    assert error.value.field == "points" and "(H, W, 3)" in error.value.message


def test_the_cavity_flood_is_the_reconstruction_by_scipys_erosion():
    """The compiled flood against the same sweeps in numpy with scipy's 3 x 3 grey erosion
    (border cells -inf, inner cells from +inf, ``max(level, eroded)`` until nothing changes)."""
    from scipy.ndimage import grey_erosion

    from boxgrasp.scene import _flood

    rng = np.random.default_rng(0)
    for _ in range(200):
        level = rng.normal(size=(rng.integers(3, 40), rng.integers(3, 40)))
        level[rng.random(level.shape) < 0.3] = -np.inf  # cells the view did not see
        expected = np.full(level.shape, np.inf)
        expected[[0, -1], :], expected[:, [0, -1]] = -np.inf, -np.inf
        for _ in range(sum(level.shape)):
            spread = np.maximum(level, grey_erosion(expected, size=3))
            spread[[0, -1], :], spread[:, [0, -1]] = -np.inf, -np.inf
            if np.array_equal(spread, expected):
                break
            expected = spread
        np.testing.assert_array_equal(_flood(level), expected)


def test_ransac_counts_each_planes_inliers_and_the_points_on_either_side():
    """The compiled count of fit_plane's hypotheses against numpy's (sample, planes) array:
    points within the threshold, beyond it above and below, for planes through the cloud."""
    from boxgrasp.segment import _plane_counts

    rng = np.random.default_rng(5)
    points = rng.uniform(-0.1, 0.1, (1500, 3))
    points[:500, 2] = rng.normal(0, 0.002, 500)  # a level slab: many inliers for z = 0
    normals = rng.normal(size=(40, 3))
    normals[0] = [0, 0, 1]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = rng.uniform(-0.02, 0.02, 40)
    offsets[0] = 0.0
    inliers, above, below = _plane_counts(points, normals, offsets, 0.004)
    distance = points @ normals.T - offsets
    np.testing.assert_array_equal(inliers, (np.abs(distance) < 0.004).sum(axis=0))
    np.testing.assert_array_equal(above, (distance > 0.004).sum(axis=0))
    np.testing.assert_array_equal(below, (distance < -0.004).sum(axis=0))
    assert inliers[0] > 450 and inliers[0] == inliers.max()


def test_plane_extents_are_numpys_percentiles_of_the_inliers():
    # The compiled extents against np.percentile on random clouds and planes (axis-aligned
    # normals too, where plane_basis's helper axis is a tie).
    from boxgrasp.box import plane_basis
    from boxgrasp.segment import UNDER

    rng = np.random.default_rng(0)
    for trial in range(40):
        points = rng.normal(size=(int(rng.integers(1, 3000)), 3))
        normals = rng.normal(size=(8, 3))
        if trial % 3 == 0:
            normals[:, rng.integers(0, 3)] = 0
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        heights = points @ normals.T - rng.normal(size=8) * 0.3
        threshold = rng.uniform(0.01, 1)
        extents = _extents(points, heights, normals, threshold)
        for c in range(8):
            on = np.abs(heights[:, c]) < threshold
            assert np.allclose(extents.flat[c], points @ plane_basis(normals[c]), rtol=0,
                               atol=1e-15)
            if not on.any():
                assert np.isnan(extents.low[c]).all()
                continue
            low, high = np.percentile(extents.flat[c][on], [2, 98], axis=0)
            assert (extents.low[c] == low).all() and (extents.high[c] == high).all()
            inside = ((extents.flat[c] >= low - 0.01) & (extents.flat[c] <= high + 0.01)).all(1)
            assert (extents.inside[c] == inside).all()
            assert extents.under[c] == (((heights[:, c] <= -threshold) & inside).sum()
                                        > UNDER * on.sum())


def test_order_pairs_are_numpys_partition():
    # The compiled pair of order statistics (a heap of the values past the nearer end) against
    # np.partition, at numpy's 2 % and 98 % positions and at every position of short arrays,
    # on values with many ties and on sorted ones (every value enters the heap).
    from boxgrasp.segment import _order_pair

    rng = np.random.default_rng(2)
    arrays = [rng.normal(size=int(rng.integers(1, 3000))) for _ in range(30)]
    arrays += [rng.integers(0, 4, size=int(rng.integers(1, 50))).astype(float)
               for _ in range(30)]
    arrays += [np.arange(500.0), np.arange(500.0)[::-1].copy(), np.zeros(7)]
    for values in arrays:
        m = len(values)
        positions = (range(m) if m <= 12 else
                     {min(int(np.floor((m - 1) * q)), m - 1) for q in (0.02, 0.98)})
        for previous in positions:
            following = min(previous + 1, m - 1)
            ordered = np.partition(values, previous)
            expected = (ordered[previous], ordered[previous] if following == previous
                        else ordered[following:].min())
            for top in (False, True):
                assert _order_pair(values, m, previous, top) == expected, (m, previous, top)


def test_components_are_scipys_connected_components():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from boxgrasp.segment import _components

    rng = np.random.default_rng(1)
    for _ in range(200):
        count = int(rng.integers(1, 200))
        links = int(rng.integers(0, 2 * count))
        a, b = rng.integers(0, count, links), rng.integers(0, count, links)
        graph = coo_matrix((np.ones(links), (a, b)), shape=(count, count))
        expected = connected_components(graph, directed=False)[1]
        assert (_components(count, a, b) == expected).all()
