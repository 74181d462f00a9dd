"""The decoders against arbitrary bytes (hypothesis): whatever arrives, the answer is points
or an InputError naming the field — never another exception, never an allocation the body
did not pay for."""

import io

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from boxgrasp.errors import InputError
from service import decoders

LIMITS = decoders.Limits(max_points=100_000, max_image_pixels=4_000_000)
KINDS = (decoders.JSON, decoders.OCTET, decoders.NPY, decoders.PCD[0], decoders.PLY[0],
         decoders.CDR[0])
HEADERS = {
    decoders.NPY: b"\x93NUMPY\x01\x00",
    decoders.PCD[0]: b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n",
    decoders.PLY[0]: b"ply\nformat binary_little_endian 1.0\nelement vertex ",
    decoders.JSON: b'{"points": [[',
}


def survives(kind: str, body: bytes) -> None:
    try:
        decoders.admit(kind, body, LIMITS)
        points = decoders.decode(kind, body, (), LIMITS).points
    except InputError as error:
        assert error.field and error.status in (413, 422)
        return
    assert points.shape[-1] == 3 and points.size <= 3 * LIMITS.max_points


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(KINDS), st.binary(max_size=400))
def test_random_bytes_of_any_kind(kind, body):
    survives(kind, body)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(list(HEADERS)), st.binary(max_size=300))
def test_a_plausible_header_then_anything(kind, tail):
    survives(kind, HEADERS[kind] + tail)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=2**40), min_size=1, max_size=3),
       st.sampled_from(["<f4", "<f8", "|u1", "<i8", "|S4", "|O"]))
def test_npy_headers_of_any_shape_and_type(shape, dtype):
    text = repr({"descr": dtype, "fortran_order": False, "shape": tuple(shape)}).encode()
    text += b" " * (63 - (10 + len(text)) % 64) + b"\n"
    import struct

    survives(decoders.NPY, b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text
             + bytes(48))


def test_every_format_decodes_its_own_encoding():
    cloud = np.random.default_rng(0).normal(size=(500, 3)).astype(np.float32)
    buffer = io.BytesIO()
    np.save(buffer, cloud)
    for kind, body in ((decoders.OCTET, cloud.tobytes()), (decoders.NPY, buffer.getvalue()),
                       (decoders.CDR[0], decoders.pointcloud2_cdr(cloud))):
        assert decoders.admit(kind, body, LIMITS) >= len(cloud) - 2
        decoded = decoders.decode(kind, body, [("up", "0,0,1")], LIMITS)
        assert np.allclose(decoded.points, cloud) and decoded.options == {"up": [0.0, 0.0, 1.0]}
        assert decoded.images is None
        assert decoded.frame_id == ("camera" if kind == decoders.CDR[0] else None)


def test_an_organized_pcd_keeps_its_pixel_grid():
    """A PCD of HEIGHT > 1 with NaN holes (a depth camera's organized cloud) comes out as its
    (H, W, 3) grid, holes in place, so the planner takes it as one view with pixels."""
    from boxgrasp.scene import from_points

    rng = np.random.default_rng(1)
    grid = rng.normal(size=(6, 8, 3)).astype(np.float32)
    grid[rng.random((6, 8)) < 0.25] = np.nan
    rows = "\n".join(" ".join("nan" if np.isnan(v) else f"{v:.6f}" for v in p)
                     for p in grid.reshape(-1, 3))
    body = ("VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 8\n"
            "HEIGHT 6\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 48\nDATA ascii\n" + rows + "\n").encode()
    points = decoders.decode_body("application/pcd", body)
    assert points.shape == (6, 8, 3)
    assert np.array_equal(np.isnan(points), np.isnan(grid))
    assert np.allclose(points[~np.isnan(grid)], grid[~np.isnan(grid)], atol=1e-6)
    view = from_points(points)
    assert view.organized and view.shape == (6, 8)
    assert view.nonfinite == int(np.isnan(grid[..., 0]).sum())


def test_an_empty_npy_with_enormous_dimensions_is_a_422():
    """Found by the header test: a zero dimension beside two of 2**40 makes an "empty" array
    whose size overflows numpy's own check."""
    import struct

    text = repr({"descr": "<f8", "fortran_order": False, "shape": (0, 2**40, 2**40)}).encode()
    text += b" " * (63 - (10 + len(text)) % 64) + b"\n"
    body = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text + bytes(48)
    with pytest.raises(InputError) as raised:
        decoders.decode(decoders.NPY, body, (), LIMITS)
    assert raised.value.field == "body" and raised.value.status == 422


def _general(body: bytes):
    """What the general (orjson) path makes of a JSON body: (points, options) or the error."""
    try:
        message = decoders._json(body, "body")
        return decoders._json_request(message)
    except InputError as error:
        return error.field, error.code, str(error)


def test_json_points_take_the_fast_path_and_read_as_the_general_one():
    """A PlanRequest's numbers in every JSON spelling (integers, exponents, 17 digits, minus
    zero, spaces) come out of simdjson bit for bit as orjson reads them, other fields the same."""
    import json

    rng = np.random.default_rng(2)
    floats = rng.normal(size=(300, 3)) * 10.0 ** rng.integers(-9, 9, size=(300, 3))
    floats[0] = (-0.0, 0.0, 1e-300)
    cases = [json.dumps({"points": floats.tolist(), "up": [0, 0, 1], "hand": {"max_opening": 0.08},
                         "task": "pick"}).encode(),
             json.dumps({"points": np.round(floats, 5).tolist()}, indent=2).encode(),
             b'{ "points" : [ [1, 2, 3] , [4E2, -5e-1, 6.25] ], "max_results": 3 }']
    for body in cases:
        fast = decoders._json_points(body)
        assert fast is not None
        points, options = decoders._json_request(fast[1], fast[0])
        reference, reference_options = _general(body)
        assert points.dtype == np.float64 and points.shape == reference.shape
        assert np.array_equal(points.view(np.int64), reference.view(np.int64))
        assert options == reference_options


def test_json_numbers_read_in_one_pass_are_the_doubles_orjson_reads():
    """The compiled reader of ``[[x, y, z], ...]`` against orjson, bit for bit, on decimals a
    controller writes (up to 15 significant digits, powers of ten within 22, in every JSON
    spelling: integers, fractions, exponents with and without sign, minus zero); a number
    past its exact range (17 digits, 1e-300, 2^64) is left to simdjson, still bit for bit."""
    import orjson

    rng = np.random.default_rng(11)
    digits = rng.integers(0, 10 ** rng.integers(1, 16, 900), dtype=np.int64)
    spellings = []
    for k, d in enumerate(digits.tolist()):
        sign = "-" if k % 3 == 0 else ""
        point = int(rng.integers(0, 8))
        text = str(d)
        form = k % 5
        if form == 0:
            spellings.append(f"{sign}{text}")
        elif form == 1 and point < len(text):
            whole, fraction = text[:len(text) - point] or "0", text[len(text) - point:] or "0"
            spellings.append(f"{sign}{whole}.{fraction}")
        elif form == 2:
            spellings.append(f"{sign}{text}e{int(rng.integers(-12, 8))}")
        elif form == 3:
            spellings.append(f"{sign}{text[:14]}.5E+{int(rng.integers(0, 6))}")
        else:
            spellings.append(f"{sign}0.{text.zfill(int(rng.integers(len(text), 18)))}")
    spellings[:6] = ["-0", "-0.0", "0", "0e5", "1e22", "-4.5e-7"]
    body = ("{\"points\": [" + ", ".join(f"[{a},{b} , {c}]" for a, b, c in
                                          zip(*[iter(spellings)] * 3, strict=True))
            + "], \"task\": \"pick\"}").encode()
    status, _, flat = decoders._triples(np.frombuffer(body, np.uint8), body.index(b"[["))
    expected = np.asarray(orjson.loads(body)["points"], dtype=np.float64)
    assert status == 0  # every one of these on the one-pass path
    assert np.array_equal(flat.reshape(-1, 3).view(np.int64), expected.view(np.int64))
    fast = decoders._json_points(body)
    assert np.array_equal(fast[0].view(np.int64), expected.view(np.int64))
    for number in ("0.12345678901234567", "1e-300", "18446744073709551615", "123456789e30"):
        body = f'{{"points": [[1, 2, {number}]]}}'.encode()
        status, _, _ = decoders._triples(np.frombuffer(body, np.uint8), body.index(b"[["))
        assert status == 2, number  # left to simdjson
        points = decoders._json_points(body)[0]
        reference = np.asarray(orjson.loads(body)["points"], dtype=np.float64)
        assert np.array_equal(points.view(np.int64), reference.view(np.int64)), number


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(*[st.floats(allow_nan=False, allow_infinity=False, width=32)] * 3),
                min_size=1, max_size=6),
       st.integers(min_value=0, max_value=10**6), st.sampled_from(b"0123456789-+.eE[], x\""),
       st.sampled_from(["replace", "insert", "delete", "none"]))
def test_a_json_body_changed_by_one_byte_reads_as_the_general_path_reads_it(points, at, byte,
                                                                           change):
    """The compiled reader has no bounds checks of its own: any body one byte away from a
    valid one either leaves the fast path (the general path then answers) or gives exactly
    the points and options the general path gives."""
    body = bytearray(b'{"points": ' + ", ".join(f"[{x!r}, {y:.5g}, {z:e}]" for x, y, z in points)
                     .join("[]").encode() + b', "task": "pick"}')
    at %= len(body)
    if change == "replace":
        body[at] = byte
    elif change == "insert":
        body.insert(at, byte)
    elif change == "delete":
        del body[at]
    body = bytes(body)
    fast = decoders._json_points(body)
    if fast is None:
        return
    general = _general(body)
    try:
        points_fast, options = decoders._json_request(fast[1], fast[0])
    except InputError as error:  # the other fields refused: the same refusal
        assert (error.field, error.code, str(error)) == general
        return
    assert isinstance(general[0], np.ndarray), general
    assert np.array_equal(points_fast.view(np.int64), general[0].view(np.int64))
    assert options == general[1]


def test_json_points_outlive_the_next_body_and_a_refused_one():
    """The fast path reuses one simdjson parser: the points it returned must stay as they
    were while it reads the next body, one it refuses (a boolean, a number too large) too."""
    first = decoders._json_points(b'{"points": [[1, 2, 3], [4, 5, 6]]}')[0]
    for refused in (b'{"points": [[1, 2, true]]}', b'{"points": [[1, 2, 1e999]]}'):
        assert decoders._json_points(refused) is None
        second = decoders._json_points(b'{"points": [[7, 8, 9], [10, 11, 12], [13, 14, 15]]}')[0]
        assert np.array_equal(first, [[1, 2, 3], [4, 5, 6]])
        assert np.array_equal(second, [[7, 8, 9], [10, 11, 12], [13, 14, 15]])
    assert decoders._find_pair(b"[[1, 2]] ]]", 0, ord("]")) == 6
    assert decoders._find_pair(b"[[1, 2], 3]", 0, ord("]")) == -1


@pytest.mark.parametrize("body", [
    b'{"points": [[1, 2, 3], [1, 2]]}', b'{"points": [[1, 2, 3, 4], [1, 2]]}',
    b'{"points": [[1, 2, [3]]]}', b'{"points": [[1, 2, "3"]]}', b'{"points": [[1, 2, NaN]]}',
    b'{"points": [[1, 2, true]]}', b'{"points": [[1, 2, 3]],}', b'{"points": [[1, 2, 1e999]]}',
    b'{"points": [[1, 2, 3]]', b'{"points": []}', b'{"points": [[]]}', b'{"points": [1, 2, 3]}',
    b'{"points": [[1, 2, 18446744073709551616]]}', b'{"points": null, "up": [0, 0, 1]}',
    b'{"points": [[1, 2, 3]], "points": [[4, 5, 6]]}', b'[[1, 2, 3]]', b'\xff',
    b'{"points": [[1, 2, 3]], "task": "juggle"}', b'{"points": [[01, 2, 3]]}',
    b'{"points": [[1, 2, 3]], "up": [0, 0]}', b'{"points": [[1, 2, 3]], "points_b64": "AAAA"}',
    b'{"points": [[1, 2, 3]], "x": ' + b"[" * 40 + b"]" * 40 + b"}",
])
def test_json_the_fast_path_does_not_take_reads_as_before(body):
    """Anything but three numbers a point (or any other field wrong) answers as the general
    path does: the same points, or the same error naming the same field."""
    fast = decoders._json_points(body)
    expected = _general(body)
    if fast is not None:
        try:
            got = decoders._json_request(fast[1], fast[0])
        except InputError as error:
            got = (error.field, error.code, str(error))
        assert type(got[0]) is type(expected[0])
        assert (np.array_equal(got[0], expected[0]) if isinstance(got[0], np.ndarray)
                else got == expected)
    try:
        decoded = decoders.decode(decoders.JSON, body, (), LIMITS)
    except InputError as error:
        assert (error.field, error.code, str(error)) == expected
    else:
        assert np.array_equal(decoded.points, expected[0])
