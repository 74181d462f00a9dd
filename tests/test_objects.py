"""The objects of the teacher and the simulated-hand client: the household corpus at its true
size, its split by object, and every object loading and settling on the table."""

from pathlib import Path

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


def test_objects_by_name_group_and_folder(tmp_path, monkeypatch):
    split = written_splits()
    assert resolve("household-confirmation") == split["confirmation"]
    assert resolve("household/mug,duck,household/mug") == ["household/mug", "duck"]
    folder = tmp_path / "mine"
    (folder / "a").mkdir(parents=True)
    (folder / "a" / "x.urdf").write_text("<robot/>")
    assert resolve(str(folder)) == [str(folder / "a" / "x.urdf")]
    # A folder or a file named from the working directory is found from it, not from
    # pybullet_data (where a scene looks for relative paths).
    monkeypatch.chdir(tmp_path)
    assert resolve("mine,mine/a/x.urdf") == [str(folder / "a" / "x.urdf")]
    assert urdf_path("household/mug").name == "model.urdf" and urdf_path("block") is None
    more = resolve("random-more")  # training shapes: none held out, none of the catalogue's
    assert len(more) == 360 and not any(is_validation(n) for n in more)
    assert not set(more) & set(resolve("all")) and all(urdf_path(n).exists() for n in more)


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


def test_a_one_shape_concave_mesh_collides_by_its_convex_parts(tmp_path, monkeypatch):
    """pybullet collides a one-shape mesh as its convex hull, which closes a mug's opening: the
    catalogue mug collides by the CoACD parts shipped with the package, a ray down its middle
    meets its floor (9 mm up inside the 10 cm cup), not a filled lower half or the rim; a mesh
    not shipped is decomposed once into the cache, into what is shipped; meshes already in
    parts are used as they are."""
    import os

    import pybullet as p

    from boxgrasp.teacher import render
    from boxgrasp.teacher.clouds import data_path
    from boxgrasp.teacher.objects import urdf_path
    from boxgrasp.teacher.render import Scene, _mesh_vertices, collision_mesh, collision_urdf

    monkeypatch.setenv("BOXGRASP_CACHE", str(tmp_path))
    collision_mesh.cache_clear()
    try:
        household_urdf = str(urdf_path("household/mug"))
        assert collision_urdf(household_urdf) == household_urdf  # 62 hulls already
        scene = Scene()
        try:
            body = scene.add_mesh("mug")
            assert not (tmp_path / "collision").exists()  # shipped: nothing made
            assert len(p.getCollisionShapeData(body, -1, physicsClientId=scene.client)) > 10
            low, high = p.getAABB(body, physicsClientId=scene.client)
            # The cup is centred on its file's origin (the handle sticks out along +y): the
            # body's frame is at the middle of the mesh's bounds, its yaw 0.
            vertices = _mesh_vertices(os.path.join(data_path(), "objects/mug.obj"))
            where, _ = p.getBasePositionAndOrientation(body, physicsClientId=scene.client)
            x, y, _ = np.asarray(where) - (vertices.min(axis=0) + vertices.max(axis=0)) / 2
            hit = p.rayTest([x, y, high[2] + 0.05], [x, y, low[2] - 0.05],
                            physicsClientId=scene.client)[0]
            assert hit[0] == body
            assert hit[3][2] < low[2] + 0.02, (hit[3][2], low[2])  # its floor, not its rim
        finally:
            scene.close()
        # Not shipped (the bunny, with the shipped files set aside): made into the cache once,
        # the same bytes as the shipped file.
        bunny = os.path.join(data_path(), "bunny.obj")
        shipped = collision_mesh(bunny)
        assert shipped.startswith(str(render.SHIPPED_COLLISION))
        monkeypatch.setattr(render, "SHIPPED_COLLISION", tmp_path / "none")
        collision_mesh.cache_clear()
        made = collision_mesh(bunny)
        assert made.startswith(str(tmp_path / "collision"))
        with open(made, "rb") as a, open(shipped, "rb") as b:
            assert a.read() == b.read()
        collision_mesh.cache_clear()
        assert collision_mesh(bunny) == made  # from the cache
        assert list((tmp_path / "collision").glob("*")) == [Path(made)]
    finally:
        collision_mesh.cache_clear()


@pytest.mark.parametrize("name", ["duck", "mug", "teddy"])
def test_a_catalogue_object_in_a_scene_is_the_size_its_urdf_gives(name):
    """The teacher's and the client's ``duck``, ``mug`` and ``teddy`` are as big as
    ``loadURDF`` makes their pybullet_data URDFs (scale 1: nothing scaled to fit the hand),
    side by side in one world at the same orientation; the papers' 14 cm duck is a fixture of
    the method's tests only, in no list of objects that are grasped."""
    import os

    from boxgrasp.teacher.clouds import CATALOGUE, data_path
    from boxgrasp.teacher.objects import catalogue, groups
    from boxgrasp.teacher.render import Scene

    urdf, _, tilt = CATALOGUE[name]
    scene = Scene(seed=0)
    try:
        p = scene.p
        body = scene.add_mesh(name, (0.0, 0.0), yaw=0.0)
        loaded = p.loadURDF(os.path.join(data_path(), urdf), [1.0, 1.0, 0.5],
                            p.getQuaternionFromEuler([np.radians(tilt), 0, 0]),
                            physicsClientId=scene.client)
        sizes = [np.subtract(*p.getAABB(b, physicsClientId=scene.client)[::-1])
                 for b in (body, loaded)]
    finally:
        scene.close()
    # Within 10 %: the two files' convex parts and margins differ by a few millimetres.
    np.testing.assert_allclose(sizes[0], sizes[1], rtol=0.1)
    grasped = set(catalogue()).union(*groups().values())
    assert name in grasped and "paper_duck" not in grasped


def test_a_generated_set_is_its_seeds_and_its_objects_are_of_their_kinds_sizes(tmp_path,
                                                                                 monkeypatch):
    """The same seed makes the same files and another seed other objects; the names
    ``generated-<seed>`` gives are the set's folders, made on first use in the cache; each
    object is as big as its kind is in a household (cm), and each of its parts convex."""
    import json

    import trimesh

    from boxgrasp.teacher import generated

    monkeypatch.setenv("BOXGRASP_CACHE", str(tmp_path / "cache"))
    names = resolve("generated-3")
    assert names == generated.names(3) and len(names) == sum(generated.COUNTS.values())
    folder = urdf_path(names[0]).parent.parent  # made now
    assert sorted(p.name for p in folder.iterdir() if p.is_dir()) == sorted(
        n.split("/")[1] for n in names)
    generated.make_set(3, tmp_path / "again")
    generated.make_set(4, tmp_path / "other")
    for name in names:
        short = name.split("/")[1]
        for file in ("model.urdf", "collision.obj"):
            assert (folder / short / file).read_bytes() == (tmp_path / "again" / short /
                                                            file).read_bytes()
    listed = json.loads((folder / "objects.json").read_text())["objects"]
    other = json.loads((tmp_path / "other" / "objects.json").read_text())["objects"]
    assert [o["size"] for o in listed.values()] != [o["size"] for o in other.values()]
    # (its shortest side, its longest, cm): what such a thing measures at home.
    sizes = {"cup": ((5.4, 10.7), (7.4, 13.5)), "bowl": ((4.9, 8.1), (10.9, 18.1)),
             "plate": ((1.5, 3.6), (15.9, 27.1)), "book": ((1.1, 4.1), (12.9, 24.1)),
             "box": ((2.4, 7.1), (6.9, 20.1)), "bottle": ((2.4, 8.1), (9.9, 25.0)),
             "thin": ((0.8, 2.3), (12.9, 23.0)), "tool": ((1.5, 4.6), (11.9, 36.6)),
             "fruit": ((4.2, 9.5), (4.5, 9.9)), "holder": ((7.9, 16.0), (8.9, 22.5))}
    for objects in (listed, other):
        for short, facts in objects.items():
            measured = np.sort(facts["size"])[[0, -1]] * 100
            for value, (low, high) in zip(measured, sizes[facts["kind"]], strict=True):
                assert low <= value <= high, (short, facts)
    parts, vertices = [], []  # each `o` group of a cup's collision.obj, as a mesh
    for line in (folder / "cup_0" / "collision.obj").read_text().splitlines():
        if line.startswith("o "):
            parts.append([])
        elif line.startswith("v "):
            vertices.append([float(v) for v in line.split()[1:]])
        elif line.startswith("f "):
            parts[-1].append([int(v) - 1 for v in line.split()[1:]])
    vertices = np.array(vertices)
    meshes = [trimesh.Trimesh(vertices, np.array(faces)) for faces in parts]
    assert len(meshes) > 100 and all(m.is_watertight for m in meshes)
    # pybullet collides each group by its hull: a part is its own hull (to 6 decimals).
    assert all(abs(m.convex_hull.volume - m.volume) < 1e-3 * m.volume for m in meshes)


def test_every_generated_object_settles_in_its_resting_pose_and_a_cup_is_open(tmp_path):
    """Dropped at a seeded pose, each object of a set comes to rest on the table as it was
    made (upright stays upright); a ray down a cup's axis meets its floor, not a lid: the
    convex parts keep the cup open, as a camera sees it."""
    import trimesh

    from boxgrasp.teacher import generated

    listed = generated.make_set(5, tmp_path)
    for short, facts in listed.items():
        scene, body = drop(str(tmp_path / short / "model.urdf"), seed=1)
        try:
            p, client = scene.p, scene.client
            speed = np.linalg.norm(p.getBaseVelocity(body, physicsClientId=client)[0])
            position, orientation = p.getBasePositionAndOrientation(body,
                                                                    physicsClientId=client)
            tilt = np.degrees(np.arccos(np.clip(np.array(p.getMatrixFromQuaternion(
                orientation))[8], -1, 1)))
            touching = p.getContactPoints(body, scene.table, physicsClientId=client)
            low, high = p.getAABB(body, physicsClientId=client)
            if facts["maker"] == "cup":
                middle = np.add(low, high) / 2
                hit = p.rayTest([middle[0], middle[1], high[2] + 0.05],
                                [middle[0], middle[1], low[2] - 0.05],
                                physicsClientId=client)[0]
                assert hit[0] == body and hit[3][2] < low[2] + 0.012, hit  # the floor
        finally:
            scene.close()
        assert speed < 0.02 and touching, (short, speed)
        assert tilt < 5, (short, tilt)
        mesh = trimesh.load(tmp_path / short / "collision.obj", force="mesh", process=False)
        turn = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        lowest = (np.asarray(mesh.vertices) @ turn.T + position)[:, 2].min()
        assert -0.004 < lowest < 0.003, (short, lowest)  # on the table top


def test_an_imported_mesh_is_written_as_convex_parts_that_keep_a_cup_open(tmp_path):
    """A one-shape cup (an imported object's visual mesh, as
    :mod:`boxgrasp.teacher.imported` reads it) becomes the corpus's files: convex parts, one
    ``o`` group each, mass 0.1 kg, at its size; dropped on the table it stands upright, and a
    ray down its middle meets its floor, not a lid across its rim."""
    import trimesh

    from boxgrasp.teacher.generated import write_object
    from boxgrasp.teacher.imported import convex_parts

    outer, wall, height, floor = 0.04, 0.004, 0.09, 0.008
    profile = [[0, 0], [outer, 0], [outer, height], [outer - wall, height],
               [outer - wall, floor], [0, floor]]
    cup = trimesh.creation.revolve(profile, sections=32)
    assert cup.is_watertight and not cup.is_convex
    parts = convex_parts(cup.vertices, cup.faces)
    facts = write_object(parts, tmp_path / "cup", "cup")
    assert len(parts) > 4 and facts["parts"] == len(parts)
    assert np.allclose(sorted(facts["size"]), [0.08, 0.08, 0.09], atol=0.003)
    text = (tmp_path / "cup" / "collision.obj").read_text()
    assert sum(line.startswith("o ") for line in text.splitlines()) == len(parts)
    assert '<mass value="0.1"/>' in (tmp_path / "cup" / "model.urdf").read_text()
    scene, body = drop(str(tmp_path / "cup" / "model.urdf"), seed=0)
    try:
        p, client = scene.p, scene.client
        low, high = p.getAABB(body, physicsClientId=client)
        middle = np.add(low, high) / 2
        hit = p.rayTest([middle[0], middle[1], high[2] + 0.05],
                        [middle[0], middle[1], low[2] - 0.05], physicsClientId=client)[0]
        orientation = p.getBasePositionAndOrientation(body, physicsClientId=client)[1]
    finally:
        scene.close()
    assert np.degrees(np.arccos(np.array(p.getMatrixFromQuaternion(orientation))[8])) < 5
    assert hit[0] == body and hit[3][2] < low[2] + floor + 0.006, hit  # the floor, not 9 cm up


def test_object_sim_objects_are_its_household_objects_in_one_body_each(tmp_path):
    """MyoSuite's ``object_sim`` folders become objects by the rules written down before
    their confirmation: a folder with its two fragments is one object, in metres, in one body
    of the set's ``grab`` class, its includes and meshes named from the set's folder; the
    geometric shapes, the bunny pybullet_data ships too, a folder with another's meshes and a
    folder without fragments are left out, each with why."""
    from boxgrasp.teacher.imported import object_sim_model, object_sim_objects

    (tmp_path / "common.xml").write_text("<mujoco/>")
    for name in ("mug", "coffeemug", "cubesmall", "torusmedium", "stanfordbunny"):
        (tmp_path / name).mkdir()
        for part in ("assets.xml", "body.xml"):
            (tmp_path / name / part).write_text("<mujocoinclude/>")
        (tmp_path / name / f"{name}.stl").write_bytes(b"solid the same mesh")
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "README").write_text("")
    objects, why = object_sim_objects(tmp_path)
    assert [(name, scale, folder) for name, _, scale, folder in objects] == [
        ("mug", None, tmp_path / "mug")]
    assert objects[0][1] == object_sim_model(tmp_path / "mug")
    assert set(why) == {"coffeemug", "cubesmall", "torusmedium", "stanfordbunny", "notes"}
    assert why["coffeemug"] == "the meshes of mug"
    assert "geometric" in why["cubesmall"] and "body.xml" in why["notes"]
    assert "pybullet_data" in why["stanfordbunny"]
    text = objects[0][1]
    assert f'meshdir="{tmp_path}"' in text and 'childclass="grab"' in text
    for included in (tmp_path / "common.xml", tmp_path / "mug" / "assets.xml",
                     tmp_path / "mug" / "body.xml"):
        assert f'<include file="{included}"/>' in text


def test_ycb_files_become_objects_by_the_rules_written_before_their_confirmation(tmp_path):
    """YCB's STL files become objects by :data:`~boxgrasp.teacher.imported.YCB_RULES`: a new
    object is kept at its size; one the corpus holds is left out by its name (the corpus's
    ``plastic_`` fruit) or, turned and moved, by its shape, naming the corpus's object; of a
    kit, only its one piece is kept; the chain is not one rigid object."""
    import trimesh

    from boxgrasp.teacher.imported import mesh_file, ycb_objects
    from boxgrasp.teacher.objects import household_dir

    box = trimesh.creation.box([0.05, 0.07, 0.09])
    cup = trimesh.creation.annulus(0.025, 0.03, 0.06)
    twin = trimesh.load(household_dir() / "small_clamp" / "collision.obj", force="mesh")
    twin.apply_transform(trimesh.transformations.euler_matrix(0.4, 1.1, -0.7))
    twin.apply_translation([0.3, -0.2, 0.1])
    for name, mesh in [("098_box", box), ("013_apple", trimesh.creation.icosphere(3, 0.037)),
                       ("097_clamp", twin), ("065-a_cups", cup), ("065-b_cups", cup),
                       ("059_chain", box), ("099-a_kit", box)]:
        mesh.export(tmp_path / f"{name}.stl")
    objects, why = ycb_objects(tmp_path)
    assert [(name, scale, path) for name, path, scale, _ in objects] == [
        ("065-a_cups", 1.0, tmp_path / "065-a_cups.stl"),
        ("098_box", 1.0, tmp_path / "098_box.stl")]
    assert set(why) == {"013_apple", "097_clamp", "065-b_cups", "059_chain", "099-a_kit"}
    assert "do not name" in why["099-a_kit"]
    assert why["013_apple"] == "in the corpus, by its name"
    assert why["097_clamp"].startswith("in the corpus, by its shape: small_clamp")
    assert "065-a_cups is its one" in why["065-b_cups"] and "rigid" in why["059_chain"]
    vertices, faces = mesh_file(tmp_path / "098_box.stl", 1.0)
    assert np.allclose(np.ptp(vertices, axis=0), [0.05, 0.07, 0.09]) and len(faces) == 12


def test_an_import_whose_process_dies_is_reported_not_waited_for():
    """A conversion runs in a process of its own: one that dies (as CoACD aborts on some
    meshes) comes back as None, and one that returns comes back with its result."""
    import math
    import os

    from boxgrasp.teacher.imported import isolated

    assert isolated((), os.abort) is None
    assert isolated((16.0,), math.sqrt) == 4.0
