"""Simulated hands and the execution of a pre-grasp (the teacher's and the simulated-hand
client's one implementation of "execute a pre-grasp").

:class:`PandaHand` is a floating Franka Panda hand built from pybullet_data's hand and finger
meshes: a small URDF (hand + two prismatic fingers) written at start, held by a fixed
constraint that is moved every step, the fingers coupled by a gear constraint and closed by
position control with a bounded force. Its frame is the planner's: z = approach, y = closing,
the tool centre point (TCP) 0.105 m in front of the hand's base, between the fingertips.

:class:`ThreeFingerHand` is the project's own, from primitive shapes: a thumb against two
fingers of two links each, whose pre-shapes differ in the fingers (a wide power wrap for
``backup``, turned-in fingertips for ``pincher``). Both are :class:`FloatingHand` s.

:func:`execute` runs one pre-grasp: start at the stand-off pose (a start in collision is
rejected), approach — ``backup``: until the first contact, then retreat; ``pincher``: to the
planned TCP — close, measure eps/vol from the contacts, lift 15 cm, hold 1 s, shake, and report
whether the object is still between the fingers.
"""

from __future__ import annotations

import functools
import hashlib
import os
import stat
import tempfile
from dataclasses import dataclass, field

import numpy as np

from boxgrasp.teacher.clouds import data_path
from boxgrasp.teacher.quality import GraspQuality, grasp_quality

STEP = 1 / 240  # pybullet's default time step (s)

#: The contact of a rubber-padded finger, shared by both hands' finger links.
_CONTACT = ('<contact><lateral_friction value="1.0"/><spinning_friction value="0.1"/>'
            '<stiffness value="30000.0"/><damping value="1000.0"/><friction_anchor/></contact>')

# The hand link's inertial frame is its link frame: pybullet's base pose is the inertial one,
# and the TCP is measured from the link (an offset inertial origin moved the TCP with it).
_PANDA_HAND = """<link name="hand">
    <inertial><mass value="0.81"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><geometry><mesh filename="{meshes}/visual/hand.obj"/></geometry></visual>
    <collision><geometry><mesh filename="{meshes}/collision/hand.obj"/></geometry></collision>
  </link>"""
# One finger; the right one is the left turned half a turn about z, sliding the other way.
_PANDA_FINGER = """<link name="{name}">{contact}
    <inertial><origin xyz="0 {side:.2f} 0.02"/><mass value="0.1"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
    <visual><origin rpy="0 0 {yaw}"/>
      <geometry><mesh filename="{meshes}/visual/finger.obj"/></geometry></visual>
    <collision><origin rpy="0 0 {yaw}"/>
      <geometry><mesh filename="{meshes}/collision/finger.obj"/></geometry></collision>
  </link>
  <joint name="{name}_joint" type="prismatic"><parent link="hand"/><child link="{name}"/>
    <origin xyz="0 0 0.0584"/><axis xyz="0 {sign} 0"/>
    <limit effort="40" lower="0.0" upper="0.04" velocity="0.2"/></joint>"""


def _panda_urdf(meshes: str) -> str:
    """The Panda hand: the hand mesh and two prismatic fingers (pybullet_data's meshes)."""
    fingers = [_PANDA_FINGER.format(name=name, side=0.01 * sign, yaw=yaw, sign=sign,
                                    meshes=meshes, contact=_CONTACT)
               for name, sign, yaw in (("left", 1, 0), ("right", -1, 3.14159265359))]
    return ('<?xml version="1.0"?>\n<robot name="panda_hand">\n  '
            + _PANDA_HAND.format(meshes=meshes) + "\n  " + "\n  ".join(fingers) + "\n</robot>\n")


def _three_finger_urdf(mount: float = 0.045, spread: float = 0.025, proximal: float = 0.05,
                       distal: float = 0.04, thick: float = 0.012, wide: float = 0.016) -> str:
    """The project's three-finger hand from primitive shapes: a 9 × 11 × 4 cm palm, a thumb
    on the −y side and two fingers on the +y side (``spread`` off the middle in x), each two
    links on revolute joints about x that close towards the palm's middle."""
    def box(size, z):
        sx, sy, sz = size
        return (f'<visual><origin xyz="0 0 {z}"/><geometry><box size="{sx} {sy} {sz}"/>'
                f'</geometry></visual><collision><origin xyz="0 0 {z}"/><geometry>'
                f'<box size="{sx} {sy} {sz}"/></geometry></collision>')

    def inertial(mass):
        return (f'<inertial><mass value="{mass}"/><inertia ixx="1e-5" ixy="0" ixz="0" '
                f'iyy="1e-5" iyz="0" izz="1e-5"/></inertial>')

    # The palm's inertial frame is its link frame: pybullet's base pose is the inertial one.
    links = [f'<link name="palm"><inertial><mass value="0.6"/>'
             f'<inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>'
             f'</inertial>{box((0.09, 0.11, 0.04), 0.02)}</link>']
    joints = []
    for name, x, y, axis in (("thumb", 0.0, -mount, -1), ("left", -spread, mount, 1),
                             ("right", spread, mount, 1)):
        links.append(f'<link name="{name}_proximal">{_CONTACT}{inertial(0.03)}'
                     f'{box((wide, thick, proximal), proximal / 2)}</link>')
        links.append(f'<link name="{name}_distal">{_CONTACT}{inertial(0.02)}'
                     f'{box((wide, thick, distal), distal / 2)}</link>')
        joints.append(f'<joint name="{name}_base" type="revolute"><parent link="palm"/>'
                      f'<child link="{name}_proximal"/><origin xyz="{x} {y} 0.04"/>'
                      f'<axis xyz="{axis} 0 0"/><limit effort="5" lower="-0.6" upper="1.6" '
                      f'velocity="2"/></joint>')
        joints.append(f'<joint name="{name}_tip" type="revolute">'
                      f'<parent link="{name}_proximal"/><child link="{name}_distal"/>'
                      f'<origin xyz="0 0 {proximal}"/><axis xyz="{axis} 0 0"/>'
                      f'<limit effort="5" lower="-0.2" upper="1.6" velocity="2"/></joint>')
    return ('<?xml version="1.0"?><robot name="three_finger_hand">' + "".join(links)
            + "".join(joints) + "</robot>")


@functools.cache
def _urdf(kind: str) -> str:
    """A hand's URDF as a file pybullet can load (the Panda's names the meshes in
    pybullet_data by absolute path): named by its content in this user's own folder of the
    temporary directory, written once (atomically, so processes side by side share it), not
    a new copy per process left behind."""
    text = (_panda_urdf(os.path.join(data_path(), "franka_panda", "meshes"))
            if kind == "panda_hand" else _three_finger_urdf())
    folder = _own_folder(os.path.join(tempfile.gettempdir(), f"boxgrasp-{os.getuid()}"))
    path = os.path.join(folder, f"{kind}-{hashlib.sha256(text.encode()).hexdigest()[:16]}.urdf")
    if not os.path.exists(path):
        with tempfile.NamedTemporaryFile("w", dir=folder, suffix=".part", delete=False) as out:
            out.write(text)
        os.replace(out.name, path)
    return path


def _own_folder(path: str) -> str:
    """``path`` as a folder only this user can write to, made if missing; a private new one
    when something else holds the name (another user's folder, a link)."""
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    info = os.lstat(path)
    if stat.S_ISDIR(info.st_mode) and info.st_uid == os.getuid() and not info.st_mode & 0o022:
        return path
    return tempfile.mkdtemp(prefix="boxgrasp-hand-")


@dataclass
class FloatingHand:
    """A hand floating in the pybullet world ``client``, held by a fixed constraint that is
    moved every step. Its frame is the planner's: z = approach, y = closing, the TCP
    ``tcp_offset`` in front of the base. Subclasses give the URDF, the finger links, the
    pre-shapes and the closing."""

    client: int
    kind: str = field(init=False, default="")
    max_opening: float = field(init=False, default=0.08)
    finger_length: float = field(init=False, default=0.05)  # palm face to TCP
    tcp_offset: float = field(init=False, default=0.1)
    pad: tuple[float, float] = field(init=False, default=(0.016, 0.016))  # finger pad (m)
    fingers: tuple[int, ...] = field(init=False, default=())
    body: int = field(init=False)

    def __post_init__(self) -> None:
        import pybullet as p

        self.p = p
        self.body = p.loadURDF(_urdf(self.kind), [0, 0, 1.0], useFixedBase=False,
                               physicsClientId=self.client)
        # Frames by keyword: a positional childFrameOrientation would set the parent's.
        self.anchor = p.createConstraint(
            parentBodyUniqueId=self.body, parentLinkIndex=-1, childBodyUniqueId=-1,
            childLinkIndex=-1, jointType=p.JOINT_FIXED, jointAxis=[0, 0, 0],
            parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 1.0],
            physicsClientId=self.client)
        self.preshape = "backup"
        self.setup()

    def setup(self) -> None:
        """Constraints of the fingers, once after loading."""

    # --- poses --------------------------------------------------------------------------------

    def base_pose(self, tcp: np.ndarray, quaternion) -> tuple[np.ndarray, list]:
        rotation = np.array(self.p.getMatrixFromQuaternion(quaternion)).reshape(3, 3)
        return np.asarray(tcp, float) - rotation[:, 2] * self.tcp_offset, list(quaternion)

    def frame(self) -> np.ndarray:
        _, orientation = self.p.getBasePositionAndOrientation(self.body,
                                                              physicsClientId=self.client)
        return np.array(self.p.getMatrixFromQuaternion(orientation)).reshape(3, 3)

    def tcp(self) -> np.ndarray:
        position, _ = self.p.getBasePositionAndOrientation(self.body,
                                                           physicsClientId=self.client)
        return np.asarray(position) + self.frame()[:, 2] * self.tcp_offset

    def reset(self, tcp, quaternion, preshape: str = "backup",
              opening: float | None = None) -> None:
        """Teleport the hand (TCP and orientation ``[x, y, z, w]``), fingers in ``preshape``
        (a parallel jaw opened ``opening`` m, at most its widest; None: its widest)."""
        base, quaternion = self.base_pose(tcp, quaternion)
        self.quaternion = quaternion
        self.preshape = preshape
        self.p.resetBasePositionAndOrientation(self.body, base.tolist(), quaternion,
                                               physicsClientId=self.client)
        shape = self.shape(preshape, opening)
        for joint, angle in shape.items():
            self.p.resetJointState(self.body, joint, angle, physicsClientId=self.client)
        self.hold(base)
        self.drive(shape, self.holding())

    def hold(self, base: np.ndarray) -> None:
        self.p.changeConstraint(self.anchor, jointChildPivot=list(base),
                                jointChildFrameOrientation=self.quaternion, maxForce=300,
                                physicsClientId=self.client)

    # --- fingers ------------------------------------------------------------------------------

    def shape(self, preshape: str, opening: float | None = None) -> dict[int, float]:
        """Joint positions of the open hand in ``preshape`` (``opening``: how far a parallel
        jaw opens; hands with set pre-shapes ignore it)."""
        raise NotImplementedError

    def holding(self) -> dict[int, float] | None:
        """Motor forces that hold the open pre-shape (None: the grip force)."""
        return None

    def drive(self, targets: dict[int, float], forces: dict[int, float] | None = None) -> None:
        for joint, target in targets.items():
            self.p.setJointMotorControl2(self.body, joint, self.p.POSITION_CONTROL,
                                         targetPosition=target,
                                         force=(forces or {}).get(joint, self.grip_force),
                                         physicsClientId=self.client)

    def close(self) -> None:
        raise NotImplementedError

    def width(self) -> float:
        """The opening between the fingers now (m)."""
        raise NotImplementedError

    # --- motion -------------------------------------------------------------------------------

    def step(self, count: int = 1) -> None:
        for _ in range(count):
            self.p.stepSimulation(physicsClientId=self.client)

    def move_tcp(self, target, *, speed: float = 0.1, stop_on_contact: bool = False) -> bool:
        """Move the TCP in a straight line to ``target`` at ``speed`` m/s; with
        ``stop_on_contact``, stop at the first contact with anything. True if stopped."""
        start = self.tcp()
        distance = float(np.linalg.norm(np.asarray(target) - start))
        steps = max(1, int(distance / speed / STEP))
        for i in range(1, steps + 1):
            point = start + (np.asarray(target) - start) * (i / steps)
            self.hold(self.base_pose(point, self.quaternion)[0])
            self.step()
            if stop_on_contact and self.p.getContactPoints(self.body,
                                                            physicsClientId=self.client):
                return True
        return False

    def touching(self, body: int) -> bool:
        return bool(self.p.getContactPoints(self.body, body, physicsClientId=self.client))

    def contacts(self, body: int) -> tuple[np.ndarray, np.ndarray]:
        """Contact points ``(C, 3)`` on ``body`` and normals ``(C, 3)`` pointing into it."""
        found = self.p.getContactPoints(self.body, body, physicsClientId=self.client)
        if not found:
            return np.zeros((0, 3)), np.zeros((0, 3))
        points = np.array([c[6] for c in found])  # on body B (the object)
        normals = np.array([c[7] for c in found])  # from B towards A: into the object is -n
        return points, -normals

    def pad_contacts(self, body: int, tolerance: float = 0.002, samples: int = 3
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The contact patch of each finger link that touches ``body``: pybullet reports one or
        a few points per link, and two point contacts never resist a twist about the line
        between them. A ``samples × samples`` grid of rays across a :attr:`pad` around each
        touching link's contacts, in the plane of their normal, finds the object's surface
        within ``tolerance`` of it. Points ``(C, 3)`` and normals into the object ``(C, 3)``,
        pybullet's own contacts included."""
        p, client = self.p, self.client
        points, normals = self.contacts(body)
        found = p.getContactPoints(self.body, body, physicsClientId=client)
        across = self.frame()[:, 0]
        steps = [np.linspace(-size / 2, size / 2, samples) for size in self.pad]
        starts, ends, centres, outward = [], [], [], []
        for link in self.fingers:
            touching = [c for c in found if c[3] == link]
            if not touching:
                continue
            centre = np.mean([c[6] for c in touching], axis=0)
            n = np.mean([c[7] for c in touching], axis=0)  # out of the object
            n /= np.linalg.norm(n)
            u = across - (across @ n) * n
            u /= max(np.linalg.norm(u), 1e-12)
            v = np.cross(n, u)
            grid = (steps[0][:, None, None] * u + steps[1][None, :, None] * v).reshape(-1, 3)
            starts.append(centre + grid + 0.005 * n)  # from the finger's side
            ends.append(centre + grid - 0.01 * n)  # into the object
            centres.append(np.broadcast_to(centre, grid.shape))
            outward.append(np.broadcast_to(n, grid.shape))
        if not starts:
            return points, normals
        starts, ends = np.concatenate(starts), np.concatenate(ends)
        centres, outward = np.concatenate(centres), np.concatenate(outward)
        hits = p.rayTestBatch(starts.tolist(), ends.tolist(), physicsClientId=client)
        on = [i for i, hit in enumerate(hits) if hit[0] == body
              and abs((np.asarray(hit[3]) - centres[i]) @ outward[i]) <= tolerance]
        if on:
            points = np.concatenate([points, [hits[i][3] for i in on]])
            normals = np.concatenate([normals, [-np.asarray(hits[i][4]) for i in on]])
        return points, normals

    def friction_with(self, body: int) -> float:
        """The friction coefficient of the fingers on ``body`` as Bullet combines it: the
        product of the two lateral frictions (``btManifoldResult``'s default)."""
        p, client = self.p, self.client
        return (p.getDynamicsInfo(body, -1, physicsClientId=client)[1]
                * p.getDynamicsInfo(self.body, self.fingers[0], physicsClientId=client)[1])

    def colliding(self, margin: float = 0.0) -> bool:
        """Whether the hand touches anything (objects, table) now."""
        p, client = self.p, self.client
        others = (p.getBodyUniqueId(i, physicsClientId=client)
                  for i in range(p.getNumBodies(physicsClientId=client)))
        return any(p.getClosestPoints(self.body, other, margin, physicsClientId=client)
                   for other in others if other != self.body)


@dataclass
class PandaHand(FloatingHand):
    """The Franka Panda hand: two prismatic fingers coupled by a gear constraint, opened to
    :attr:`max_opening` in both pre-shapes (a parallel jaw differs only in how deep it goes)
    and closed by position control with a bounded force."""

    grip_force: float = 40.0

    def __post_init__(self) -> None:
        self.kind, self.max_opening, self.finger_length = "panda_hand", 0.08, 0.047
        self.tcp_offset, self.pad, self.fingers = 0.105, (0.016, 0.016), (0, 1)
        super().__post_init__()

    def setup(self) -> None:
        p = self.p
        gear = p.createConstraint(
            parentBodyUniqueId=self.body, parentLinkIndex=0, childBodyUniqueId=self.body,
            childLinkIndex=1, jointType=p.JOINT_GEAR, jointAxis=[0, 1, 0],
            parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 0],
            physicsClientId=self.client)
        p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50,
                           physicsClientId=self.client)

    def shape(self, preshape: str, opening: float | None = None) -> dict[int, float]:
        wide = self.max_opening if opening is None else min(opening, self.max_opening)
        return {joint: wide / 2 for joint in self.fingers}

    def close(self) -> None:
        self.drive({joint: 0.0 for joint in self.fingers})

    def width(self) -> float:
        return float(sum(self.p.getJointState(self.body, j, physicsClientId=self.client)[0]
                         for j in self.fingers))


@dataclass
class ThreeFingerHand(FloatingHand):
    """The project's three-finger hand (:func:`_three_finger_urdf`): a thumb against two
    fingers, each finger two links. The pre-shapes differ in the fingers, not only in depth:
    ``backup`` (power) opens the fingers outward, straight, and closes both joints so the
    links wrap the object; ``pincher`` (precision) holds the tips turned in and closes the
    base joints only, so the fingertips pinch. Joints: thumb, left, right (base, tip) pairs."""

    grip_force: float = 3.0  # N·m at each base joint
    power: tuple[float, float] = (-0.35, 0.0)  # open (base, tip) angles, rad: 14 cm apart
    precision: tuple[float, float] = (-0.3, 0.45)  # tips turned in, 9.5 cm apart

    def __post_init__(self) -> None:
        self.kind, self.max_opening, self.finger_length = "three_finger_hand", 0.14, 0.08
        self.tcp_offset, self.pad, self.fingers = 0.12, (0.012, 0.012), tuple(range(6))
        super().__post_init__()

    #: What the planner should be told about this hand (see :class:`boxgrasp.schema.Hand`).
    PLANNER = {"type": "three_finger", "max_opening": 0.09, "finger_length": 0.08,
               "finger_width": 0.066, "palm_width": 0.11, "palm_depth": 0.04,
               "palm_thickness": 0.09}

    def shape(self, preshape: str, opening: float | None = None) -> dict[int, float]:
        base, tip = self.power if preshape == "backup" else self.precision
        return {j: base if j % 2 == 0 else tip for j in self.fingers}

    def holding(self) -> dict[int, float]:
        return {j: 10 * self.grip_force for j in self.fingers}  # the pre-shape stays put

    def close(self) -> None:
        if self.preshape == "backup":
            self.drive({j: 1.4 if j % 2 == 0 else 1.2 for j in self.fingers},
                       {j: self.grip_force if j % 2 == 0 else self.grip_force / 2
                        for j in self.fingers})
        else:  # the tips stay turned in, stiffly; the bases close
            self.drive({j: 1.3 if j % 2 == 0 else self.precision[1] for j in self.fingers},
                       {j: self.grip_force if j % 2 == 0 else 10 * self.grip_force
                        for j in self.fingers})

    def width(self) -> float:
        """Distance along y between the thumb's distal link and the middle of the fingers'
        (their link frames: the tip joints)."""
        tips = [np.asarray(self.p.getLinkState(self.body, j, physicsClientId=self.client)[0])
                for j in (1, 3, 5)]
        return float(abs((tips[0] - (tips[1] + tips[2]) / 2) @ self.frame()[:, 1]))


HANDS = {"panda": PandaHand, "three_finger": ThreeFingerHand}


@dataclass
class Outcome:
    """What happened to one pre-grasp."""

    success: bool
    code: str  # lifted | dropped | no_contact | start_in_collision
    reason: str
    quality: GraspQuality = GraspQuality(0.0, 0.0)
    lifted: float = 0.0  # how far the object rose (m)
    width: float = 0.0  # finger opening when closed (m)


def object_radius(p, body: int, client: int) -> float:
    """The largest distance of the object's collision geometry from its centre of mass (m):
    the torque scale of GraspIt!'s quality measures. Meshes by their vertices, primitives
    (box, sphere, cylinder, capsule parts) by their extreme points, in the frames pybullet
    reports them: relative to the base's inertial frame, the centre of mass."""
    reach = 0.0
    for shape in p.getCollisionShapeData(body, -1, physicsClientId=client):
        kind, size = shape[2], np.asarray(shape[3], float)
        offset = np.asarray(shape[5])
        turn = np.array(p.getMatrixFromQuaternion(shape[6])).reshape(3, 3)
        if kind == p.GEOM_MESH:
            vertices = np.asarray(p.getMeshData(body, -1, physicsClientId=client)[1], float)
            points, pad = vertices, 0.0
        elif kind == p.GEOM_BOX:
            corners = np.array(np.meshgrid(*[[-0.5, 0.5]] * 3)).reshape(3, -1).T * size
            points, pad = offset + corners @ turn.T, 0.0
        elif kind == p.GEOM_SPHERE:
            points, pad = offset[None], size[0]
        else:  # cylinder, capsule: (length, radius) along the part's z
            ends = np.array([[0, 0, -size[0] / 2], [0, 0, size[0] / 2]])
            points, pad = offset + ends @ turn.T, size[1]
        if len(points):
            reach = max(reach, float(np.linalg.norm(points, axis=1).max()) + pad)
    return max(reach, 1e-3)


def pregrasp_field(pregrasp, key: str):
    """A field of a pre-grasp given as a :class:`~boxgrasp.schema.Pregrasp` or as a dict."""
    return pregrasp.get(key) if isinstance(pregrasp, dict) else getattr(pregrasp, key)


def forget_contacts(p, body: int, client: int) -> None:
    """Drop the contact solver's memory of ``body``'s contacts (each pair with every other
    body turned off for one collision pass, then on again). Bullet warm-starts a contact
    from the impulses of the steps before, and ``restoreState`` does not restore them: an
    object resting where it was saved is kicked (8 mm/s, 0.19 rad/s seen) in the first step
    after a restore only when another execution ran in between. Without that memory every
    execution from a restored state is the same, whatever ran before it."""
    links = range(-1, p.getNumJoints(body, physicsClientId=client))
    pairs = []
    for index in range(p.getNumBodies(physicsClientId=client)):
        other = p.getBodyUniqueId(index, physicsClientId=client)
        if other != body:
            pairs += [(other, a, b) for a in range(-1, p.getNumJoints(other,
                                                                    physicsClientId=client))
                      for b in links]
    for enable in (0, 1):
        for other, a, b in pairs:
            p.setCollisionFilterPair(other, body, a, b, enable, physicsClientId=client)
        if not enable:
            p.performCollisionDetection(physicsClientId=client)


def execute(hand: FloatingHand, body: int, pregrasp, *, lift: float = 0.15, hold_s: float = 1.0,
            shake_s: float = 1.0, retreat: float = 0.01,
            friction: float | None = None) -> Outcome:
    """Run one pre-grasp (a :class:`~boxgrasp.schema.Pregrasp` or a dict with ``position``,
    ``quaternion``, ``approach``, ``standoff``, ``preshape`` and maybe ``opening``) on the
    object ``body``, the hand opened as the plan says. The
    quality measures use the simulation's own finger-object friction unless ``friction`` is
    given, and the object's :func:`object_radius`. The object's contacts start with no
    memory of earlier steps (:func:`forget_contacts`): from one restored state, one
    pre-grasp always ends the same way."""
    p = hand.p
    forget_contacts(p, body, hand.client)
    get = functools.partial(pregrasp_field, pregrasp)
    position = np.asarray(get("position"), float)
    approach = np.asarray(get("approach"), float)
    standoff = np.asarray(get("standoff"), float)
    quaternion = list(get("quaternion"))
    start_z = p.getBasePositionAndOrientation(body, physicsClientId=hand.client)[0][2]
    opening = get("opening")  # absent from a baseline's dict: the hand opens its widest
    hand.reset(standoff, quaternion, get("preshape"), opening)
    hand.step(2)
    if hand.colliding():
        return Outcome(False, "start_in_collision", "the hand collides at the stand-off pose")
    if get("preshape") == "backup":
        # Approach until the first contact — with the object or anything else, such as the
        # table under a low object — at most a finger length past the planned TCP.
        touched = hand.move_tcp(position + approach * hand.finger_length, stop_on_contact=True)
        if touched:
            hand.move_tcp(hand.tcp() - approach * retreat)
    else:
        hand.move_tcp(position)
    hand.close()
    hand.step(240)
    points, normals = hand.pad_contacts(body)
    if not len(points):
        return Outcome(False, "no_contact", "the fingers closed on nothing", width=hand.width())
    center, _ = p.getBasePositionAndOrientation(body, physicsClientId=hand.client)  # the COM
    quality = grasp_quality(points, normals, np.asarray(center), object_radius(p, body,
                                                                               hand.client),
                            friction=hand.friction_with(body) if friction is None else friction)
    width = hand.width()
    top = hand.tcp() + np.array([0.0, 0.0, lift])
    hand.move_tcp(top, speed=0.15)
    hand.step(int(hold_s / STEP))
    for i in range(int(shake_s / STEP)):  # 2 Hz, 3 cm side to side
        offset = 0.03 * np.sin(2 * np.pi * 2 * i * STEP)
        hand.hold(hand.base_pose(top + [offset, 0, 0], hand.quaternion)[0])
        hand.step()
    risen = p.getBasePositionAndOrientation(body, physicsClientId=hand.client)[0][2] - start_z
    held = hand.touching(body) and risen > 0.5 * lift
    code = "lifted" if held else "dropped"
    reason = (f"the object rose {risen:.3f} m and stayed in the hand" if held else
              f"the object rose {risen:.3f} m (needs {0.5 * lift:.3f} m in the hand)")
    return Outcome(held, code, reason, quality, float(risen), width)


def execute_each(hand: FloatingHand, body: int, pregrasps, *, until_held: bool = False,
                 **options) -> list[Outcome]:
    """Each of ``pregrasps`` executed on ``body`` (:func:`execute`, with ``options``), each
    from the state the world is in now (saved once, restored before each); with
    ``until_held``, none after the first that holds (a robot's retries). The world is left
    as the last execution left it."""
    p, client = hand.p, hand.client
    state = p.saveState(physicsClientId=client)
    outcomes: list[Outcome] = []
    try:
        for pregrasp in pregrasps:
            p.restoreState(state, physicsClientId=client)
            outcomes.append(execute(hand, body, pregrasp, **options))
            if until_held and outcomes[-1].success:
                break
    finally:
        p.removeState(state, physicsClientId=client)
    return outcomes
