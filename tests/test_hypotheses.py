import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from boxgrasp import Box
from boxgrasp.hypotheses import BACKUP_RETREAT, generate


@pytest.fixture
def boxes():
    return [
        Box([0, 0, 0.05], Rotation.from_euler("z", 30, degrees=True).as_matrix(), [0.1, 0.06, 0.1]),
        Box([0.2, 0, 0.02], np.eye(3), [0.04, 0.03, 0.04]),
        Box([0, 0.3, 0.1], Rotation.random(random_state=3).as_matrix(), [0.02, 0.07, 0.15]),
    ]


def test_count_and_layout(boxes):
    h = generate(boxes, finger_length=0.05)
    assert len(h) == 72
    assert (h.box == np.repeat([0, 1, 2], 24)).all()
    assert (h.face == np.tile(np.repeat(np.arange(6), 4), 3)).all()
    assert (h.orientation_deg == np.tile([0, 90, 180, 270], 18)).all()


def test_geometry(boxes):
    h = generate(boxes, finger_length=0.05, standoff=0.1)
    for i in range(len(h)):
        box = boxes[h.box[i]]
        face = box.faces[h.face[i]]
        assert np.allclose(h.approach[i], -face.normal)
        assert np.allclose(h.target[i], face.center)
        edge = face.edges[h.orientation[i] % 2] * (1 if h.orientation[i] < 2 else -1)
        assert np.allclose(h.closing[i], edge)
        assert h.width[i] == pytest.approx(face.lengths[h.orientation[i] % 2])
        assert h.depth[i] == pytest.approx(face.depth)
        # The fingers touch the two faces whose normals are +-closing.
        normals = [box.faces[f].normal for f in h.contact[i]]
        assert np.allclose(np.abs([n @ h.closing[i] for n in normals]), 1)
        frame = h.rotation[i]
        assert np.allclose(frame.T @ frame, np.eye(3)) and np.linalg.det(frame) > 0
        assert np.allclose(frame[:, 2], h.approach[i]) and np.allclose(frame[:, 1], h.closing[i])
        assert np.allclose(h.standoff[i], h.position[i] - 0.1 * h.approach[i])
    quats = h.quaternions(np.arange(len(h)))
    assert np.allclose(Rotation.from_quat(quats).as_matrix(), h.rotation)


def test_preshape_depths(boxes):
    pincher = generate(boxes, finger_length=0.05, preshape="pincher")
    backup = generate(boxes, finger_length=0.05, preshape="backup")
    reach_p = np.einsum("ij,ij->i", pincher.position - pincher.target, pincher.approach)
    reach_b = np.einsum("ij,ij->i", backup.position - backup.target, backup.approach)
    assert np.allclose(reach_p, np.minimum(pincher.depth / 2, 0.05))
    assert np.allclose(reach_b, np.minimum(0.05 - BACKUP_RETREAT, backup.depth))
    with pytest.raises(ValueError, match="preshape"):
        generate(boxes, finger_length=0.05, preshape="fist")


def test_a_grasp_whose_far_finger_lands_on_an_unseen_face_opens_wider():
    """Seen from +x, a box's -x face is a guess (one view underestimates depth): closing along
    x opens ``unseen`` more; closing along y (both contact faces seen edge-on) does not."""
    box = Box([0, 0, 0], np.eye(3), [0.04, 0.05, 0.06])
    h = generate([box], finger_length=0.05, max_opening=0.08, clearance=0.01,
                 viewpoint=[1.0, 0.0, 0.2], unseen=0.01)
    along_x = (np.abs(h.closing[:, 0]) > 0.99)
    along_y = (np.abs(h.closing[:, 1]) > 0.99)
    assert np.allclose(h.unseen[along_x], 0.01) and np.allclose(h.opening[along_x], 0.07)
    assert np.allclose(h.unseen[along_y], 0.0) and np.allclose(h.opening[along_y], 0.07)
    wide = generate([Box([0, 0, 0], np.eye(3), [0.075, 0.05, 0.06])], finger_length=0.05,
                    max_opening=0.08, clearance=0.01, viewpoint=[1.0, 0.0, 0.2], unseen=0.01)
    assert np.allclose(wide.opening[np.abs(wide.closing[:, 0]) > 0.99], 0.08)  # as far as it opens
    plain = generate([box], finger_length=0.05)  # no viewpoint, no clearance: as wide as the box
    assert np.allclose(plain.opening, plain.width) and not plain.unseen.any()


def test_several_preshapes_are_each_ones_hypotheses_one_after_the_other(boxes):
    from boxgrasp.hypotheses import Hypotheses, join

    options = dict(finger_length=0.05, max_opening=0.08, clearance=0.005,
                   viewpoint=[0.5, -0.3, 0.6], unseen=0.01)
    both = generate(boxes, preshape=("backup", "pincher"), **options)
    apart = join([generate(boxes, preshape=p, **options) for p in ("backup", "pincher")])
    for name in Hypotheses.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(both, name), getattr(apart, name), err_msg=name)
    assert list(both.preshape[:len(both) // 2]) == ["backup"] * (len(both) // 2)
    with pytest.raises(ValueError, match="got 'power'"):
        generate(boxes, preshape=("backup", "power"), finger_length=0.05)
