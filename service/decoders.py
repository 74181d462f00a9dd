"""What arrives at ``POST /plan`` (or the zenoh queryable), turned into points and options, in
two halves so that no request stalls another:

* :func:`admit`, on the event loop, reads only what a body declares — its size, the points a
  binary format's header announces (float32 length, ``.npy`` shape, PCD ``POINTS`` and its
  compressed sizes, PLY ``element vertex``), the points a JSON body can hold (its brackets),
  the pixels an image's header says (Pillow reads the header, not the image) — and refuses what
  is over the limits (413) or malformed (422) before anything is parsed;
* :func:`decode`, in a planner process, parses: a JSON PlanRequest's points with simdjson
  straight into a float array (numeric JSON nearly as fast as binary), any other JSON with
  orjson, ``.npy`` with numpy's reader, PCD with pypcd4,
  PLY's header with plyfile and its vertices with numpy, ROS 2 PointCloud2 (CDR) with rosbags,
  PNG/JPEG with OpenCV; the options of binary bodies are query parameters (vectors ``x,y,z``,
  nested fields with dots: ``hand.max_opening=0.1``).

Anything malformed raises :class:`~boxgrasp.errors.InputError` naming what is wrong and the
limit (``status`` 413 for what is too large); no library's internals reach the caller.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import io
import struct
import threading
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from boxgrasp.compiled import compiled
from boxgrasp.errors import InputError
from boxgrasp.plan import parse_request

JSON = "application/json"
OCTET = "application/octet-stream"
NPY = "application/x-npy"
PCD = ("application/pcd", "application/x-pcd", "text/x-pcd")
PLY = ("application/ply", "application/x-ply", "model/ply", "text/ply")
CDR = ("application/cdr", "application/x-cdr")
MULTIPART = "multipart/form-data"
MEDIA_TYPES = (JSON, OCTET, NPY, *PCD, *PLY, MULTIPART)
#: The parts of a ``multipart/form-data`` plan request.
IMAGE_PARTS = ("left", "right", "depth")
#: JSON nested deeper than this is refused (no request needs more than a few levels).
MAX_JSON_DEPTH = 32


@dataclass(frozen=True)
class Limits:
    """What one request may carry: points, image pixels (each image)."""

    max_points: int
    max_image_pixels: int


def media_type(header: str | None) -> str:
    return (header or "").split(";")[0].strip().lower()


def too_large(what: str, count: int, limit: int, field: str = "body") -> InputError:
    return InputError(f"{what}: {count} exceed the limit of {limit}", field=field,
                      code="too_large", status=413)


def _short(error: Exception) -> str:
    """The first line of a library's error, without its internals (paths, reprs)."""
    text = str(error).strip().splitlines()
    return (text[0] if text else type(error).__name__)[:200]


# --- on the event loop: what the body declares ----------------------------------------------

def admit(kind: str, body: bytes, limits: Limits) -> int:
    """The points ``body`` of media type ``kind`` declares (an upper bound for JSON), checked
    against ``limits`` before it is parsed; :class:`InputError` (413, 422) otherwise."""
    if kind == OCTET:
        count = _float32_count(body)
    elif kind == NPY:
        count = _npy_header(body)[0]
    elif kind in PCD:
        count = _pcd_header(body, limits)[1]
    elif kind in PLY:
        count = _ply_header(body)[1].count
    elif kind in CDR:
        count = len(body) // 12  # 12 bytes a point at least (rosbags decodes the rest)
    elif kind == JSON:
        # Every point is a bracketed triple; base64 points are 16 characters each.
        count = max(body.count(b"["), len(body) // 16 if b"points_b64" in body else 0)
    else:
        raise ValueError(kind)
    if count > limits.max_points + 2:
        raise too_large("the points it holds", count, limits.max_points, "points")
    return count


def _float32_count(body: bytes) -> int:
    if len(body) % 12:
        raise InputError(f"the body holds {len(body)} bytes, not a whole number of "
                         "little-endian float32 xyz triples (12 bytes each)", field="body",
                         code="bad_encoding")
    return len(body) // 12


def _npy_header(body: bytes) -> tuple[int, np.dtype, tuple, int]:
    """Points, dtype, shape and data offset of a ``.npy`` body, from its header only."""
    from numpy.lib import format as npy

    stream = io.BytesIO(body)
    try:
        major, _ = npy.read_magic(stream)
        reader = npy.read_array_header_1_0 if major == 1 else npy.read_array_header_2_0
        shape, fortran, dtype = reader(stream, max_header_size=10_000)
    except Exception as error:  # noqa: BLE001 - numpy raises several kinds on a bad header
        raise InputError(f"the body is not a .npy array: {_short(error)}", field="body",
                         code="bad_encoding") from None
    if fortran:
        raise InputError("the .npy array is in Fortran order; send it C-ordered",
                         field="body", code="bad_encoding")
    if dtype.names:  # a structured array with x, y, z fields
        missing = [f for f in "xyz" if f not in dtype.names]
        if missing:
            raise InputError(f"the .npy array has fields {list(dtype.names)}, no "
                             f"{', '.join(missing)}", field="body", code="bad_encoding")
        for name in "xyz":
            field = dtype.fields[name][0]
            if field.shape or field.kind not in "fiu":
                raise InputError(f"the .npy field {name} is {field}, not a number",
                                 field="body", code="bad_encoding")
        count = int(np.prod(shape, dtype=np.float64))
    else:
        if dtype.kind not in "fiu" or dtype.subdtype is not None or len(shape) not in (2, 3) \
                or shape[-1] < 3:
            raise InputError(f"the .npy array must be numbers (N, 3), or (H, W, 3) organized, "
                             f"got {dtype} {shape}", field="body", code="bad_shape")
        count = int(np.prod(shape[:-1], dtype=np.float64))
    size = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
    # A dimension no body this long could fill is a forged header even where another is 0
    # (an "empty" (0, 2**40, 2**40) array overflows numpy's own size check).
    if stream.tell() + size > len(body) or max(shape, default=0) * dtype.itemsize > len(body):
        raise InputError(f"the .npy header says {shape} of {dtype} ({size} bytes) but the body "
                         f"holds {len(body) - stream.tell()}", field="body", code="bad_encoding")
    return count, dtype, shape, stream.tell()


def _pcd_header(body: bytes, limits: Limits):
    """pypcd4's metadata of a PCD body, its points, and the offset of its data."""
    from pypcd4.pypcd4 import MetaData

    lines, offset = [], 0
    stream = io.BytesIO(body)
    try:
        for raw in stream:
            offset += len(raw)
            line = raw.decode("ascii").strip()
            if not line or line.startswith("#"):
                continue
            lines.append(line)
            if line.startswith("DATA") or len(lines) >= 10:
                break
        metadata = MetaData.parse_header(lines)
    except Exception as error:  # noqa: BLE001 - pypcd4 and pydantic raise many kinds
        raise InputError(f"the body is not a readable PCD file: {_short(error)}",
                         field="body", code="bad_encoding") from None
    count = int(metadata.points)
    if count > limits.max_points:
        raise too_large("the points the PCD header declares", count, limits.max_points,
                        "points")
    if metadata.data.value == "binary_compressed":
        if len(body) < offset + 8:
            raise InputError("the compressed PCD has no sizes after its header", field="body",
                             code="bad_encoding")
        _, expanded = struct.unpack("<II", body[offset:offset + 8])
        point_bytes = sum(s * c for s, c in zip(metadata.size, metadata.count, strict=True))
        if expanded != count * point_bytes:
            raise InputError(f"the compressed PCD would expand to {expanded} bytes, not the "
                             f"{count} points x {point_bytes} bytes its header declares",
                             field="body", code="bad_encoding")
    return metadata, count, offset


def _ply_header(body: bytes):
    """plyfile's header of a PLY body, its vertex element (scalar x, y, z) and the offset of
    its data."""
    from plyfile import PlyData, PlyListProperty

    stream = io.BytesIO(body)
    try:
        data = PlyData._parse_header(stream)  # the header only (plyfile's own parser)
    except Exception as error:  # noqa: BLE001 - plyfile raises several kinds
        raise InputError(f"the body is not a readable PLY file: {_short(error)}",
                         field="body", code="bad_encoding") from None
    try:
        vertex = data["vertex"]
    except KeyError:
        raise InputError("the PLY file has no vertex element", field="body",
                         code="bad_encoding") from None
    names = [p.name for p in vertex.properties]
    missing = [f for f in "xyz" if f not in names]
    if missing:
        raise InputError(f"the PLY vertex has properties {names}, no {', '.join(missing)}",
                         field="body", code="bad_encoding")
    for prop in vertex.properties:
        if prop.name in "xyz" and isinstance(prop, PlyListProperty):
            raise InputError(f"the PLY vertex property {prop.name} is a list, not a number",
                             field="body", code="bad_encoding")
    if data.elements[0].name != "vertex" and not data.text:
        raise InputError("the binary PLY's first element must be vertex", field="body",
                         code="bad_encoding")
    return data, vertex, stream.tell()


# --- in the worker: the parse ---------------------------------------------------------------

@dataclass(frozen=True)
class Decoded:
    """A decoded body: ``points`` ``(N, 3)`` or ``(H, W, 3)`` (None for images), the plan
    ``options`` (validated), for images ``{"images": {name: bytes}, "calibration": {...}}``,
    and the frame the points are in where the format says (a PointCloud2's header)."""

    points: np.ndarray | None
    options: dict
    images: dict | None = None
    frame_id: str | None = None


def decode(kind: str, body: bytes, query: Iterable[tuple[str, str]] = (),
           limits: Limits | None = None) -> Decoded:
    """A body of media type ``kind``, decoded (see :class:`Decoded`)."""
    frame_id = None
    if kind == JSON:
        fast = _json_points(body)
        if fast is not None:
            points, message = fast
        else:
            message = _json(body, "body")
            if isinstance(message, dict) and "images" in message:
                options, images = _json_images(message)
                return Decoded(None, options, images)
            points = None
        points, options = _json_request(message, points)
    elif kind == MULTIPART:
        raise ValueError("multipart bodies arrive as parts (see from_parts)")
    else:
        options = options_from_query(query)
        if kind in CDR:
            points, frame_id = from_pointcloud2(body, limits)
        else:
            points = decode_body(kind, body, limits)
    if limits is not None:
        count = int(np.prod(points.shape[:-1]))
        if count > limits.max_points:
            raise too_large("points", count, limits.max_points, "points")
    return Decoded(points, options, None, frame_id)


def _json(text: bytes | str, field: str):
    """A JSON document, or :class:`InputError` naming ``field``: malformed, NaN or infinite
    numbers (not JSON), or nested past :data:`MAX_JSON_DEPTH`."""
    import orjson

    if _too_deep(text):
        raise InputError(f"{field} nests deeper than {MAX_JSON_DEPTH} levels", field=field,
                         code="bad_encoding")
    try:
        return orjson.loads(text)
    except orjson.JSONDecodeError as error:
        raise InputError(f"{field} is not valid JSON: {_short(error)}", field=field,
                         code="bad_encoding") from None


#: The bytes that are not brackets or braces (deleted before counting), and each byte's step
#: in nesting depth.
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")
_DEPTH_STEP = np.zeros(256, np.int64)
_DEPTH_STEP[[ord("["), ord("{")]] = 1
_DEPTH_STEP[[ord("]"), ord("}")]] = -1


def _too_deep(text: bytes | str) -> bool:
    """Whether brackets and braces nest past :data:`MAX_JSON_DEPTH` (counted on the bytes: a
    string's brackets are counted too, which only errs on the safe side). The bytes' own
    ``translate`` keeps the brackets alone, so numpy counts a few per point, not every byte."""
    raw = text.encode() if isinstance(text, str) else bytes(text)
    brackets = np.frombuffer(raw.translate(None, _NOT_BRACKETS), np.uint8)
    return bool(len(brackets)) and int(np.cumsum(_DEPTH_STEP[brackets]).max()) > MAX_JSON_DEPTH


#: The bytes a JSON ``points`` array of numbers may hold, and the bytes that are not its
#: punctuation (deleted to check its shape in one comparison).
_POINT_BYTES = np.zeros(256, bool)
_POINT_BYTES[list(b"0123456789+-.eE[], \t\r\n")] = True
_NOT_POINT_PUNCTUATION = bytes(b for b in range(256) if b not in b"[],")
_POINTS_KEY = b'"points"'


def _point_punctuation(n: int) -> bytes:
    """What ``[[x, y, z], ...]`` of ``n`` points leaves when the numbers and spaces are gone."""
    return b"[" + b"[,,]," * (n - 1) + b"[,,]]" if n else b"[]"


def _points_span(body: bytes, start: int) -> tuple[bytes, int] | None:
    """The bytes of the ``[[x, y, z], ...]`` array that opens at ``start`` and its number of
    points, when its punctuation has that shape: up to its first ``]]`` (what every encoder
    writes without indentation), else up to the first byte no numeric array holds."""
    close = _find_pair(body, start, ord("]"))
    if close >= 0 and (count := _point_count(span := body[start:close + 2])):
        return span, count
    allowed = _POINT_BYTES[np.frombuffer(body, np.uint8, offset=start)]
    span = body[start:start + (len(allowed) if allowed.all() else int(np.argmin(allowed)))]
    span = span.rstrip()
    span = span[:-1].rstrip() if span.endswith(b",") else span
    return (span, count) if (count := _point_count(span)) else None


def _find_pair(body: bytes, start: int, byte: int) -> int:
    """Where ``byte`` first comes twice in a row in ``body`` from ``start`` on, or -1: a
    point array's closing ``]]``. ``bytes.find`` stops at every single ``]`` of the points
    (5.7 ms through 5.5 MB); numpy compares the whole stretch at once (1.4 ms)."""
    view = np.frombuffer(body, np.uint8, offset=start)
    hits = np.flatnonzero((view[:-1] == byte) & (view[1:] == byte))
    return start + int(hits[0]) if len(hits) else -1


def _point_count(span: bytes) -> int:
    """How many ``[x, y, z]`` the punctuation of ``span`` holds; 0 if it is not that shape."""
    punctuation = span.translate(None, _NOT_POINT_PUNCTUATION)
    count = (len(punctuation) - 1) // 5
    return count if count and punctuation == _point_punctuation(count) else 0


def _json_points(body: bytes) -> tuple[np.ndarray, dict] | None:
    """The fast path for the JSON a controller sends: a PlanRequest whose ``points`` are
    ``[[x, y, z], ...]``. The array's bytes are found in the body (the one ``"points"`` key at
    the top level, then the bytes a numeric array can hold), its shape is checked on its
    punctuation, simdjson parses its numbers straight into a float64 array (exactly as orjson
    would read them, without a Python object per number) and orjson the small rest. None for
    anything else — a point that is not three numbers, escaped quotes before the points, a
    second ``points`` key, malformed or nested too deep — which then takes the general path, so a
    refusal reads the same either way."""
    key = body.find(_POINTS_KEY)
    if key < 0 or b'\\"' in body[:key]:
        return None
    # Outside strings before the key (no escaped quotes: every quote opens or closes one),
    # the key must sit in the top-level object. What follows the array orjson reads: a
    # second "points" there is refused below (the one it keeps is not the null put here).
    outside = body[:key].split(b'"')
    if len(outside) % 2 == 0:
        return None
    head = b"".join(outside[::2])
    if head.count(b"{") + head.count(b"[") - head.count(b"}") - head.count(b"]") != 1:
        return None
    start = key + len(_POINTS_KEY)
    after = body[start:start + 64].lstrip()
    if not after.startswith(b":") or not after[1:].lstrip().startswith(b"["):
        return None
    start = body.index(b"[", start)
    # Most bodies: one compiled pass reads the array's shape and its numbers (each a decimal
    # that a single rounding makes exact, as any correct reader rounds it). A number outside
    # that (17 digits, a large exponent) leaves it to simdjson; a shape that is not
    # [[x, y, z], ...] to the general path.
    status, end, flat = _triples(np.frombuffer(body, np.uint8), start)
    if status == _NOT_TRIPLES:
        return None
    count = len(flat) // 3  # the loop read the shape itself
    if status == _SLOW_NUMBER:
        found = _points_span(body, start)
        if found is None:
            return None
        span, count = found
        end = start + len(span)
        try:
            flat = _parse_numbers(span)
        except (ValueError, TypeError):  # not JSON, not numbers, too large a number
            return None
    try:  # the rest, read as the general path reads a body; a refusal is left to that path
        message = _json(body[:start] + b"null" + body[end:], "body")
    except InputError:
        return None
    if (not isinstance(message, dict) or "points" not in message or message["points"] is not None
            or "images" in message or len(flat) != 3 * count):
        return None
    del message["points"]
    return flat.reshape(count, 3), message


#: :func:`_triples`' verdicts besides success (0).
_NOT_TRIPLES, _SLOW_NUMBER = 1, 2


@compiled("Tuple((i8, i8, f8[::1]))(u1[::1], i8)")
def _triples(body, start):  # pragma: no cover - compiled; see _json_points
    """Read the JSON array ``[[x, y, z], ...]`` (one point at least, JSON's white space
    anywhere) that opens at ``body[start]``: (0, the index past its ``]``, the numbers
    flattened). A number whose decimal significand is below 2^53 with a power of ten up
    to 22 is that significand times or over the power, one correctly rounded operation
    (Clinger's fast path: the double any correct reader gives); (2, ...) for a valid
    number outside that, (1, ...) for anything that is not such an array of numbers."""
    n = body.shape[0]
    out = np.empty(max(3, (n - start) * 3 // 7 + 3))
    powers = np.empty(23)
    powers[0] = 1.0
    for k in range(1, 23):
        powers[k] = powers[k - 1] * 10.0  # exact up to 1e22

    def skip(i):  # past JSON's white space from body[i]
        while i < n and (body[i] == 32 or body[i] == 9 or body[i] == 10 or body[i] == 13):
            i += 1
        return i

    i, count = start + 1, 0
    slow = False
    while True:
        i = skip(i)
        if i >= n or body[i] != 91:  # '['
            return 1, i, out[:0]
        i += 1
        for k in range(3):
            i = skip(i)
            negative = i < n and body[i] == 45  # '-'
            if negative:
                i += 1
            if i >= n or not 48 <= body[i] <= 57:
                return 1, i, out[:0]
            if body[i] == 48 and i + 1 < n and 48 <= body[i + 1] <= 57:
                return 1, i, out[:0]  # a leading zero
            significand, exponent, integer = 0, 0, True
            while i < n and 48 <= body[i] <= 57:
                if significand < (1 << 53) // 10:
                    significand = significand * 10 + (body[i] - 48)
                else:
                    slow = True
                    exponent += 1
                i += 1
            if i < n and body[i] == 46:  # '.'
                integer = False
                i += 1
                if i >= n or not 48 <= body[i] <= 57:
                    return 1, i, out[:0]
                while i < n and 48 <= body[i] <= 57:
                    if significand < (1 << 53) // 10:
                        significand = significand * 10 + (body[i] - 48)
                        exponent -= 1
                    elif body[i] != 48:
                        slow = True  # a digit that does not fit
                    i += 1
            if i < n and (body[i] == 101 or body[i] == 69):  # 'e', 'E'
                integer = False
                i += 1
                sign = 1
                if i < n and (body[i] == 43 or body[i] == 45):
                    sign = -1 if body[i] == 45 else 1
                    i += 1
                if i >= n or not 48 <= body[i] <= 57:
                    return 1, i, out[:0]
                power = 0
                while i < n and 48 <= body[i] <= 57:
                    if power < 100000:
                        power = power * 10 + (body[i] - 48)
                    i += 1
                exponent += sign * power
            if significand == 0:
                value = 0.0
            elif -22 <= exponent <= 22:
                value = (significand * powers[exponent] if exponent >= 0
                         else significand / powers[-exponent])
            else:
                slow = True
                value = 0.0
            # An integer's minus zero is the integer 0, as JSON readers give it.
            out[count] = -value if negative and not (integer and value == 0.0) else value
            count += 1
            i = skip(i)
            if i >= n or body[i] != (44 if k < 2 else 93):  # ',' between, ']' after the third
                return 1, i, out[:0]
            i += 1
        i = skip(i)
        if i < n and body[i] == 44:  # another point
            i += 1
            continue
        if i < n and body[i] == 93:  # the array's end
            return (2 if slow else 0), i + 1, out[:count].copy()
        return 1, i, out[:0]


#: One simdjson parser per thread, reused: a new one allocates its buffers for every body
#: (11.7 against 8.3 ms for the sample duck's 5.5 MB).
_PARSERS = threading.local()


def _parse_numbers(span: bytes) -> np.ndarray:
    """The numbers of the JSON array ``span``, flattened, as a float64 array of its own."""
    import simdjson

    parser = getattr(_PARSERS, "parser", None)
    if parser is None:
        parser = _PARSERS.parser = simdjson.Parser()
    try:
        document = parser.parse(span)
    except RuntimeError:  # a proxy into the parser still lives (an earlier failure's)
        parser = _PARSERS.parser = simdjson.Parser()
        document = parser.parse(span)
    # Copied out, and the proxy let go, before the parser reads the next body.
    flat = np.frombuffer(document.as_buffer(of_type="d"), np.float64).copy()
    del document
    return flat


def _json_request(message, points: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """A PlanRequest's points as a float array (numeric JSON is not validated number by
    number: the planner's door checks the array) and its other fields validated by
    pydantic; ``points`` when the fast path parsed them already."""
    if not isinstance(message, dict):
        raise InputError("the body must be a JSON object (a PlanRequest)", field="body",
                         code="bad_type")
    if points is None:
        points = message.pop("points", None)
    request = parse_request(message)
    options = request.model_dump(exclude={"points_b64"}, exclude_unset=True)
    if points is None:
        return request.require_cloud(), options
    if request.points_b64 is not None:
        raise InputError("give either points or points_b64, not both", field="points",
                         code="invalid")
    try:
        array = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("points must be [[x, y, z], ...] numbers", field="points",
                         code="bad_type") from None
    if array.ndim != 2 or array.shape[1] != 3:
        raise InputError(f"points must be [[x, y, z], ...], got shape {array.shape}",
                         field="points", code="bad_shape")
    return array, options


def from_json(body: bytes) -> tuple[np.ndarray, dict]:
    """A JSON :class:`PlanRequest` → its points and the remaining options."""
    decoded = decode(JSON, body)
    if decoded.images is not None:
        raise InputError("images go to multipart/form-data or the zenoh images payload",
                         field="images", code="invalid")
    return decoded.points, decoded.options


def from_float32(body: bytes) -> np.ndarray:
    _float32_count(body)
    return np.frombuffer(body, dtype="<f4").reshape(-1, 3)


def from_npy(body: bytes) -> np.ndarray:
    _, dtype, shape, offset = _npy_header(body)
    array = np.frombuffer(body, dtype=dtype, count=int(np.prod(shape)), offset=offset)
    array = array.reshape(shape)
    if dtype.names:
        return _xyz_fields(array, dtype.names)
    return array[..., :3]


def from_pcd(body: bytes, limits: Limits | None = None) -> np.ndarray:
    from pypcd4.pypcd4 import PointCloud, _parse_pc_data

    metadata, _, offset = _pcd_header(body, limits or Limits(1 << 62, 1 << 62))
    missing = [f for f in "xyz" if f not in metadata.fields]
    if missing:
        raise InputError(f"the PCD has fields {list(metadata.fields)}, no {', '.join(missing)}",
                         field="body", code="bad_encoding")
    try:
        stream = io.BytesIO(body)
        stream.seek(offset)
        cloud = PointCloud(metadata, _parse_pc_data(stream, metadata))
        points = cloud.numpy(("x", "y", "z"))
    except Exception as error:  # noqa: BLE001 - pypcd4 raises many kinds on bad data
        raise InputError(f"the body is not a readable PCD file: {_short(error)}",
                         field="body", code="bad_encoding") from None
    return _organized(points, metadata.height, metadata.width)


def from_ply(body: bytes) -> np.ndarray:
    data, vertex, offset = _ply_header(body)
    if data.text:
        lines = body[offset:].split(b"\n", vertex.count)[:vertex.count]
        names = [p.name for p in vertex.properties]
        try:
            values = np.loadtxt(lines, dtype=np.float64, usecols=[names.index(f) for f in "xyz"],
                                ndmin=2)
        except ValueError as error:
            raise InputError(f"the PLY's vertices are not numbers: {_short(error)}",
                             field="body", code="bad_encoding") from None
        if len(values) != vertex.count:
            raise InputError(f"the PLY declares {vertex.count} vertices but holds "
                             f"{len(values)}", field="body", code="bad_encoding")
        return values
    dtype = vertex.dtype(data.byte_order)
    if offset + vertex.count * dtype.itemsize > len(body):
        raise InputError(f"the PLY declares {vertex.count} vertices of {dtype.itemsize} bytes "
                         f"but holds {len(body) - offset} bytes", field="body",
                         code="bad_encoding")
    array = np.frombuffer(body, dtype=dtype, count=vertex.count, offset=offset)
    return _xyz_fields(array, dtype.names)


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
    return np.stack([np.asarray(array[f], dtype=dtype) for f in "xyz"], axis=-1)


def decode_body(kind: str, body: bytes, limits: Limits | None = None) -> np.ndarray:
    """Points from a binary body of media type ``kind``."""
    if kind == OCTET:
        return from_float32(body)
    if kind == NPY:
        return from_npy(body)
    if kind in PCD:
        return from_pcd(body, limits)
    if kind in PLY:
        return from_ply(body)
    if kind in CDR:
        return from_pointcloud2_cdr(body, limits)
    raise ValueError(kind)


def options_from_query(items: Iterable[tuple[str, str]]) -> dict:
    """Query parameters → nested plan options: ``a.b=1`` → ``{"a": {"b": "1"}}``; a value with
    commas is a vector. The result is validated here, so a bad option is a 422 before any work."""
    options: dict = {}
    for key, value in items:
        target = options
        *parents, leaf = key.split(".")
        if len(parents) > MAX_JSON_DEPTH:
            raise InputError(f"{key[:80]}: nested deeper than {MAX_JSON_DEPTH}", field="query",
                             code="invalid")
        for part in parents:
            target = target.setdefault(part, {})
            if not isinstance(target, dict):
                raise InputError(f"{key}: {part} is not an object", field=key, code="invalid")
        if "," in value:
            try:
                target[leaf] = [float(v) for v in value.split(",")]
            except ValueError:
                raise InputError(f"{key}: expected numbers x,y,z, got {value[:80]!r}",
                                 field=key, code="invalid") from None
        else:
            target[leaf] = value
    return parse_request(options).model_dump(exclude_unset=True)


#: PointField datatypes (sensor_msgs/msg/PointField) as numpy types.
_POINT_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def from_pointcloud2_cdr(payload: bytes, limits: Limits | None = None) -> np.ndarray:
    """A ``sensor_msgs/msg/PointCloud2`` as rmw_zenoh publishes it (CDR, decoded with rosbags)
    → its x, y, z fields: ``(N, 3)``, or ``(H, W, 3)`` for an organized cloud. Its declared
    size (width × height, row and point steps, field offsets) is checked against its data and
    the limits before the points are read."""
    return from_pointcloud2(payload, limits)[0]


def from_pointcloud2(payload: bytes, limits: Limits | None = None) -> tuple[np.ndarray, str]:
    """:func:`from_pointcloud2_cdr` and the cloud's ``header.frame_id``."""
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
    count = int(message.width) * int(message.height)
    if limits is not None and count > limits.max_points:
        raise too_large("the points the PointCloud2 declares (width x height)", count,
                        limits.max_points, "payload")
    data = np.asarray(message.data, dtype=np.uint8)
    step = int(message.point_step)
    bad = [f for f in "xyz" if fields[f].datatype not in _POINT_FIELD_TYPES
           or fields[f].offset + np.dtype(_POINT_FIELD_TYPES[fields[f].datatype]).itemsize
           > step]
    if bad or step < 1 or int(message.row_step) < step * int(message.width) \
            or len(data) < int(message.row_step) * int(message.height):
        raise InputError(f"the PointCloud2's layout does not fit its data (width "
                         f"{message.width}, height {message.height}, point step {step}, row "
                         f"step {message.row_step}, {len(data)} bytes)", field="payload",
                         code="bad_encoding")
    order = ">" if message.is_bigendian else "<"
    rows = data[: int(message.row_step) * int(message.height)].reshape(int(message.height), -1)
    packed = np.ascontiguousarray(rows[:, : step * int(message.width)]).reshape(-1)
    dtype = np.dtype({
        "names": list("xyz"),
        "formats": [order + _POINT_FIELD_TYPES[fields[f].datatype] for f in "xyz"],
        "offsets": [fields[f].offset for f in "xyz"],
        "itemsize": step,
    })
    cloud = np.frombuffer(packed.tobytes(), dtype=dtype, count=count)
    return (_organized(_xyz_fields(cloud, cloud.dtype.names), message.height, message.width),
            str(message.header.frame_id))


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


# --- images -----------------------------------------------------------------------------------

def admit_image(name: str, data: bytes, limits: Limits) -> tuple[int, int]:
    """The width and height a PNG or JPEG declares (Pillow reads the header only), within
    ``limits``; :class:`InputError` otherwise."""
    from PIL import Image, UnidentifiedImageError

    Image.MAX_IMAGE_PIXELS = None  # the limit is ours (below), on the header alone
    try:
        # Only the two formats taken: Pillow then neither tries nor imports its other
        # decoders (a first unknown image made it load them all, ~30 ms on the event loop).
        with Image.open(io.BytesIO(data), formats=("PNG", "JPEG")) as image:
            width, height = image.size
    except (UnidentifiedImageError, OSError, ValueError):
        raise InputError(f"{name} is not a readable PNG or JPEG image", field=name,
                         code="bad_encoding") from None
    if width * height > limits.max_image_pixels:
        raise too_large(f"{name}'s pixels ({width}x{height})", width * height,
                        limits.max_image_pixels, name)
    return width, height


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


#: The bytes of a multipart body split between two turns of the event loop.
MULTIPART_CHUNK = 1 << 18


async def multipart_parts(headers, body: bytes) -> dict[str, bytes]:
    """The parts of a ``multipart/form-data`` body (starlette's parser, on the already read
    and bounded body): ``left``/``right`` or ``depth`` images, ``calibration`` and
    ``request`` (JSON text, parsed in the worker)."""
    from starlette.formparsers import MultiPartException, MultiPartParser

    async def stream():
        # In chunks, each followed by a turn of the event loop: a big body is split without
        # holding up /healthz or another request meanwhile.
        view = memoryview(body)
        for start in range(0, len(view), MULTIPART_CHUNK):
            yield bytes(view[start:start + MULTIPART_CHUNK])
            await asyncio.sleep(0)

    try:
        form = await MultiPartParser(headers, stream(), max_files=4, max_fields=8,
                                     max_part_size=1 << 20).parse()
    except MultiPartException as error:
        raise InputError(f"the multipart body is malformed: {error}", field="body",
                         code="bad_encoding") from None
    parts = {}
    for name in (*IMAGE_PARTS, "calibration", "request"):
        part = form.get(name)
        if part is not None:
            parts[name] = await part.read() if hasattr(part, "read") else part.encode()
    if "depth" not in parts and not {"left", "right"} <= set(parts):
        raise InputError("send parts left and right (a stereo pair) or depth, with "
                         "calibration", field="left", code="missing")
    if "calibration" not in parts:
        raise InputError("the calibration part is missing", field="calibration",
                         code="missing")
    return parts


def from_parts(parts: dict[str, bytes]) -> tuple[dict, dict, dict]:
    """Multipart parts → (encoded images, calibration, options), in the worker."""
    def json_part(name: str) -> dict:
        if name not in parts:
            return {}
        value = _json(parts[name], name)
        if not isinstance(value, dict):
            raise InputError(f"{name} must be a JSON object", field=name, code="bad_type")
        return value

    images = {name: parts[name] for name in IMAGE_PARTS if name in parts}
    calibration = json_part("calibration")
    options = parse_request(json_part("request")).model_dump(exclude_unset=True)
    return images, calibration, options


def _json_images(message: dict) -> tuple[dict, dict]:
    """``{"images": {"left", "right"} | {"depth"} (base64 PNG/JPEG), "calibration": {…},
    "request": {…}}`` (the zenoh images payload) → (options, {"images", "calibration"})."""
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
    options = parse_request(request).model_dump(exclude_unset=True)
    return options, {"images": encoded, "calibration": calibration}
