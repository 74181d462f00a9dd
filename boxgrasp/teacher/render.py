"""pybullet scenes rendered the way a robot's cameras see them: a textured table with objects
dropped on it, a rectified stereo pair (the right camera is the left one shifted by the
baseline along its x axis) and the exact depth and segmentation of the left view.

TinyRenderer in DIRECT mode: no display, no GPU. Objects get a random-dot texture so the
stereo matcher has something to match. Camera frame as OpenCV's: x right, y down, z forward.
"""

from __future__ import annotations

import functools
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from boxgrasp.teacher.clouds import catalogue_mesh, data_path


@dataclass(frozen=True)
class StereoCamera:
    """A rectified stereo head. ``fov_deg`` is the vertical field of view."""

    eye: tuple[float, float, float] = (0.45, -0.35, 0.45)
    target: tuple[float, float, float] = (0.0, 0.0, 0.04)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    width: int = 640
    height: int = 480
    fov_deg: float = 45.0
    baseline: float = 0.06
    near: float = 0.05
    far: float = 3.0

    @property
    def focal(self) -> float:
        return (self.height / 2) / np.tan(np.radians(self.fov_deg) / 2)

    def calibration(self) -> dict:
        """The rectified-pair calibration the service takes (``fx, fy, cx, cy, baseline``)."""
        return {"fx": self.focal, "fy": self.focal, "cx": (self.width - 1) / 2,
                "cy": (self.height - 1) / 2, "baseline": self.baseline,
                "width": self.width, "height": self.height}

    def frame(self) -> np.ndarray:
        """Rotation ``(3, 3)``: columns are the camera's x (right), y (down), z (forward)."""
        forward = np.asarray(self.target, float) - np.asarray(self.eye, float)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, self.up)
        right /= np.linalg.norm(right)
        return np.stack([right, np.cross(forward, right), forward], axis=1)

    def world_calibration(self) -> dict:
        """:meth:`calibration` with the left camera's pose, so points come out in the world."""
        return {**self.calibration(), "camera_to_world": self.camera_to_world().tolist()}

    def camera_to_world(self, shift: float = 0.0) -> np.ndarray:
        """4 × 4 pose of the left camera (or one shifted ``shift`` m along its x axis)."""
        pose = np.eye(4)
        pose[:3, :3] = self.frame()
        pose[:3, 3] = np.asarray(self.eye, float) + self.frame()[:, 0] * shift
        return pose


#: The camera of the simulated robot (about 0.6 m from the table centre, 40° down) and the
#: depth range it plans in.
TABLE_CAMERA = StereoCamera(eye=(0.38, -0.3, 0.37))
TABLE_RANGE = {"near": 0.3, "far": 1.5}
#: Lateral friction of every object: with the finger pads' 1.0, mu = 0.5 between finger and
#: object (Bullet multiplies the two), the value the quality labels use.
OBJECT_FRICTION = 0.5

#: Procedural objects, each a list of parts ``(shape, size, offset, tilt)``: ``box`` (full
#: extents), ``cylinder`` and ``capsule`` (radius, length), ``sphere`` (radius); the offset of
#: the part's centre from the body's (m) and a tilt about the body's y axis (degrees). A scene
#: draws each at the size given here: nothing is scaled.
PRIMITIVES: dict[str, list[tuple]] = {
    "block": [("box", (0.05, 0.04, 0.06), (0, 0, 0), 0)],
    "bar": [("box", (0.12, 0.035, 0.035), (0, 0, 0), 0)],
    "cube": [("box", (0.045, 0.045, 0.045), (0, 0, 0), 0)],
    "flat": [("box", (0.09, 0.06, 0.03), (0, 0, 0), 0)],
    "slab": [("box", (0.07, 0.05, 0.02), (0, 0, 0), 0)],
    "post": [("box", (0.035, 0.035, 0.09), (0, 0, 0), 0)],
    "can": [("cylinder", (0.026, 0.09), (0, 0, 0), 0)],
    "puck": [("cylinder", (0.03, 0.03), (0, 0, 0), 0)],
    "roller": [("cylinder", (0.02, 0.11), (0, 0, 0), 90)],
    "ball": [("sphere", (0.03,), (0, 0, 0), 0)],
    "capsule": [("capsule", (0.018, 0.08), (0, 0, 0), 90)],
    # Compositions (the parts a decomposition should find).
    "L": [("box", (0.1, 0.035, 0.03), (0, 0, -0.025), 0),
          ("box", (0.035, 0.035, 0.05), (0.0325, 0, 0.015), 0)],
    "T": [("box", (0.035, 0.035, 0.06), (0, 0, -0.0175), 0),
          ("box", (0.1, 0.035, 0.025), (0, 0, 0.025), 0)],
    "mug_like": [("cylinder", (0.028, 0.08), (0, 0, 0), 0),
                 ("box", (0.025, 0.012, 0.05), (0.04, 0, 0), 0)],
    "bottle_like": [("cylinder", (0.03, 0.1), (0, 0, -0.025), 0),
                    ("cylinder", (0.013, 0.05), (0, 0, 0.05), 0)],
    "hammer_like": [("box", (0.16, 0.025, 0.022), (-0.02, 0, -0.014), 0),
                    ("box", (0.03, 0.08, 0.05), (0.075, 0, 0), 0)],
}


def random_dots(path: str, size: int = 512, seed: int = 0) -> str:
    """Write a random-dot texture (grey noise at a few scales) as PNG; returns the path."""
    import cv2

    rng = np.random.default_rng(seed)
    image = np.zeros((size, size), np.float32)
    for scale in (4, 16, 64):
        noise = rng.random((size // scale * 4, size // scale * 4)).astype(np.float32)
        image += cv2.resize(noise, (size, size), interpolation=cv2.INTER_NEAREST)
    image = (255 * (image - image.min()) / np.ptp(image)).astype(np.uint8)
    cv2.imwrite(path, np.dstack([image] * 3))
    return path


#: CoACD's settings for a one-shape collision mesh (collision-aware convex decomposition: a
#: part's concavity is measured by its distance to the mesh, so thin walls stay walls), about
#: 30 s per catalogue mesh, once. The catalogue mug stays hollow: a ray down its middle meets
#: its floor, 9 mm up in the mesh (V-HACD's 16 parts, used before, filled its lower 60 %).
DECOMPOSITION = {"threshold": 0.05, "mcts_iterations": 60, "mcts_max_depth": 2,
                 "decimate": True, "max_ch_vertex": 64, "seed": 0}
#: Decompositions shipped with the package (the catalogue's duck, mug and bunny), named as in
#: the cache: a scene collides the same everywhere, and nothing is computed for them. Made by
#: :func:`collision_mesh` with this folder set aside (CoACD is deterministic with its seed).
SHIPPED_COLLISION = Path(__file__).parent / "collision"


def cache_dir() -> Path:
    """Where generated files are kept between runs: ``BOXGRASP_CACHE``, else
    ``$XDG_CACHE_HOME/boxgrasp`` (``~/.cache/boxgrasp``)."""
    if "BOXGRASP_CACHE" in os.environ:
        return Path(os.environ["BOXGRASP_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "boxgrasp"


@functools.cache
def collision_mesh(path: str) -> str:
    """The file pybullet should collide mesh ``path`` by. pybullet collides a one-shape mesh
    as its **convex hull**: a blob's spans its concavities, a mug's closes its opening, so a
    hand would meet air where the camera sees the object and the object where it sees air.
    Such a mesh (an ``.obj`` of one shape that is not convex) is decomposed into convex parts
    with CoACD (:data:`DECOMPOSITION`), once: the parts are kept in :func:`cache_dir`, named by
    the sha256 of the mesh and the settings (:data:`SHIPPED_COLLISION` first). Meshes of
    several shapes (the household corpus's ``collision.obj``, the teddy's) and convex ones are
    used as they are."""
    import hashlib

    if not path.lower().endswith(".obj"):
        return path
    with open(path, "rb") as file:
        data = file.read()
    # Each `o` or `g` group is a shape, which pybullet makes a convex part of a compound.
    if sum(line.startswith((b"o ", b"g ")) for line in data.splitlines()) > 1:
        return path
    digest = hashlib.sha256(data + repr(sorted(DECOMPOSITION.items())).encode())
    name = f"{digest.hexdigest()[:20]}.obj"
    if (SHIPPED_COLLISION / name).exists():
        return str(SHIPPED_COLLISION / name)
    out = cache_dir() / "collision" / name
    if out.exists():
        return str(out)
    import trimesh

    mesh = trimesh.load(path, force="mesh")
    if mesh.is_convex:
        return path
    text = parts_obj(convex_decomposition(mesh.vertices, mesh.faces))
    out.parent.mkdir(parents=True, exist_ok=True)
    # Written whole, then renamed: workers decomposing the same mesh at once never read half.
    with tempfile.NamedTemporaryFile("w", dir=out.parent, suffix=".part", delete=False) as file:
        file.write(text)
    os.replace(file.name, out)
    return str(out)


def parts_obj(parts, header: str | None = None) -> str:
    """The text of an OBJ file of convex ``parts`` (each ``(vertices, faces)``), one ``o``
    group each, which pybullet collides as a compound: the collision meshes of
    :func:`collision_mesh` and of the corpus's format (``collision.obj``)."""
    lines, offset = [f"# {header}"] if header else [], 1
    for number, (vertices, faces) in enumerate(parts):
        lines.append(f"o part{number}")
        lines.extend(f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices)
        lines.extend(f"f {a + offset} {b + offset} {c + offset}"
                     for a, b, c in np.asarray(faces).reshape(-1, 3))
        offset += len(vertices)
    return "\n".join(lines) + "\n"


def convex_decomposition(vertices, faces) -> list[tuple[np.ndarray, np.ndarray]]:
    """A mesh's ``vertices (V, 3)`` and ``faces (F, 3)`` as CoACD's convex parts
    (:data:`DECOMPOSITION`), each ``(vertices, faces)``."""
    import coacd

    coacd.set_log_level("error")
    return coacd.run_coacd(coacd.Mesh(np.asarray(vertices, np.float64),
                                      np.asarray(faces, np.int32)), **DECOMPOSITION)


def collision_urdf(path: str) -> str:
    """``path``, or when a collision mesh of the URDF is one that :func:`collision_mesh`
    decomposes, a copy in :func:`cache_dir` whose collision elements name the parts (every
    other mesh by its absolute path, the rest of the file as it was)."""
    import hashlib
    import xml.etree.ElementTree as ElementTree

    tree = ElementTree.parse(path)
    folder = os.path.dirname(os.path.abspath(path))
    changed = False
    for kind in ("visual", "collision"):
        for mesh in tree.getroot().iter(kind):
            for element in mesh.iter("mesh"):
                name = element.get("filename", "")
                if not name or "://" in name:  # package:// and the like: left to pybullet
                    continue
                file = os.path.join(folder, name)
                use = collision_mesh(file) if kind == "collision" else file
                changed |= use != file
                element.set("filename", use)
    if not changed:
        return path
    text = ElementTree.tostring(tree.getroot(), encoding="unicode")
    out = (cache_dir() / "collision"
           / f"{hashlib.sha256(text.encode()).hexdigest()[:20]}-{Path(path).name}")
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile("w", dir=out.parent, suffix=".part",
                                         delete=False) as file:
            file.write(text)
        os.replace(file.name, out)
    return str(out)


@functools.lru_cache(maxsize=16)
def _mesh_vertices(path: str) -> np.ndarray:
    """A mesh file's vertices ``(V, 3)`` in its own coordinates."""
    import trimesh

    return np.asarray(trimesh.load(path, force="mesh", process=False).vertices, float)


@dataclass
class Scene:
    """A pybullet world (DIRECT) with a table top at z = 0 and objects on it."""

    seed: int = 0
    client: int = field(init=False)
    objects: dict[str, int] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        import pybullet as p

        self.p = p
        self.client = p.connect(p.DIRECT)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        self.rng = np.random.default_rng(self.seed)
        table = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.6, 0.6, 0.02],
                                       physicsClientId=self.client)
        look = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.6, 0.6, 0.02],
                                   physicsClientId=self.client)
        self.table = p.createMultiBody(0, table, look, basePosition=[0, 0, -0.02],
                                       physicsClientId=self.client)
        self._texture(self.table)

    def _texture(self, body: int) -> None:
        # pybullet reads the image when it loads it: the file lives only that long, so that a
        # scene never closed (a test's, a process killed) leaves nothing behind.
        with tempfile.TemporaryDirectory(prefix="boxgrasp-texture-") as folder:
            path = random_dots(os.path.join(folder, "dots.png"),
                               seed=int(self.rng.integers(1 << 30)))
            texture = self.p.loadTexture(path, physicsClientId=self.client)
        self.p.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1],
                                 physicsClientId=self.client)

    def add_mesh(self, name: str, position=(0.0, 0.0), yaw: float = 0.0) -> int:
        """Drop a catalogue mesh (``duck``, ``mug``, …) at ``position`` (x, y) and ``yaw``, at
        its URDF's size (:func:`~boxgrasp.teacher.clouds.catalogue_mesh`), colliding by its
        convex parts (:func:`collision_mesh`)."""
        p = self.p
        file, scale, tilt = catalogue_mesh(name)
        path = os.path.join(data_path(), file)
        orientation = p.getQuaternionFromEuler([np.radians(tilt), 0, yaw])
        visual = p.createVisualShape(p.GEOM_MESH, fileName=path, meshScale=[scale] * 3,
                                     physicsClientId=self.client)
        collision = p.createCollisionShape(p.GEOM_MESH, fileName=collision_mesh(path),
                                           meshScale=[scale] * 3, physicsClientId=self.client)
        # The centre of mass at the middle of the mesh, not at its file's origin (the duck's
        # and the mug's lie at their bottom, the teddy's below its feet); the lowest point
        # 1 cm above the table, so that it settles where it is put.
        vertices = _mesh_vertices(path) * scale
        centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
        turn = np.array(p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        lowest = float((vertices @ turn.T)[:, 2].min())
        body = p.createMultiBody(0.1, collision, visual, basePosition=[*position, 0.01 - lowest],
                                 baseOrientation=orientation,
                                 baseInertialFramePosition=centre.tolist(),
                                 physicsClientId=self.client)
        self._texture(body)
        self.objects[name if name not in self.objects else f"{name}#{body}"] = body
        return body

    def add_box(self, name: str, extents, position=(0.0, 0.0), yaw: float = 0.0) -> int:
        """Drop a box of full ``extents`` (m)."""
        return self.add_parts(name, [("box", tuple(extents), (0, 0, 0), 0)], position, yaw)

    def add_parts(self, name: str, parts: list[tuple], position=(0.0, 0.0),
                  yaw: float = 0.0) -> int:
        """Drop one rigid body made of primitive ``parts`` (see :data:`PRIMITIVES`) at their
        size, its lowest point 1 cm above the table."""
        p = self.p
        kinds = {"box": p.GEOM_BOX, "cylinder": p.GEOM_CYLINDER, "capsule": p.GEOM_CAPSULE,
                 "sphere": p.GEOM_SPHERE}
        shapes = {"shapeTypes": [], "halfExtents": [], "radii": [], "lengths": [],
                  "collisionFramePositions": [], "collisionFrameOrientations": []}
        lowest = 0.0
        for kind, size, offset, tilt in parts:
            shapes["shapeTypes"].append(kinds[kind])
            shapes["halfExtents"].append([v / 2 for v in size] if kind == "box" else [0, 0, 0])
            shapes["radii"].append(size[0] if kind != "box" else 0.0)
            shapes["lengths"].append(size[1] if kind in ("cylinder", "capsule") else 0.0)
            shapes["collisionFramePositions"].append(offset)
            shapes["collisionFrameOrientations"].append(
                p.getQuaternionFromEuler([0, np.radians(tilt), 0]))
            if kind == "box":
                half = np.array(size) / 2
            elif kind == "sphere":
                half = np.full(3, size[0])
            else:  # the axis is z before the tilt
                half = np.array([size[0], size[0], size[1] / 2 + (size[0] if kind == "capsule"
                                                                   else 0.0)])
            turn = np.abs(np.array(p.getMatrixFromQuaternion(
                p.getQuaternionFromEuler([0, np.radians(tilt), 0]))).reshape(3, 3))
            lowest = min(lowest, offset[2] - float((turn @ half)[2]))
        collision = p.createCollisionShapeArray(physicsClientId=self.client, **shapes)
        visual = p.createVisualShapeArray(
            shapeTypes=shapes["shapeTypes"], halfExtents=shapes["halfExtents"],
            radii=shapes["radii"], lengths=shapes["lengths"],
            visualFramePositions=shapes["collisionFramePositions"],
            visualFrameOrientations=shapes["collisionFrameOrientations"],
            physicsClientId=self.client)
        body = p.createMultiBody(0.1, collision, visual,
                                 basePosition=[*position, 0.01 - lowest],
                                 baseOrientation=p.getQuaternionFromEuler([0, 0, yaw]),
                                 physicsClientId=self.client)
        self._texture(body)
        self.objects[name if name not in self.objects else f"{name}#{body}"] = body
        return body

    def add_urdf(self, name: str, path: str, position=(0.0, 0.0), yaw: float = 0.0) -> int:
        """Drop a URDF object (a path, or one relative to pybullet_data such as
        ``random_urdfs/123/123.urdf``) at ``position`` (x, y) and ``yaw``, its lowest point
        1 cm above the table, so that it settles where it is put; a one-shape concave
        collision mesh collides by its convex parts (:func:`collision_urdf`)."""
        p = self.p
        body = p.loadURDF(collision_urdf(os.path.join(data_path(), path)), [*position, 0.5],
                          p.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=self.client)
        low, _ = p.getAABB(body, physicsClientId=self.client)
        where, orientation = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        p.resetBasePositionAndOrientation(body, [where[0], where[1], where[2] - low[2] + 0.01],
                                          orientation, physicsClientId=self.client)
        self._texture(body)
        self.objects[name if name not in self.objects else f"{name}#{body}"] = body
        return body

    def settle(self, steps: int = 480) -> None:
        for _ in range(steps):
            self.p.stepSimulation(physicsClientId=self.client)

    def render(self, camera: StereoCamera, shift: float = 0.0):
        """RGB ``(H, W, 3)`` uint8, metric depth along the optical axis ``(H, W)`` and the
        body id of each pixel ``(H, W)`` (-1: background), for the left camera shifted
        ``shift`` m along its x axis."""
        p = self.p
        pose = camera.camera_to_world(shift)
        eye = pose[:3, 3]
        forward, down = pose[:3, 2], pose[:3, 1]
        view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), (-down).tolist())
        projection = p.computeProjectionMatrixFOV(camera.fov_deg, camera.width / camera.height,
                                                  camera.near, camera.far)
        _, _, rgba, depth, segmentation = p.getCameraImage(
            camera.width, camera.height, view, projection, renderer=p.ER_TINY_RENDERER,
            physicsClientId=self.client)
        rgba = np.asarray(rgba, np.uint8).reshape(camera.height, camera.width, 4)
        buffer = np.asarray(depth, np.float64).reshape(camera.height, camera.width)
        metric = camera.far * camera.near / (camera.far - (camera.far - camera.near) * buffer)
        segmentation = np.asarray(segmentation).reshape(camera.height, camera.width)
        return rgba[:, :, :3].copy(), metric, segmentation

    def depth_image(self, camera: StereoCamera, *, noise: bool = True) -> np.ndarray:
        """A depth sensor's image ``(H, W)`` uint16 in millimetres (0: no reading): the
        rendered depth with, when ``noise``, the axial noise of a structured-light camera,
        sigma(z) = 1.2 mm + 1.9 mm · (z − 0.4 m)² / m² (Nguyen, Izadi & Lovell 2012), drawn
        from the scene's seeded generator."""
        _, depth, _ = self.render(camera)
        if noise:
            sigma = 0.0012 + 0.0019 * (depth - 0.4) ** 2
            depth = depth + self.rng.normal(size=depth.shape) * sigma
        millimetres = np.round(np.nan_to_num(depth, nan=0.0) * 1000)
        return np.clip(millimetres, 0, np.iinfo(np.uint16).max).astype(np.uint16)

    def stereo(self, camera: StereoCamera):
        """``left, right, depth, segmentation`` of a rectified pair (depth and segmentation
        of the left view)."""
        left, depth, segmentation = self.render(camera)
        right, _, _ = self.render(camera, camera.baseline)
        return left, right, depth, segmentation

    def add_object(self, name: str, position=(0.0, 0.0), yaw: float = 0.0) -> int:
        """An object of :mod:`boxgrasp.teacher.objects` at its true size — a primitive
        (:data:`PRIMITIVES`, at the size given there), a URDF
        (``household/<name>``, ``random/NNN``, a path) or a catalogue mesh (``duck``, ``mug``,
        …) — with the friction of :data:`OBJECT_FRICTION`."""
        from boxgrasp.teacher.objects import urdf_path

        if name in PRIMITIVES:
            body = self.add_parts(name, PRIMITIVES[name], position, yaw)
        elif (path := urdf_path(name)) is not None:
            body = self.add_urdf(name, str(path), position, yaw)
        else:
            body = self.add_mesh(name, position, yaw)
        # Rolling friction keeps balls and cans from rolling off the table.
        self.p.changeDynamics(body, -1, lateralFriction=OBJECT_FRICTION, rollingFriction=0.001,
                              spinningFriction=0.001, physicsClientId=self.client)
        return body

    def close(self) -> None:
        self.p.disconnect(physicsClientId=self.client)


#: Distractors of cluttered scenes: training-split random_urdfs objects.
CLUTTER = ("random/003", "random/007", "random/014", "random/025", "random/036", "random/048")


def drop(name: str, seed: int, clutter: int = 0, under=None) -> tuple[Scene, int]:
    """A settled scene with object ``name`` dropped at a seeded random pose (within 3 cm of the
    table centre, any yaw) and ``clutter`` distractors (:data:`CLUTTER`) around it, 11–14 cm
    away; ``under(scene, (x, y))``, when given, first puts something where the object will
    be dropped (a tray: ``bench/paired.py --tray``). Returns the scene and the object's body
    id."""
    scene = Scene(seed=seed)
    rng = np.random.default_rng(seed)
    position, yaw = tuple(rng.uniform(-0.03, 0.03, 2)), float(rng.uniform(0, np.pi))
    if under is not None:
        under(scene, position)
    body = scene.add_object(name, position, yaw)
    start = rng.uniform(0, 2 * np.pi)
    for k in range(clutter):
        angle = start + 2 * np.pi * k / max(clutter, 1) + rng.uniform(-0.3, 0.3)
        where = np.asarray(position) + rng.uniform(0.11, 0.14) * np.array([np.cos(angle),
                                                                            np.sin(angle)])
        scene.add_object(CLUTTER[int(rng.integers(len(CLUTTER)))], tuple(where),
                         float(rng.uniform(0, np.pi)))
    scene.settle()
    return scene, body
