"""What arrives at ``POST /plan``, turned into points and plan options.

Each decoder takes the body bytes and returns an ``(N, 3)`` float array; formats are parsed with
the libraries made for them (numpy's ``.npy`` reader, pypcd4 for PCD, plyfile for PLY), never by
hand. Anything malformed raises :class:`~boxgrasp.errors.InputError` naming what is wrong.
Options of binary bodies come as query parameters, vectors written ``x,y,z`` and nested fields
with dots (``hand.max_opening=0.1``, ``filters.visibility.enabled=false``).
"""

from __future__ import annotations

import io
from collections.abc import Iterable

import numpy as np
from pydantic import ValidationError

from boxgrasp.errors import InputError
from boxgrasp.plan import parse_request
from boxgrasp.schema import PlanRequest

JSON = "application/json"
OCTET = "application/octet-stream"
NPY = "application/x-npy"
PCD = ("application/pcd", "application/x-pcd", "text/x-pcd")
PLY = ("application/ply", "application/x-ply", "model/ply", "text/ply")
MULTIPART = "multipart/form-data"
MEDIA_TYPES = (JSON, OCTET, NPY, *PCD, *PLY, MULTIPART)


def media_type(header: str | None) -> str:
    return (header or "").split(";")[0].strip().lower()


def from_json(body: bytes) -> tuple[np.ndarray, dict]:
    """A JSON :class:`PlanRequest` → its points and the remaining options."""
    try:
        request = PlanRequest.model_validate_json(body)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "body"
        message = first["msg"]
        if first["type"] == "json_invalid":
            where, message = "body", f"the body is not valid JSON: {first['msg']}"
        raise InputError(f"{where}: {message}", field=where, code="invalid") from None
    points = request.require_cloud()
    options = request.model_dump(exclude={"points", "points_b64"}, exclude_unset=True)
    return points, options


def from_float32(body: bytes) -> np.ndarray:
    if len(body) % 12:
        raise InputError(f"the body holds {len(body)} bytes, not a whole number of "
                         "little-endian float32 xyz triples (12 bytes each)", field="body",
                         code="bad_encoding")
    return np.frombuffer(body, dtype="<f4").reshape(-1, 3)


def from_npy(body: bytes) -> np.ndarray:
    try:
        array = np.load(io.BytesIO(body), allow_pickle=False)
    except (ValueError, OSError, EOFError) as error:
        raise InputError(f"the body is not a .npy array: {error}", field="body",
                         code="bad_encoding") from None
    if array.dtype.names:  # a structured array with x, y, z fields
        return _xyz_fields(array, array.dtype.names)
    if array.ndim not in (2, 3) or array.shape[-1] < 3 or not np.issubdtype(array.dtype,
                                                                            np.number):
        raise InputError(f"the .npy array must be numeric (N, 3), or (H, W, 3) organized, got "
                         f"{array.dtype} {array.shape}", field="body", code="bad_shape")
    return array[..., :3]


def from_pcd(body: bytes) -> np.ndarray:
    from pypcd4 import PointCloud

    try:
        cloud = PointCloud.from_fileobj(io.BytesIO(body))
        fields = cloud.fields
        missing = [f for f in "xyz" if f not in fields]
        if missing:
            raise InputError(f"the PCD has fields {list(fields)}, no {', '.join(missing)}",
                             field="body", code="bad_encoding")
        return _organized(cloud.numpy(("x", "y", "z")), cloud.metadata.height,
                          cloud.metadata.width)
    except InputError:
        raise
    except Exception as error:  # noqa: BLE001 - pypcd4 raises many kinds on bad input
        raise InputError(f"the body is not a readable PCD file: {_short(error)}",
                         field="body", code="bad_encoding") from None


def from_ply(body: bytes) -> np.ndarray:
    from plyfile import PlyData

    try:
        data = PlyData.read(io.BytesIO(body))
        vertex = data["vertex"]
    except KeyError:
        raise InputError("the PLY file has no vertex element", field="body",
                         code="bad_encoding") from None
    except Exception as error:  # noqa: BLE001 - plyfile raises many kinds on bad input
        raise InputError(f"the body is not a readable PLY file: {_short(error)}",
                         field="body", code="bad_encoding") from None
    return _xyz_fields(vertex.data, vertex.data.dtype.names)


def _organized(points: np.ndarray, height: int, width: int) -> np.ndarray:
    """``points (N, 3)`` of a cloud ``height`` rows of ``width``: ``(height, width, 3)`` when it
    is organized (an image's pixels: the planner keeps the grid), as they are otherwise."""
    if height > 1 and height * width == len(points):
        return points.reshape(height, width, 3)
    return points


def _xyz_fields(array: np.ndarray, names: Iterable[str]) -> np.ndarray:
    missing = [f for f in "xyz" if f not in names]
    if missing:
        raise InputError(f"the cloud has fields {list(names)}, no {', '.join(missing)}",
                         field="body", code="bad_encoding")
    # float32 stays float32 (what cameras and the depth path give), anything else is float64.
    kind = np.result_type(*(array.dtype.fields[f][0] for f in "xyz"))
    dtype = np.float32 if kind == np.float32 else np.float64
    return np.stack([np.asarray(array[f], dtype=dtype) for f in "xyz"], axis=1)


def _short(error: Exception) -> str:
    text = str(error).strip().splitlines()
    return (text[0] if text else type(error).__name__)[:200]


def decode_body(kind: str, body: bytes) -> np.ndarray:
    """Points from a binary body of media type ``kind``."""
    if kind == OCTET:
        return from_float32(body)
    if kind == NPY:
        return from_npy(body)
    if kind in PCD:
        return from_pcd(body)
    if kind in PLY:
        return from_ply(body)
    raise ValueError(kind)


def options_from_query(items: Iterable[tuple[str, str]]) -> dict:
    """Query parameters → nested plan options: ``a.b=1`` → ``{"a": {"b": "1"}}``; a value with
    commas is a vector. The result is validated here, so a bad option is a 422 before any work."""
    options: dict = {}
    for key, value in items:
        target = options
        *parents, leaf = key.split(".")
        for part in parents:
            target = target.setdefault(part, {})
            if not isinstance(target, dict):
                raise InputError(f"{key}: {part} is not an object", field=key, code="invalid")
        if "," in value:
            try:
                target[leaf] = [float(v) for v in value.split(",")]
            except ValueError:
                raise InputError(f"{key}: expected numbers x,y,z, got {value!r}", field=key,
                                 code="invalid") from None
        else:
            target[leaf] = value
    return parse_request(options).model_dump(exclude_unset=True)


#: PointField datatypes (sensor_msgs/msg/PointField) as numpy types.
_POINT_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def from_pointcloud2_cdr(payload: bytes) -> np.ndarray:
    """A ``sensor_msgs/msg/PointCloud2`` as rmw_zenoh publishes it (CDR, decoded with rosbags)
    → its x, y, z fields as ``(N, 3)``."""
    try:
        message = _typestore().deserialize_cdr(payload, POINTCLOUD2)
    except Exception as error:  # noqa: BLE001 - rosbags raises many kinds on bad bytes
        raise InputError(f"the payload is not a CDR {POINTCLOUD2}: {_short(error)}",
                         field="payload", code="bad_encoding") from None
    fields = {f.name: f for f in message.fields}
    missing = [f for f in "xyz" if f not in fields]
    if missing:
        raise InputError(f"the PointCloud2 has fields {list(fields)}, no {', '.join(missing)}",
                         field="payload", code="bad_encoding")
    order = ">" if message.is_bigendian else "<"
    try:
        dtype = np.dtype({
            "names": list("xyz"),
            "formats": [order + _POINT_FIELD_TYPES[fields[f].datatype] for f in "xyz"],
            "offsets": [fields[f].offset for f in "xyz"],
            "itemsize": message.point_step,
        })
        count = message.width * message.height
        cloud = np.frombuffer(np.asarray(message.data, dtype=np.uint8).tobytes(), dtype=dtype,
                              count=count)
    except (KeyError, ValueError, TypeError) as error:
        raise InputError(f"the PointCloud2 layout is inconsistent: {_short(error)}",
                         field="payload", code="bad_encoding") from None
    return _organized(_xyz_fields(cloud, cloud.dtype.names), message.height, message.width)


def pointcloud2_cdr(points: np.ndarray, frame_id: str = "camera") -> bytes:
    """Encode ``points`` — ``(N, 3)``, or ``(H, W, 3)`` organized (NaN where nothing was seen)
    — as a CDR PointCloud2 (float32 x, y, z), with rosbags: for clients and tests that stand
    in for a ROS 2 node."""
    store = _typestore()
    types = store.types
    field = types["sensor_msgs/msg/PointField"]
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=frame_id)
    data = np.ascontiguousarray(points, dtype="<f4")
    height, width = data.shape[:2] if data.ndim == 3 else (1, len(data))
    message = types[POINTCLOUD2](
        header=header, height=height, width=width,
        fields=[field(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")],
        is_bigendian=False, point_step=12, row_step=12 * width,
        data=data.view(np.uint8).ravel(), is_dense=bool(np.isfinite(data).all()))
    return bytes(store.serialize_cdr(message, POINTCLOUD2))


#: The parts of a ``multipart/form-data`` plan request.
IMAGE_PARTS = ("left", "right", "depth")


def decode_image(name: str, data: bytes) -> np.ndarray:
    """A PNG or JPEG (8-bit grey or colour; 16-bit PNG for depth) → an array, RGB order."""
    import cv2

    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"{name} is not a readable PNG or JPEG image", field=name,
                         code="bad_encoding")
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    elif image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    return image


async def from_multipart(headers, body: bytes) -> tuple[dict, dict, dict]:
    """``left``/``right`` or ``depth`` image parts, ``calibration`` and ``request`` JSON parts
    → (images as bytes, calibration, options). The images are decoded by the worker."""
    import json

    from starlette.formparsers import MultiPartException, MultiPartParser

    async def stream():
        yield body

    try:
        form = await MultiPartParser(headers, stream(), max_files=4, max_fields=8,
                                     max_part_size=1 << 20).parse()
    except MultiPartException as error:
        raise InputError(f"the multipart body is malformed: {error}", field="body",
                         code="bad_encoding") from None
    images = {}
    for name in IMAGE_PARTS:
        part = form.get(name)
        if part is not None:
            images[name] = await part.read() if hasattr(part, "read") else part.encode()
    if "depth" not in images and not {"left", "right"} <= set(images):
        raise InputError("send parts left and right (a stereo pair) or depth, with "
                         "calibration", field="left", code="missing")

    async def json_part(name: str) -> dict:
        part = form.get(name)
        if part is None:
            return {}
        text = await part.read() if hasattr(part, "read") else part
        try:
            value = json.loads(text)
        except ValueError as error:
            raise InputError(f"{name} is not JSON: {error}", field=name,
                             code="bad_encoding") from None
        if not isinstance(value, dict):
            raise InputError(f"{name} must be a JSON object", field=name, code="bad_type")
        return value

    calibration = await json_part("calibration")
    if not calibration:
        raise InputError("the calibration part is missing", field="calibration",
                         code="missing")
    options = parse_request(await json_part("request")).model_dump(exclude_unset=True)
    return images, calibration, options


def from_json_images(payload: bytes) -> tuple[dict, dict, dict]:
    """``{"images": {"left", "right"} | {"depth"} (base64 PNG/JPEG), "calibration": {…},
    "request": {…}}`` → (encoded images, calibration, options), as :func:`from_multipart`."""
    import base64
    import binascii
    import json

    try:
        message = json.loads(payload)
    except ValueError as error:
        raise InputError(f"the payload is not JSON: {error}", field="payload",
                         code="bad_encoding") from None
    images = message.get("images")
    if not isinstance(images, dict) or not (
            "depth" in images or {"left", "right"} <= set(images)):
        raise InputError("images must hold left and right, or depth (base64 PNG/JPEG)",
                         field="images", code="missing")
    encoded = {}
    for name in IMAGE_PARTS:
        if name in images:
            try:
                encoded[name] = base64.b64decode(images[name], validate=True)
            except (binascii.Error, ValueError, TypeError):
                raise InputError(f"images.{name} is not base64", field=f"images.{name}",
                                 code="bad_encoding") from None
    calibration = message.get("calibration")
    if not isinstance(calibration, dict):
        raise InputError("the calibration object is missing", field="calibration",
                         code="missing")
    request = message.get("request") or {}
    if not isinstance(request, dict):
        raise InputError("request must be a JSON object", field="request", code="bad_type")
    return encoded, calibration, parse_request(request).model_dump(exclude_unset=True)
