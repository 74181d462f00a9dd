"""A hostile client against the real service process (issue 15): every bad input is a JSON 4xx
in under a second with the workers' memory bounded, one request never stalls another, every
request is counted, dead workers and hung-up clients cost nothing, and load is shed at once.
Every loop is bounded in count and time."""

import io
import json
import socket
import struct
import threading
import time
import zlib

import cv2
import httpx
import numpy as np
import pytest
import zenoh
from test_service_live import launch, stop

from service.decoders import pointcloud2_cdr

JSON = {"content-type": "application/json"}
BINARY = {"content-type": "application/octet-stream"}
MB = 1 << 20


@pytest.fixture(scope="module")
def server():
    running = launch(workers=2, queue_depth=4, header_timeout_s="1")
    yield running
    stop(running["process"])


def worker_peak_mb(base) -> float:
    """The largest peak resident memory (VmHWM) of the service's workers, MB."""
    peaks = []
    for pid in httpx.get(f"{base}/readyz", timeout=5).json()["pids"]:
        with open(f"/proc/{pid}/status") as status:
            line = next(x for x in status if x.startswith("VmHWM"))
        peaks.append(int(line.split()[1]) / 1024)
    return max(peaks)


def png_header(width: int, height: int, depth: int = 16) -> bytes:
    """A PNG whose header says ``width x height`` (grey, ``depth`` bits) and whose image data
    is a few bytes: what a decompression bomb's header looks like."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))
    ihdr = struct.pack(">IIBBBBB", width, height, depth, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
            + chunk(b"IEND", b""))


def jpeg_claiming(width: int, height: int) -> bytes:
    """A real 8 x 8 JPEG with its frame header changed to say ``width x height``."""
    ok, data = cv2.imencode(".jpg", np.full((8, 8, 3), 128, np.uint8))
    data = bytearray(data.tobytes())
    at = data.index(b"\xff\xc0")  # SOF0: length (2), precision (1), height (2), width (2)
    data[at + 5:at + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def stereo_parts(**request):
    rng = np.random.default_rng(0)
    image = (rng.random((480, 640)) * 255).astype(np.uint8)
    ok, png = cv2.imencode(".png", image)
    calibration = {"fx": 579.4, "fy": 579.4, "cx": 319.5, "cy": 239.5, "baseline": 0.06}
    return ({"left": ("l.png", png.tobytes(), "image/png"),
             "right": ("r.png", png.tobytes(), "image/png")},
            {"calibration": json.dumps(calibration), "request": json.dumps(request)})


def npy(array) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def npy_header_only(shape) -> bytes:
    """A .npy header declaring ``shape`` float32, with no data."""
    header = {"descr": "<f4", "fortran_order": False, "shape": shape}
    text = repr(header).encode()
    text += b" " * (63 - (10 + len(text)) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text


def ply(header_lines: list[str], body: bytes = b"") -> bytes:
    return ("\n".join(["ply", *header_lines, "end_header"]) + "\n").encode() + body


def multipart(calibration, request=None, *, images=None) -> tuple[dict, dict]:
    files = images or {"depth": ("d.png", cv2.imencode(".png", np.full((48, 64), 600,
                                                                       np.uint16))[1].tobytes(),
                                 "image/png")}
    data = {"calibration": calibration if isinstance(calibration, str)
            else json.dumps(calibration)}
    if request is not None:
        data["request"] = request if isinstance(request, str) else json.dumps(request)
    return files, data


CALIBRATION = {"fx": 50.0, "fy": 50.0, "cx": 32.0, "cy": 24.0}


def nested(depth: int) -> str:
    return "{\"a\": " * depth + "1" + "}" * depth


def cases():
    """(name, how to send it, the status, the field the error names) for every hostile input."""
    return [
        ("stereo near 1e-6", lambda c: c.post("/plan", files=stereo_parts(stereo={"near": 1e-6})[0],
                                              data=stereo_parts(stereo={"near": 1e-6})[1]),
         422, "stereo.near"),
        ("stereo near 0.002", lambda c: c.post("/plan", files=stereo_parts()[0],
                                               data=stereo_parts(stereo={"near": 0.002})[1]),
         422, "stereo.near"),
        ("blockSize 1000001", lambda c: c.post("/plan", files=stereo_parts()[0], data=stereo_parts(
            stereo={"near": 0.3, "blockSize": 1000001})[1]), 422, "stereo.blockSize"),
        ("numDisparities x", lambda c: c.post("/plan", files=stereo_parts()[0], data=stereo_parts(
            stereo={"near": 0.3, "numDisparities": "x"})[1]), 422, "stereo.numDisparities"),
        ("P1 2**40", lambda c: c.post("/plan", files=stereo_parts()[0], data=stereo_parts(
            stereo={"near": 0.3, "P1": 2 ** 40})[1]), 422, "stereo.P1"),
        ("depth PNG 16000x16000", lambda c: c.post("/plan", files={"depth": (
            "d.png", png_header(16000, 16000), "image/png")}, data={
            "calibration": json.dumps(CALIBRATION)}), 413, "depth"),
        ("PNG claiming 40000x40000", lambda c: c.post("/plan", files={"depth": (
            "d.png", png_header(40000, 40000), "image/png")}, data={
            "calibration": json.dumps(CALIBRATION)}), 413, "depth"),
        ("JPEGs claiming 10000x10000", lambda c: c.post("/plan", files={
            "left": ("l.jpg", jpeg_claiming(10000, 10000), "image/jpeg"),
            "right": ("r.jpg", jpeg_claiming(10000, 10000), "image/jpeg")}, data={
            "calibration": json.dumps({**CALIBRATION, "baseline": 0.06})}), 413, "left"),
        ("calibration nested 1000 deep", lambda c: c.post("/plan", files=multipart(nested(1000))[0],
                                                          data=multipart(nested(1000))[1]),
         422, "calibration"),
        ("request nested 1000 deep", lambda c: c.post("/plan", files=multipart(CALIBRATION)[0],
                                                      data=multipart(CALIBRATION, nested(1000))[1]),
         422, "request"),
        ("fx 1e300", lambda c: c.post("/plan", files=multipart({**CALIBRATION, "fx": 1e300})[0],
                                      data=multipart({**CALIBRATION, "fx": 1e300})[1]),
         422, "calibration.fx"),
        ("fx Infinity", lambda c: c.post("/plan", files=multipart(CALIBRATION)[0], data={
            "calibration": '{"fx": Infinity, "fy": 50, "cx": 32, "cy": 24}'}), 422, "calibration"),
        ("cx NaN", lambda c: c.post("/plan", files=multipart(CALIBRATION)[0], data={
            "calibration": '{"fx": 50, "fy": 50, "cx": NaN, "cy": 24}'}), 422, "calibration"),
        ("camera_to_world not rigid", lambda c: c.post("/plan", files=multipart(CALIBRATION)[0],
                                                       data=multipart({**CALIBRATION,
                                                                       "camera_to_world": [
                                                                           [2, 0, 0, 0],
                                                                           [0, 1, 0, 0],
                                                                           [0, 0, 1, 0],
                                                                           [0, 0, 0, 1]]})[1]),
         422, "calibration"),
        ("unrectified T zero", lambda c: c.post("/plan", files=stereo_parts()[0], data={
            "calibration": json.dumps({"K1": [[500, 0, 320], [0, 500, 240], [0, 0, 1]],
                                       "K2": [[500, 0, 320], [0, 500, 240], [0, 0, 1]],
                                       "D1": [0, 0, 0, 0, 0], "D2": [0, 0, 0, 0, 0],
                                       "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "T": [0, 0, 0]})}),
         422, "calibration"),
        ("D1 of 3", lambda c: c.post("/plan", files=stereo_parts()[0], data={
            "calibration": json.dumps({"K1": [[500, 0, 320], [0, 500, 240], [0, 0, 1]],
                                       "K2": [[500, 0, 320], [0, 500, 240], [0, 0, 1]],
                                       "D1": [0, 0, 0], "D2": [0, 0, 0, 0, 0],
                                       "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                                       "T": [-0.06, 0, 0]})}), 422, "calibration.D1"),
        ("JSON of 7M points", lambda c: c.post(
            "/plan", content=b'{"points": [' + b"[0,0,0]," * 7_000_000 + b"[0,0,0]]}",
            headers=JSON), 413, "points"),
        ("binary PLY of 2M vertices", lambda c: c.post("/plan", content=ply([
            "format binary_little_endian 1.0", "element vertex 2000000", "property float x",
            "property float y", "property float z"], bytes(24 * MB)),
            headers={"content-type": "application/ply"}), 413, "points"),
        ("PLY list property x", lambda c: c.post("/plan", content=ply([
            "format ascii 1.0", "element vertex 1", "property list uchar float x",
            "property float y", "property float z"], b"1 0 0 0\n"),
            headers={"content-type": "application/ply"}), 422, "body"),
        ("PCD inflating to 480 MB", lambda c: c.post("/plan", content=(
            b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 40000000\n"
            b"HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 40000000\nDATA binary_compressed\n"
            + struct.pack("<II", 1000, 480_000_000) + bytes(1000)),
            headers={"content-type": "application/pcd"}), 413, "points"),
        (".npy of (10**12, 3)", lambda c: c.post("/plan", content=npy_header_only((10**12, 3)),
                                                 headers={"content-type": "application/x-npy"}),
         (413, 422), "body"),
        (".npy with S4 fields", lambda c: c.post("/plan", content=npy(np.zeros(10, dtype=[
            ("x", "S4"), ("y", "f4"), ("z", "f4")])),
            headers={"content-type": "application/x-npy"}), 422, "body"),
        (".npy with sub-array fields", lambda c: c.post("/plan", content=npy(np.zeros(10, dtype=[
            ("x", "f4", (2,)), ("y", "f4"), ("z", "f4")])),
            headers={"content-type": "application/x-npy"}), 422, "body"),
        ("a zip as .npy", lambda c: c.post("/plan", content=b"PK\x03\x04" + bytes(200),
                                           headers={"content-type": "application/x-npy"}),
         422, "body"),
        ("JSON Infinity", lambda c: c.post("/plan", content=b'{"points": [[Infinity, 0, 0]]}',
                                           headers=JSON), 422, "body"),
        ("JSON list", lambda c: c.post("/plan", content=b'["images"]', headers=JSON),
         422, "body"),
    ]


#: Cases whose body is tens of MB (56 MB of JSON, a 24 MB PLY): moving it over loopback and
#: counting its points takes about 0.4 s on an idle 2-core machine, so their refusal is
#: bounded by 2 s, not 1 s — still well under a parse (orjson alone: 3.6 s for the 7M points).
BULK = {"JSON of 7M points": 2.0, "binary PLY of 2M vertices": 2.0}


def test_every_hostile_input_is_a_json_4xx_in_under_a_second(server):
    base = server["base"]
    failures = []
    assert BULK.keys() <= {case[0] for case in cases()}
    with httpx.Client(base_url=base, timeout=30) as client:
        for name, send, status, field in cases():
            start = time.perf_counter()
            response = send(client)
            elapsed = time.perf_counter() - start
            expected = status if isinstance(status, tuple) else (status,)
            try:
                error = response.json()["error"]
            except (ValueError, KeyError):
                failures.append((name, response.status_code, response.text[:200]))
                continue
            if response.status_code not in expected or error.get("field") != field \
                    or elapsed > BULK.get(name, 1.0):
                failures.append((name, response.status_code, round(elapsed, 2), error))
            assert "Traceback" not in response.text and "/site-packages/" not in response.text
    assert not failures, failures
    assert worker_peak_mb(base) < 500


def test_a_legal_cloud_at_the_coordinate_bound_is_answered(server):
    """At the 10 km bound the answer's poses reach past it (a stand-off 10 cm out): they are
    answered, not refused by the request's own bounds (that was a 500); a cloud spread over
    ±10 km, every point alone, is a 422 that says so."""
    rng = np.random.default_rng(0)
    edge = (rng.normal(size=(5000, 3)) * 0.005 + [9_999.9, 0, 0]).astype("<f8")
    response = httpx.post(f"{server['base']}/plan", content=npy(edge),
                          headers={"content-type": "application/x-npy"}, timeout=30)
    assert response.status_code == 200, response.text
    spread = rng.uniform(-9_999, 9_999, (5000, 3)).astype("<f4")
    response = httpx.post(f"{server['base']}/plan", content=spread.tobytes(), headers=BINARY,
                          timeout=30)
    assert response.status_code == 422 and response.json()["error"]["code"] == "nothing_left"
    few = np.random.default_rng(1).uniform(-0.02, 0.02, (10, 3)).astype("<f4")
    response = httpx.post(f"{server['base']}/plan", content=few.tobytes(), headers=BINARY,
                          timeout=30)
    assert response.status_code == 200, response.text  # 10 points: no hidden min_points


def healthz_while(base, post) -> tuple[object, float, int]:
    """``post()`` in a thread while /healthz is asked every 10 ms: its answer, the slowest
    /healthz (s) and how many were asked meanwhile."""
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("value", post()))
    thread.start()
    slowest, polled = 0.0, 0
    with httpx.Client(base_url=base, timeout=5) as client:
        for _ in range(1000):
            if not thread.is_alive():
                break
            start = time.perf_counter()
            assert client.get("/healthz").status_code == 200
            slowest = max(slowest, time.perf_counter() - start)
            polled += 1
            time.sleep(0.01)
    thread.join(timeout=60)
    return result["value"], slowest, polled


def test_healthz_answers_while_a_big_request_is_parsed(server):
    """A million points as JSON (≈ 25 MB): parsed and planned in a worker, not on the event
    loop, so /healthz keeps answering."""
    rng = np.random.default_rng(0)
    body = json.dumps({"points": np.round(rng.normal(size=(1_000_000, 3)) * 0.05, 4).tolist(),
                       "deadline_ms": 10000}).encode()
    answer, slowest, _ = healthz_while(server["base"], lambda: httpx.post(
        f"{server['base']}/plan", content=body, headers=JSON, timeout=60))
    assert answer.status_code == 200, answer.text[:300]
    assert slowest < 0.1, slowest


def metric_total(base) -> float:
    text = httpx.get(f"{base}/metrics", timeout=5).text
    return sum(float(line.split()[-1]) for line in text.splitlines()
               if line.startswith("boxgrasp_requests_total{"))


def test_every_request_is_counted(server):
    base = server["base"]
    before = metric_total(base)
    with httpx.Client(base_url=base, timeout=30) as client:
        statuses = [client.post("/plan", content=b"{", headers=JSON).status_code,
                    client.post("/plan", content=b"x", headers={"content-type": "text/csv"})
                    .status_code,
                    client.post("/plan", content=b"12345", headers=BINARY).status_code,
                    client.post("/plan?task=juggle", content=bytes(120), headers=BINARY)
                    .status_code]
    assert statuses == [422, 415, 422, 422]
    assert metric_total(base) == before + len(statuses)


def test_a_client_that_hangs_up_leaves_no_traceback(server):
    with socket.create_connection(("127.0.0.1", int(server["base"].rsplit(":", 1)[1]))) as sock:
        sock.sendall(b"POST /plan HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream"
                     b"\r\nContent-Length: 1200000\r\n\r\n" + bytes(1000))
    time.sleep(0.5)
    assert httpx.get(f"{server['base']}/healthz", timeout=5).status_code == 200
    assert not any("Traceback" in line for line in server["log"])


def test_idle_and_half_sent_connections_are_closed(server):
    """header_timeout_s is 1 s here."""
    port = int(server["base"].rsplit(":", 1)[1])
    for opening in (b"", b"POST /plan HTTP/1.1\r\nHost: x\r\n"):
        with socket.create_connection(("127.0.0.1", port)) as sock:
            sock.sendall(opening)
            sock.settimeout(5)
            start = time.perf_counter()
            assert sock.recv(100) == b""  # closed by the server
            assert time.perf_counter() - start < 3


def test_workers_plan_at_a_lower_priority_than_the_server(server):
    """The server admits, sheds and answers health checks while every core plans: its
    workers run WORKER_NICE steps nicer than it, so it gets a time slice at once."""
    import os

    from service.pool import WORKER_NICE

    front = os.getpriority(os.PRIO_PROCESS, server["process"].pid)
    pids = httpx.get(f"{server['base']}/readyz", timeout=5).json()["pids"]
    assert front < 19 and WORKER_NICE > 0
    assert pids and all(os.getpriority(os.PRIO_PROCESS, pid) == min(front + WORKER_NICE, 19)
                        for pid in pids)


def test_a_worker_killed_while_idle_does_not_fail_the_next_request(server):
    import os
    import signal

    base = server["base"]
    small = np.random.default_rng(2).normal(size=(3000, 3)).astype("<f4") * 0.03
    pid = httpx.get(f"{base}/readyz", timeout=5).json()["pids"][0]
    os.kill(pid, signal.SIGKILL)
    time.sleep(0.2)
    statuses = [httpx.post(f"{base}/plan", content=small.tobytes(), headers=BINARY,
                           timeout=30).status_code for _ in range(3)]
    assert statuses == [200, 200, 200], statuses
    end = time.monotonic() + 60
    while time.monotonic() < end and httpx.get(f"{base}/readyz", timeout=5).status_code != 200:
        time.sleep(0.2)
    assert pid not in httpx.get(f"{base}/readyz", timeout=5).json()["pids"]


def test_load_is_shed_at_once_and_admitted_requests_finish(server):
    """40 concurrent 300k-point requests on 2 workers and a queue of 4: each is answered 200
    or 503; a 503 comes within 100 ms of its request head (from the service's log) and no
    admitted request runs past its deadline (no 504)."""
    base = server["base"]
    body = (np.random.default_rng(3).normal(size=(300_000, 3)) * 0.05).astype("<f4").tobytes()
    statuses = []
    lock = threading.Lock()

    def send():
        response = httpx.post(f"{base}/plan", content=body, headers=BINARY, timeout=60)
        with lock:
            statuses.append(response.status_code)

    threads = [threading.Thread(target=send) for _ in range(40)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert len(statuses) == 40 and set(statuses) <= {200, 503}, statuses
    assert statuses.count(200) >= 2
    time.sleep(0.5)
    lines = [json.loads(x) for x in server["log"] if x.startswith("{")]
    shed = [x for x in lines if x.get("message") == "plan" and x.get("status") == 503]
    assert len(shed) >= statuses.count(503) and all(x["ms"] < 100 for x in shed), sorted(
        x["ms"] for x in shed)[-8:]  # the slowest


def peer(endpoint: str):
    """A zenoh peer session connected to the service's ``endpoint`` (no scouting), after the
    half second the peers take to meet."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    time.sleep(0.5)
    return session


def test_zenoh_failures_are_answered_and_streamed_errors_published(server):
    session = peer(server["zenoh"])
    try:
        huge = bytearray(pointcloud2_cdr(np.zeros((4, 3), np.float32)))
        # width and height are the first two uint32 after the header: make both 2**32 - 1.
        at = huge.index(struct.pack("<I", 4))
        huge[at - 4:at + 4] = struct.pack("<II", 2**32 - 1, 2**32 - 1)
        for payload, encoding, status in ((b'["images"]', "application/json", 422),
                                          (bytes(huge), "application/cdr", (413, 422))):
            replies = list(session.get("boxgrasp/plan", payload=payload, encoding=encoding,
                                       timeout=10))
            assert replies and replies[0].err is not None
            error = json.loads(replies[0].err.payload.to_bytes())["error"]
            assert error["status"] in (status if isinstance(status, tuple) else (status,))
        errors = []
        subscriber = session.declare_subscriber(
            "boxgrasp/robot9/errors", lambda s: errors.append(json.loads(s.payload.to_bytes())))
        time.sleep(0.5)
        bad = [(ply(["format ascii 1.0", "element vertex 1", "property list uchar float x",
                     "property float y", "property float z"], b"1 0 0 0\n"), "application/ply"),
               (b"PK\x03\x04" + bytes(100), "application/x-npy"),
               (b'["images"]', "application/json")]
        end = time.monotonic() + 20
        while len(errors) < len(bad) and time.monotonic() < end:
            for payload, encoding in bad[len(errors):len(errors) + 1]:
                session.put("boxgrasp/robot9/cloud", payload, encoding=encoding)
            time.sleep(0.5)
        subscriber.undeclare()
    finally:
        session.close()
    assert len(errors) >= len(bad) and all(e["error"]["status"] == 422 for e in errors), errors


def test_a_client_that_hangs_up_in_the_queue_is_not_planned_for(server):
    """With both workers busy and two requests waiting ahead of it, a request whose client
    leaves is dropped from the queue (499 in the log), not planned later."""
    base = server["base"]
    from test_service_live import wait_busy

    slow = (np.random.default_rng(5).normal(size=(1_400_000, 3)) * 0.05).astype("<f4").tobytes()
    # Two in the workers and two more behind them. The small request below comes within a few
    # milliseconds of both workers taking a plan of 1.4 million points (launch's limit is 1.5
    # million; 0.25 s each on a fast machine), so it waits for most of one, and for the two
    # behind it once their bodies are in: well past its client's 0.1 s. With two plans of a
    # million points and 0.3 s, a fast machine (0.18 s a plan) answered it in time.
    busy = [threading.Thread(target=lambda: httpx.post(
        f"{base}/plan", content=slow, headers=BINARY, timeout=60)) for _ in range(4)]
    for thread in busy:
        thread.start()
    wait_busy(base, busy=2, waiting=2)
    request_id = "leaves-the-queue"
    small = np.random.default_rng(6).normal(size=(3000, 3)).astype("<f4") * 0.03
    with pytest.raises(httpx.TimeoutException):
        httpx.post(f"{base}/plan", content=small.tobytes(), timeout=0.1,
                   headers={**BINARY, "x-request-id": request_id})
    for thread in busy:
        thread.join(timeout=60)
    time.sleep(0.5)
    mine = [json.loads(x) for x in server["log"] if request_id in x]
    assert mine and mine[-1]["status"] == 499, mine


def test_zenoh_payload_bytes_and_the_expected_wait_are_limits_before_work():
    """One worker, a queue, a 16 MB body limit: a zenoh payload over it is a 413 reply naming
    the payload (not decoded); and once plans are known to take a few hundred milliseconds
    (a million points), a request whose deadline is shorter than its expected wait in the
    queue is a 503 at once — before its body is planned — while the request in the worker
    finishes."""
    from test_service_live import in_background, wait_busy

    running = launch(workers=1, queue_depth=4, max_body_bytes=str(16 << 20))
    base = running["base"]
    session = peer(running["zenoh"])
    try:
        replies = list(session.get("boxgrasp/plan", payload=bytes(17 << 20),
                                   encoding="application/octet-stream", timeout=20))
        assert replies and replies[0].err is not None
        error = json.loads(replies[0].err.payload.to_bytes())["error"]
        assert error["status"] == 413 and error["field"] == "payload", error

        rng = np.random.default_rng(0)
        slow = (rng.normal(size=(1_000_000, 3)) * [0.08, 0.05, 0.03]).astype("<f4").tobytes()
        small = (rng.normal(size=(2000, 3)) * 0.03).astype("<f4").tobytes()
        for _ in range(5):  # the service learns how long a plan takes (a running mean)
            assert httpx.post(f"{base}/plan", content=slow, headers=BINARY,
                              timeout=60).status_code == 200
        thread, result = in_background(lambda: httpx.post(
            f"{base}/plan", content=slow, headers=BINARY, timeout=60))
        wait_busy(base)
        refused = httpx.post(f"{base}/plan?deadline_ms=100", content=small, headers=BINARY,
                             timeout=30)
        # At once: answered while the plan before it is still in the worker (not after it,
        # as a request that waited its turn would be); not a wall-clock bound, which a loaded
        # machine breaks.
        in_worker = thread.is_alive()
        thread.join(timeout=60)
        assert refused.status_code == 503, refused.text
        assert "expected wait" in refused.json()["error"]["message"]
        assert in_worker, "the refusal came after the plan in the worker had finished"
        assert result["value"].status_code == 200
        # With time enough, the same request waits its turn and is planned.
        assert httpx.post(f"{base}/plan?deadline_ms=10000", content=small, headers=BINARY,
                          timeout=30).status_code == 200
    finally:
        session.close()
        stop(running["process"])


def test_healthz_answers_while_a_big_multipart_body_is_parsed(server):
    """24 MB of multipart form (a depth "image" of noise): its parts are split in chunks that
    give the event loop its turn, so /healthz keeps answering; the noise is then a JSON 4xx.
    (Last of the module's server: its spooled upload must not sway the timing of others.)"""
    noise = np.random.default_rng(1).integers(0, 256, 24 << 20, dtype=np.uint8).tobytes()
    files = {"depth": ("depth.png", noise, "image/png"),
             "calibration": (None, json.dumps({"fx": 500, "fy": 500, "cx": 320, "cy": 240}))}
    # Encoded before it is sent: building a form in this process would hold up its own
    # /healthz client, not the service.
    form = httpx.Request("POST", f"{server['base']}/plan", files=files)
    body, headers = form.read(), {"content-type": form.headers["content-type"]}
    answer, slowest, polled = healthz_while(server["base"], lambda: httpx.post(
        f"{server['base']}/plan", content=body, headers=headers, timeout=60))
    assert 400 <= answer.status_code < 500 and "error" in answer.json(), answer.text[:300]
    assert polled >= 3  # the body took a while: the loop was asked while it was parsed
    assert slowest < 0.1, slowest
