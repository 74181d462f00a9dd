import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from boxgrasp import Box
from boxgrasp.hypotheses import generate
from boxgrasp.projection import EMPTY, face_grids, features, oriented


def step_cloud(rng, count=20000):
    """A 10 x 10 x 5 cm block whose top has a 2 cm step down for x > 0, plus its bottom."""
    x, y = rng.uniform(-0.05, 0.05, (2, count))
    top = np.where(x < 0, 0.05, 0.03)
    bottom = np.zeros(count)
    return np.concatenate([np.c_[x, y, top], np.c_[x, y, bottom]])


def test_known_step_profile(rng):
    points = step_cloud(rng)
    box = Box([0, 0, 0.025], np.eye(3), [0.1, 0.1, 0.05])
    grid = face_grids(box, points)[4]  # +z: rows along x, columns along y
    assert grid.shape == (15, 15)
    assert np.allclose(grid[:7], 0.0)
    assert np.allclose(grid[8:], 0.02 / 0.05)
    assert np.allclose(grid[7], 0.0)  # the middle row straddles the step: the nearer point wins
    bottom = face_grids(box, points)[5]
    assert np.allclose(bottom, 0.0)


def test_empty_face_is_the_documented_value():
    box = Box([0, 0, 0], np.eye(3), [0.1, 0.1, 0.1])
    assert (face_grids(box, np.zeros((0, 3))) == EMPTY).all()
    # One point halfway in: the +x face sees it at half depth in one corner cell; the other
    # 224 cells are empty.
    grids = face_grids(box, np.array([[0.0, -0.05, -0.05]]))
    assert grids[0][0, 0] == pytest.approx(0.5)
    assert (grids[0] == EMPTY).sum() == 224


def test_permuted_box_axes_permute_the_grids(rng):
    points = step_cloud(rng) @ Rotation.random(random_state=2).as_matrix().T
    rotation = Rotation.random(random_state=2).as_matrix()
    box = Box(rotation @ [0, 0, 0.025], rotation, [0.1, 0.1, 0.05])
    rolled = Box(box.center, np.roll(box.rotation, -1, axis=1), np.roll(box.extents, -1))
    a, b = face_grids(box, points), face_grids(rolled, points)
    # rolled's x, y, z are box's y, z, x: its face pair k is box's pair k + 1.
    for k in range(3):
        assert np.allclose(b[2 * k], a[2 * ((k + 1) % 3)])
        assert np.allclose(b[2 * k + 1], a[2 * ((k + 1) % 3) + 1])


def test_orientations_match_a_direct_hand_frame_grid(rng):
    # Jitter keeps points off the cell borders, where mirrored flooring may differ by one cell.
    # Fewer points than MAX_GRID_POINTS, so the grid sees every one of them.
    points = step_cloud(rng, 3000) + rng.normal(scale=1e-5, size=(6000, 3))
    box = Box([0, 0, 0.025], np.eye(3), [0.1, 0.08, 0.05])
    points = points[(np.abs(points[:, 1]) < 0.04) & (points[:, 2] > 0) & (points[:, 2] < 0.05)
                    & (np.abs(points[:, 0]) < 0.05)]
    grids = {0: face_grids(box, points)}
    h = generate([box], finger_length=0.05)
    n = 15
    for i in range(len(h)):
        x, y, z = h.rotation[i].T
        rel = points - h.target[i]
        u, v, d = rel @ y, rel @ x, rel @ z
        w = h.width[i]
        length = box.faces[h.face[i]].lengths[1 - h.orientation[i] % 2]
        r = np.clip(((u + w / 2) / w * n).astype(int), 0, n - 1)
        c = np.clip(((v + length / 2) / length * n).astype(int), 0, n - 1)
        direct = np.full((n, n), np.inf)
        np.minimum.at(direct, (r, c), d / h.depth[i])
        direct = np.where(np.isfinite(direct), np.clip(direct, 0, 1), EMPTY)
        feature = features(h, np.array([i]), grids, [box])[0]
        assert feature.shape == (228,)
        assert np.allclose(feature[:225].reshape(n, n), direct, atol=1e-9), (i, h.face_name(i))
        assert feature[225:] == pytest.approx([w, length, h.depth[i]])
        assert np.allclose(oriented(grids[0][h.face[i]], h.orientation[i]), direct)


def test_feature_rows_are_each_faces_turned_grid_and_its_box_dimensions(rng):
    # The rows built at once against each (box, face, orientation) written out one by one:
    # its grid turned by np.rot90, then the width, the face's side across the closing and the
    # box's depth along the approach; hypotheses of both pre-shapes, of some boxes only.
    boxes = [Box([0, 0, 0.025], np.eye(3), [0.1, 0.06, 0.05]),
             Box([0.2, 0, 0.02], Rotation.from_euler("z", 30, degrees=True).as_matrix(),
                 [0.04, 0.03, 0.02]),
             Box([0, 0.3, 0.01], Rotation.from_euler("xyz", [10, 20, 30], degrees=True)
                 .as_matrix(), [0.07, 0.02, 0.01])]
    h = generate(boxes, finger_length=0.05, preshape=("backup", "pincher"))
    grids = {b: face_grids(boxes[b], boxes[b].to_world(rng.uniform(-0.5, 0.5, (400, 3))
                                                       * boxes[b].extents)) for b in (0, 2)}
    which = np.flatnonzero(np.isin(h.box, [0, 2]))[::3]
    rows = features(h, which, grids, boxes)
    for row, i in zip(rows, which, strict=True):
        face = boxes[h.box[i]].faces[h.face[i]]
        length = face.lengths[1] if h.orientation[i] % 2 == 0 else face.lengths[0]
        expected = np.concatenate([oriented(grids[h.box[i]][h.face[i]], h.orientation[i]).ravel(),
                                   [h.width[i], length, face.depth]])
        np.testing.assert_array_equal(row, expected)
