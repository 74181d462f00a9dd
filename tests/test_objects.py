"""The objects of the teacher and the simulated-hand client: the household corpus at its true
size, its split by object, and every object loading and settling on the table."""

import numpy as np
import pytest

from boxgrasp.teacher.objects import (
    CATEGORIES,
    SPLITS,
    category,
    families,
    household,
    household_splits,
    is_validation,
    resolve,
    urdf_path,
    written_splits,
)
from boxgrasp.teacher.render import drop


def test_the_household_split_is_written_down_and_keeps_families_whole():
    split = written_splits()
    assert split == household_splits()  # the committed file is what the seed gives
    names = household()
    assert len(names) == 86 and sorted(sum(split.values(), [])) == names
    assert len(split["confirmation"]) >= 25 and len(split["validation"]) >= 15
    side = {name: s for s, members in split.items() for name in members}
    for family in families(names):
        assert len({side[name] for name in family}) == 1, family  # no mesh on two sides
    for kind in ("cup", "bowl", "plate", "tool", "bottle"):
        for s in SPLITS:
            assert any(category(n) == kind for n in split[s]), (kind, s)
    assert set(CATEGORIES) >= {category(n) for n in names}
    # Held out of training: the household validation and confirmation objects.
    assert all(is_validation(n) for n in split["validation"] + split["confirmation"])
    assert not any(is_validation(n) for n in split["training"])


def test_objects_by_name_group_and_folder(tmp_path):
    split = written_splits()
    assert resolve("household-confirmation") == split["confirmation"]
    assert resolve("household/mug,duck,household/mug") == ["household/mug", "duck"]
    folder = tmp_path / "mine"
    (folder / "a").mkdir(parents=True)
    (folder / "a" / "x.urdf").write_text("<robot/>")
    assert resolve(str(folder)) == [str(folder / "a" / "x.urdf")]
    assert urdf_path("household/mug").name == "model.urdf" and urdf_path("block") is None


@pytest.mark.parametrize("half", [0, 1])
def test_every_household_object_loads_and_settles_at_its_true_size(half):
    """Dropped at a seeded pose, each comes to rest on the table at its file's size."""
    import trimesh

    for name in household()[half::2]:
        scene, body = drop(name, seed=0)
        try:
            p, client = scene.p, scene.client
            speed = np.linalg.norm(p.getBaseVelocity(body, physicsClientId=client)[0])
            position, orientation = p.getBasePositionAndOrientation(body,
                                                                    physicsClientId=client)
            turn = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
            scale = p.getCollisionShapeData(body, -1, physicsClientId=client)[0][3]
            touching = p.getContactPoints(body, scene.table, physicsClientId=client)
        finally:
            scene.close()
        mesh = trimesh.load(urdf_path(name).parent / "collision.obj", force="mesh",
                            process=False)
        lowest = (np.asarray(mesh.vertices) @ turn.T + position)[:, 2].min()
        assert speed < 0.02, (name, speed)
        assert touching and -0.004 < lowest < 0.003, (name, lowest)  # on the table top
        assert np.allclose(scale, 1.0), (name, scale)  # at the size its file gives
