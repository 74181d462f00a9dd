"""Simulated hands and the execution of a pre-grasp (the teacher's and the simulated-hand
client's one implementation of "execute a pre-grasp").

:class:`PandaHand` is a floating Franka Panda hand built from pybullet_data's hand and finger
meshes: a small URDF (hand + two prismatic fingers) written at start, held by a fixed
constraint that is moved every step, the fingers coupled by a gear constraint and closed by
position control with a bounded force. Its frame is the planner's: z = approach, y = closing,
the tool centre point (TCP) 0.105 m in front of the hand's base, between the fingertips.

:func:`execute` runs one pre-grasp: start at the stand-off pose (a start in collision is
rejected), approach — ``backup``: until the first contact, then retreat; ``pincher``: to the
planned TCP — close, measure eps/vol from the contacts, lift 15 cm, hold 1 s, shake, and report
whether the object is still between the fingers.
"""

from __future__ import annotations

import functools
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from boxgrasp.teacher.clouds import data_path
from boxgrasp.teacher.quality import GraspQuality, grasp_quality

STEP = 1 / 240  # pybullet's default time step (s)

_URDF = """<?xml version="1.0"?>
<robot name="panda_hand">
  <link name="hand">
    <inertial><origin xyz="0 0 0.04"/><mass value="0.81"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><geometry><mesh filename="{meshes}/visual/hand.obj"/></geometry></visual>
    <collision><geometry><mesh filename="{meshes}/collision/hand.obj"/></geometry></collision>
  </link>
  <link name="left">
    <contact><lateral_friction value="1.0"/><spinning_friction value="0.1"/>
      <stiffness value="30000.0"/><damping value="1000.0"/><friction_anchor/></contact>
    <inertial><origin xyz="0 0.01 0.02"/><mass value="0.1"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
    <visual><geometry><mesh filename="{meshes}/visual/finger.obj"/></geometry></visual>
    <collision><geometry><mesh filename="{meshes}/collision/finger.obj"/></geometry></collision>
  </link>
  <link name="right">
    <contact><lateral_friction value="1.0"/><spinning_friction value="0.1"/>
      <stiffness value="30000.0"/><damping value="1000.0"/><friction_anchor/></contact>
    <inertial><origin xyz="0 -0.01 0.02"/><mass value="0.1"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
    <visual><origin rpy="0 0 3.14159265359"/>
      <geometry><mesh filename="{meshes}/visual/finger.obj"/></geometry></visual>
    <collision><origin rpy="0 0 3.14159265359"/>
      <geometry><mesh filename="{meshes}/collision/finger.obj"/></geometry></collision>
  </link>
  <joint name="left_joint" type="prismatic"><parent link="hand"/><child link="left"/>
    <origin xyz="0 0 0.0584"/><axis xyz="0 1 0"/>
    <limit effort="40" lower="0.0" upper="0.04" velocity="0.2"/></joint>
  <joint name="right_joint" type="prismatic"><parent link="hand"/><child link="right"/>
    <origin xyz="0 0 0.0584"/><axis xyz="0 -1 0"/>
    <limit effort="40" lower="0.0" upper="0.04" velocity="0.2"/></joint>
</robot>
"""


@functools.cache
def _hand_urdf() -> str:
    """The hand's URDF, written once per process next to nothing else (it names the meshes
    in pybullet_data by absolute path)."""
    path = os.path.join(tempfile.mkdtemp(prefix="boxgrasp-hand-"), "panda_hand.urdf")
    with open(path, "w") as handle:
        handle.write(_URDF.format(meshes=os.path.join(data_path(), "franka_panda", "meshes")))
    return path


@dataclass
class PandaHand:
    """A floating Panda hand in the pybullet world ``client``."""

    client: int
    max_opening: float = 0.08
    finger_length: float = 0.047
    tcp_offset: float = 0.105
    grip_force: float = 40.0
    body: int = field(init=False)

    def __post_init__(self) -> None:
        import pybullet as p

        self.p = p
        self.body = p.loadURDF(_hand_urdf(), [0, 0, 1.0], useFixedBase=False,
                               physicsClientId=self.client)
        self.fingers = (0, 1)
        # Frames by keyword: a positional childFrameOrientation would set the parent's.
        self.anchor = p.createConstraint(
            parentBodyUniqueId=self.body, parentLinkIndex=-1, childBodyUniqueId=-1,
            childLinkIndex=-1, jointType=p.JOINT_FIXED, jointAxis=[0, 0, 0],
            parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 1.0],
            physicsClientId=self.client)
        gear = p.createConstraint(
            parentBodyUniqueId=self.body, parentLinkIndex=0, childBodyUniqueId=self.body,
            childLinkIndex=1, jointType=p.JOINT_GEAR, jointAxis=[0, 1, 0],
            parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 0],
            physicsClientId=self.client)
        p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50,
                           physicsClientId=self.client)

    # --- poses --------------------------------------------------------------------------------

    def base_pose(self, tcp: np.ndarray, quaternion) -> tuple[np.ndarray, list]:
        rotation = np.array(self.p.getMatrixFromQuaternion(quaternion)).reshape(3, 3)
        return np.asarray(tcp, float) - rotation[:, 2] * self.tcp_offset, list(quaternion)

    def tcp(self) -> np.ndarray:
        position, orientation = self.p.getBasePositionAndOrientation(
            self.body, physicsClientId=self.client)
        rotation = np.array(self.p.getMatrixFromQuaternion(orientation)).reshape(3, 3)
        return np.asarray(position) + rotation[:, 2] * self.tcp_offset

    def reset(self, tcp, quaternion, opening: float | None = None) -> None:
        """Teleport the hand (TCP and orientation ``[x, y, z, w]``), fingers ``opening`` apart."""
        base, quaternion = self.base_pose(tcp, quaternion)
        self.quaternion = quaternion
        p = self.p
        p.resetBasePositionAndOrientation(self.body, base.tolist(), quaternion,
                                          physicsClientId=self.client)
        half = (self.max_opening if opening is None else opening) / 2
        for joint in self.fingers:
            p.resetJointState(self.body, joint, half, physicsClientId=self.client)
        self.hold(base)
        self.open(opening)

    def hold(self, base: np.ndarray) -> None:
        self.p.changeConstraint(self.anchor, jointChildPivot=list(base),
                                jointChildFrameOrientation=self.quaternion, maxForce=300,
                                physicsClientId=self.client)

    # --- fingers ------------------------------------------------------------------------------

    def open(self, opening: float | None = None) -> None:
        self._fingers((self.max_opening if opening is None else opening) / 2)

    def close(self) -> None:
        self._fingers(0.0)

    def _fingers(self, half: float) -> None:
        for joint in self.fingers:
            self.p.setJointMotorControl2(self.body, joint, self.p.POSITION_CONTROL,
                                         targetPosition=half, force=self.grip_force,
                                         physicsClientId=self.client)

    def width(self) -> float:
        return float(sum(self.p.getJointState(self.body, j, physicsClientId=self.client)[0]
                         for j in self.fingers))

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

    def colliding(self, margin: float = 0.0) -> bool:
        """Whether the hand touches anything (objects, table) now."""
        p, client = self.p, self.client
        others = (p.getBodyUniqueId(i, physicsClientId=client)
                  for i in range(p.getNumBodies(physicsClientId=client)))
        return any(p.getClosestPoints(self.body, other, margin, physicsClientId=client)
                   for other in others if other != self.body)


@dataclass
class Outcome:
    """What happened to one pre-grasp."""

    success: bool
    code: str  # lifted | dropped | no_contact | start_in_collision
    reason: str
    quality: GraspQuality = GraspQuality(0.0, 0.0)
    lifted: float = 0.0  # how far the object rose (m)
    width: float = 0.0  # finger opening when closed (m)


def execute(hand: PandaHand, body: int, pregrasp, *, lift: float = 0.15, hold_s: float = 1.0,
            shake_s: float = 1.0, retreat: float = 0.01, friction: float = 0.5) -> Outcome:
    """Run one pre-grasp (a :class:`~boxgrasp.schema.Pregrasp` or a dict with ``position``,
    ``quaternion``, ``approach``, ``standoff``, ``preshape``) on the object ``body``."""
    p = hand.p
    get = pregrasp.get if isinstance(pregrasp, dict) else lambda k: getattr(pregrasp, k)
    position = np.asarray(get("position"), float)
    approach = np.asarray(get("approach"), float)
    standoff = np.asarray(get("standoff"), float)
    quaternion = list(get("quaternion"))
    start_z = p.getBasePositionAndOrientation(body, physicsClientId=hand.client)[0][2]
    hand.reset(standoff, quaternion)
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
    points, normals = hand.contacts(body)
    if not len(points):
        return Outcome(False, "no_contact", "the fingers closed on nothing", width=hand.width())
    center, _ = p.getBasePositionAndOrientation(body, physicsClientId=hand.client)
    mass_center = np.asarray(p.getDynamicsInfo(body, -1, physicsClientId=hand.client)[3])
    center = np.asarray(center) + mass_center
    radius = max(float(np.linalg.norm(points - center, axis=1).max()), 1e-3)
    quality = grasp_quality(points, normals, center, radius, friction=friction)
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
