"""A plan as a ROS 2 ``visualization_msgs/msg/MarkerArray`` (CDR, serialised with rosbags), so
that rviz2 over rmw_zenoh shows it next to the robot's cloud without ROS on the service side:
one cube per box (the parts green, the whole object's box blue, edge parts orange), one arrow
per pre-grasp from its stand-off to its grasp (red for the first, towards yellow), and one text
with the top reasons: the explanation when nothing is left, else the filters that removed most.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
from scipy.spatial.transform import Rotation

MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"


def _store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def marker_array(plan: dict, frame_id: str = "world") -> bytes:
    """The CDR bytes of the MarkerArray of ``plan`` (a Plan as JSON), in ``frame_id``."""
    store = _store()
    t = store.types
    marker = t["visualization_msgs/msg/Marker"]
    header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                                      frame_id=frame_id)
    point, colour = t["geometry_msgs/msg/Point"], t["std_msgs/msg/ColorRGBA"]
    vector, quaternion = t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Quaternion"]
    pose = t["geometry_msgs/msg/Pose"]
    blank = {
        "lifetime": t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), "frame_locked": False,
        "colors": [], "texture_resource": "",
        "texture": t["sensor_msgs/msg/CompressedImage"](header=header, format="", data=np.zeros(
            0, np.uint8)),
        "uv_coordinates": [], "mesh_resource": "",
        "mesh_file": t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        "mesh_use_embedded_materials": False,
    }

    def make(ns, index, kind, where, turn, scale, rgba, points=(), text=""):
        return marker(header=header, ns=ns, id=index, type=kind, action=marker.ADD,
                      pose=pose(position=point(x=float(where[0]), y=float(where[1]),
                                               z=float(where[2])),
                                orientation=quaternion(x=float(turn[0]), y=float(turn[1]),
                                                       z=float(turn[2]), w=float(turn[3]))),
                      scale=vector(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
                      color=colour(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                      points=[point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points],
                      text=text, **blank)

    markers = []
    for box in plan.get("boxes", []):
        rgba = ((0.2, 0.4, 1.0, 0.25) if box.get("whole") else
                (1.0, 0.6, 0.1, 0.35) if box.get("parent") is not None else (0.1, 0.8, 0.2, 0.35))
        turn = Rotation.from_matrix(np.asarray(box["rotation"])).as_quat()
        markers.append(make("boxes", box["id"], marker.CUBE, box["center"], turn,
                            box["extents"], rgba))
    grasps = plan.get("pregrasps", [])
    for grasp in grasps:
        share = grasp["rank"] / max(len(grasps) - 1, 1)
        markers.append(make("pregrasps", grasp["rank"], marker.ARROW, (0, 0, 0), (0, 0, 0, 1),
                            (0.006, 0.012, 0.02), (1.0, share, 0.0, 1.0),
                            points=(grasp["standoff"], grasp["position"])))
    if plan.get("boxes"):
        centers = np.array([b["center"] for b in plan["boxes"]])
        top = centers[np.argmax(centers[:, 2])] + [0, 0, 0.1]  # above the highest box
        markers.append(make("reasons", 0, marker.TEXT_VIEW_FACING, top, (0, 0, 0, 1),
                            (0.0, 0.0, 0.015), (1.0, 1.0, 1.0, 1.0), text=reasons(plan)))
    message = t[MARKER_ARRAY](markers=markers)
    return bytes(store.serialize_cdr(message, MARKER_ARRAY))


def reasons(plan: dict, top: int = 3) -> str:
    """The plan's explanation when it has one, else the filters that removed most."""
    if plan.get("explanation"):
        return plan["explanation"]
    counts = Counter(r["filter"] for r in plan.get("rejected", []))
    first = plan["pregrasps"][0] if plan.get("pregrasps") else None
    head = f"{len(plan.get('pregrasps', []))} pre-grasps"
    if first:
        head += f"; first on box {first['box']} face {first['face']}"
    removed = ", ".join(f"{name} {count}" for name, count in counts.most_common(top))
    return f"{head}; removed: {removed}" if removed else head


def decode(payload: bytes):
    """The MarkerArray of ``payload`` (rosbags), for clients and tests."""
    return _store().deserialize_cdr(payload, MARKER_ARRAY)
