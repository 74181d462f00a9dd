import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from boxgrasp import MIN_EXTENT, Box, InputError
from boxgrasp.box import FACE_NAMES


def rotated_box(seed=0):
    rotation = Rotation.random(random_state=seed).as_matrix()
    return Box([0.1, -0.2, 0.3], rotation, [0.12, 0.05, 0.03])


def test_volume_corners_and_round_trip():
    box = rotated_box()
    assert box.volume == pytest.approx(0.12 * 0.05 * 0.03)
    corners = box.corners
    assert corners.shape == (8, 3)
    assert np.allclose(corners.mean(axis=0), box.center)
    assert np.allclose(np.abs(box.to_local(corners)), box.half_extents)
    points = np.random.default_rng(0).normal(size=(50, 3))
    assert np.allclose(box.to_world(box.to_local(points)), points)


def test_faces_are_outward_and_right_handed():
    box = rotated_box(3)
    assert [f.name for f in box.faces] == list(FACE_NAMES)
    for face in box.faces:
        assert np.allclose(np.cross(face.edges[0], face.edges[1]), face.normal)
        # The face centre sits half an extent out along the normal; its corners span the face.
        assert np.allclose(box.to_local(face.center[None])[0][face.axis],
                           face.sign * box.half_extents[face.axis])
        assert face.depth == pytest.approx(box.extents[face.axis])
        assert face.area == pytest.approx(np.prod(face.lengths))
        assert np.dot(face.center - box.center, face.normal) > 0
    assert box.face("-y").normal == pytest.approx(-box.rotation[:, 1])
    with pytest.raises(InputError, match="face must be one of"):
        box.face("up")


def test_contains_tolerance():
    box = rotated_box(1)
    inside = box.to_world(np.array([[0.0599999, 0.0, 0.0]]))
    outside = box.to_world(np.array([[0.0601, 0.0, 0.0]]))
    assert box.contains(inside).all()
    assert not box.contains(outside).any()


def test_immutable():
    box = rotated_box()
    with pytest.raises(ValueError):
        box.center[0] = 1.0
    with pytest.raises(AttributeError):
        box.center = np.zeros(3)


@pytest.mark.parametrize(
    ("center", "rotation", "extents", "message"),
    [
        ([0, 0], np.eye(3), [1, 1, 1], "box needs"),
        ([0, 0, 0], np.eye(3), [1, 0, 1], "extents must be finite and > 0"),
        ([0, 0, np.nan], np.eye(3), [1, 1, 1], "must be finite"),
        ([0, 0, 0], np.eye(3) * 2, [1, 1, 1], "orthonormal"),
        ([0, 0, 0], np.diag([1.0, 1.0, -1.0]), [1, 1, 1], "right-handed"),
    ],
)
def test_invalid_boxes_are_rejected(center, rotation, extents, message):
    with pytest.raises(InputError, match=message):
        Box(center, rotation, extents)


def test_enclosing_pads_degenerate_sides():
    flat = np.random.default_rng(0).uniform(-1, 1, (100, 3)) * [0.1, 0.05, 0.0]
    box = Box.enclosing(flat, np.eye(3))
    assert box.extents[2] == MIN_EXTENT
    assert np.isfinite(box.volume) and box.volume > 0
    assert box.contains(flat).all()
