"""The real thing: `python -m service` as a subprocess (uvicorn, a worker process, a zenoh peer
listening on loopback), driven over HTTP and zenoh; a worker killed mid-request, a full queue,
a deadline; a schemathesis run against the OpenAPI spec. Every loop is bounded in count and
time."""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import zenoh

from service.decoders import pointcloud2_cdr

import shapes

BINARY = {"content-type": "application/octet-stream"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(workers: int = 1, queue_depth: int = 0, zenoh: list[str] | None = None,
           **settings: str) -> dict:
    """Start `python -m service` on free loopback ports and wait (at most 90 s) until ready;
    ``settings`` become BOXGRASP_* variables (``header_timeout_s="1"``); ``zenoh`` replaces the
    default zenoh flags (a peer listening on a free loopback port)."""
    http_port, zenoh_port = free_port(), free_port()
    if zenoh is None:
        zenoh = ["--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}", "--no-zenoh-scouting"]
    env = dict(os.environ, BOXGRASP_MAX_POINTS="1500000", BOXGRASP_ZENOH_ROBOTS="robot$*",
               **{f"BOXGRASP_{name.upper()}": value for name, value in settings.items()})
    process = subprocess.Popen(
        [sys.executable, "-m", "service", "--port", str(http_port), "--workers", str(workers),
         "--queue-depth", str(queue_depth), *zenoh, "--log-level", "info"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        start_new_session=True)  # its own process group, as a shell gives `make run`
    base = f"http://127.0.0.1:{http_port}"
    # The log is read as it comes: a full pipe would block the service's logging (and with it
    # the event loop), which no deployment does.
    log: list[str] = []
    threading.Thread(target=lambda: log.extend(line.decode(errors="replace").rstrip("\n")
                                               for line in process.stderr),
                     daemon=True).start()
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{base}/readyz", timeout=1).status_code == 200:
                return {"base": base, "zenoh": f"tcp/127.0.0.1:{zenoh_port}",
                        "process": process, "log": log}
        except httpx.HTTPError:
            pass
        if process.poll() is not None:
            time.sleep(0.2)
            pytest.fail("service exited: " + "\n".join(log)[-2000:])
        time.sleep(0.2)
    process.kill()
    pytest.fail("service did not become ready in 90 s")


def stop(process, timeout: float = 30.0) -> int:
    process.send_signal(signal.SIGTERM)
    try:
        return process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        raise AssertionError(f"the service did not stop within {timeout} s") from None


@pytest.fixture(scope="module")
def server():
    running = launch()
    yield running
    stop(running["process"])


@pytest.fixture(scope="module")
def small():
    return shapes.cloud("T", n=3000, seed=4).astype("<f4")


@pytest.fixture(scope="module")
def slow():
    """A million points: long enough to plan that a second request arrives meanwhile."""
    rng = np.random.default_rng(0)
    return (rng.normal(size=(1_000_000, 3)) * [0.08, 0.05, 0.03]).astype("<f4")


def wait_ready(base, *, restarts=None, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        state = httpx.get(f"{base}/readyz", timeout=2)
        body = state.json()
        if state.status_code == 200 and (restarts is None or body["restarts"] >= restarts):
            return body
        time.sleep(0.1)
    raise AssertionError(f"not ready after {timeout} s: {body}")


def wait_busy(base, timeout=30.0, busy=1, waiting=0):
    """Poll ``/readyz`` until at least ``busy`` requests are in workers and ``waiting`` more
    hold a place in the queue (at most ``timeout`` s; AssertionError with the last load)."""
    end = time.monotonic() + timeout
    load: dict = {}
    while time.monotonic() < end:
        load = httpx.get(f"{base}/readyz", timeout=2).json()
        if load["busy"] >= busy and load["waiting"] >= waiting:
            return
        time.sleep(0.005)
    raise AssertionError(f"the slow requests never reached the workers and the queue: {load}")


def in_background(function):
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("value", function()))
    thread.start()
    return thread, result


def test_plan_over_http(server, small):
    response = httpx.post(f"{server['base']}/plan?viewpoint=0.5,0.4,0.6&up=0,0,1",
                          content=small.tobytes(), headers=BINARY, timeout=30)
    assert response.status_code == 200, response.text
    assert response.json()["points"]["input"] == len(small)


def test_full_queue_is_503_at_once(server, small, slow):
    base = server["base"]
    thread, result = in_background(lambda: httpx.post(
        f"{base}/plan", content=slow.tobytes(), headers=BINARY, timeout=60))
    wait_busy(base)
    start = time.perf_counter()
    refused = httpx.post(f"{base}/plan", content=small.tobytes(), headers=BINARY, timeout=30)
    elapsed = time.perf_counter() - start
    thread.join(timeout=60)
    assert refused.status_code == 503
    assert refused.headers["retry-after"] == "1"
    assert refused.json()["error"]["code"] == "busy"
    assert elapsed < 0.5, elapsed  # at once, not after the slow plan (seconds)
    assert result["value"].status_code == 200


def test_a_killed_worker_fails_its_request_and_the_pool_heals(server, small, slow):
    base = server["base"]
    before = wait_ready(base)
    thread, result = in_background(lambda: httpx.post(
        f"{base}/plan", content=slow.tobytes(), headers=BINARY, timeout=60))
    wait_busy(base)
    os.kill(before["pids"][0], signal.SIGKILL)
    thread.join(timeout=60)
    assert result["value"].status_code == 500
    assert result["value"].json()["error"]["code"] == "worker_died"
    after = wait_ready(base, restarts=before["restarts"] + 1)
    assert after["pids"] != before["pids"]
    again = httpx.post(f"{base}/plan", content=small.tobytes(), headers=BINARY, timeout=30)
    assert again.status_code == 200


def test_a_deadline_is_504_and_the_worker_finishes_in_the_background(server, small, slow):
    """Past its deadline a request is answered 504 at once; its worker finishes (the answer
    dropped) and takes the next request: short deadlines cannot kill workers faster than they
    start."""
    base = server["base"]
    before = wait_ready(base)
    start = time.perf_counter()
    response = httpx.post(f"{base}/plan?deadline_ms=100", content=slow.tobytes(), headers=BINARY,
                          timeout=60)
    assert response.status_code == 504, response.text
    assert response.json()["error"]["code"] == "deadline_exceeded"
    assert time.perf_counter() - start < 1.0  # the 1M-point plan takes longer than that
    end = time.monotonic() + 30
    while time.monotonic() < end:  # busy (503) while the worker finishes: retry, bounded
        again = httpx.post(f"{base}/plan", content=small.tobytes(), headers=BINARY, timeout=30)
        if again.status_code != 503:
            break
        time.sleep(float(again.headers["retry-after"]) / 4)
    assert again.status_code == 200
    after = wait_ready(base)
    assert after["restarts"] == before["restarts"] and after["pids"] == before["pids"], [
        line for line in server["log"] if "worker" in line][-5:]  # why one was replaced


@pytest.fixture
def peer(server):
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([server["zenoh"]]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    time.sleep(0.5)  # let the peers meet before the first query
    yield session
    session.close()


def query(session, selector, payload, encoding):
    for _ in range(20):  # the route may take a moment to appear: bounded retries
        replies = list(session.get(selector, payload=payload, encoding=encoding, timeout=30))
        if replies:
            return replies[0]
        time.sleep(0.25)
    raise AssertionError("no reply from the service over zenoh")


def test_zenoh_queryable(peer, small):
    reply = query(peer, "boxgrasp/plan?viewpoint=0.5,0.4,0.6;up=0,0,1;task=pick",
                  small.tobytes(), "application/octet-stream")
    assert reply.ok is not None, reply.err.payload.to_string()
    plan = json.loads(reply.ok.payload.to_bytes())
    assert plan["points"]["input"] == len(small) and plan["stages"][0]["name"] == "task"
    body = json.dumps({"points": small[:2000].tolist(), "task": "show"}).encode()
    reply = query(peer, "boxgrasp/plan", body, "application/json")
    assert json.loads(reply.ok.payload.to_bytes())["pregrasps"] is not None
    reply = query(peer, "boxgrasp/plan", pointcloud2_cdr(small), "application/cdr")
    assert json.loads(reply.ok.payload.to_bytes())["points"]["input"] == len(small)
    reply = query(peer, "boxgrasp/plan?task=juggle", small.tobytes(),
                  "application/octet-stream")
    assert reply.err is not None
    error = json.loads(reply.err.payload.to_bytes())["error"]
    assert error["field"] == "task"


def test_typed_clients(server, small):
    from clients.client import HttpClient, PlanError, ZenohClient

    with HttpClient(server["base"]) as client:
        assert client.ready()
        plan = client.plan(small, viewpoint=[0.5, 0.4, 0.6], up=[0, 0, 1], task="show",
                           hand={"max_opening": 0.1}, filters={"collision": {"enabled": False}})
        assert plan.points["input"] == len(small)
        assert all(g.preshape == "pincher" for g in plan.pregrasps)
        with pytest.raises(PlanError) as error:
            client.plan(small[:3])
        assert error.value.status == 422 and error.value.field == "points"
    with ZenohClient([server["zenoh"]]) as client:
        time.sleep(0.5)
        plan = client.plan(small, viewpoint=[0.5, 0.4, 0.6], up=[0, 0, 1])
        assert plan.points["input"] == len(small)
        with pytest.raises(PlanError) as error:
            client.plan(small[:3])
        assert error.value.status == 422 and error.value.code == "too_few_points"


def test_zenoh_images(peer):
    import base64

    import cv2

    from boxgrasp.teacher.render import Scene, StereoCamera

    camera = StereoCamera(eye=(0.38, -0.3, 0.37))
    world = Scene(seed=2)
    world.add_box("box", (0.05, 0.04, 0.06), (0.0, 0.0), yaw=0.4)
    world.settle()
    _, depth, _ = world.render(camera)
    world.close()
    ok, png = cv2.imencode(".png", np.round(depth * 1000).astype(np.uint16))
    message = {"images": {"depth": base64.b64encode(png.tobytes()).decode()},
               "calibration": {**camera.calibration(),
                               "camera_to_world": camera.camera_to_world().tolist()},
               "request": {"up": [0, 0, 1], "stereo": {"near": 0.3, "far": 1.5}}}
    reply = query(peer, "boxgrasp/plan", json.dumps(message).encode(), "application/json")
    assert reply.ok is not None, reply.err.payload.to_string()
    plan = json.loads(reply.ok.payload.to_bytes())
    assert plan["scene"]["objects"] == 1 and plan["pregrasps"]
    message["images"] = {"left": "not base64!"}
    reply = query(peer, "boxgrasp/plan", json.dumps(message).encode(), "application/json")
    assert json.loads(reply.err.payload.to_bytes())["error"]["field"] == "images"
    # The same image as an organized PointCloud2 (NaN where the camera saw nothing), as a ROS
    # 2 depth camera publishes it: the same plan.
    from boxgrasp.stereo import points_from_depth

    c = camera.calibration()
    cloud = points_from_depth(np.round(depth * 1000).astype(np.uint16), c["fx"], c["fy"],
                              c["cx"], c["cy"], depth_scale=0.001, near=0.3, far=1.5,
                              camera_to_world=camera.camera_to_world())
    grid = np.full((depth.size, 3), np.nan, np.float32)
    grid[cloud.pixels] = cloud.points
    organized = pointcloud2_cdr(grid.reshape(*depth.shape, 3))
    eye = ",".join(map(str, camera.eye))
    reply = query(peer, f"boxgrasp/plan?up=0,0,1;viewpoint={eye}", organized, "application/cdr")
    assert reply.ok is not None, reply.err.payload.to_string()
    same = json.loads(reply.ok.payload.to_bytes())
    assert same["scene"]["object_pixels"] == plan["scene"]["object_pixels"]
    assert same["points"]["nonfinite"] == depth.size - len(cloud.points)
    assert [b["extents"] for b in same["boxes"]] == [b["extents"] for b in plan["boxes"]]
    assert [g["position"] for g in same["pregrasps"]] == [
        g["position"] for g in plan["pregrasps"]]


def test_zenoh_stream_of_pointcloud2(peer, small):
    from service.markers import decode

    received, markers = [], []
    subscriber = peer.declare_subscriber(
        "boxgrasp/robot7/pregrasps", lambda sample: received.append(sample.payload.to_bytes()))
    drawn = peer.declare_subscriber(
        "boxgrasp/robot7/markers", lambda sample: markers.append(sample.payload.to_bytes()))
    time.sleep(0.5)
    end = time.monotonic() + 30
    while not (received and markers) and time.monotonic() < end:
        peer.put("boxgrasp/robot7/cloud", pointcloud2_cdr(small), encoding="application/cdr")
        time.sleep(1.0)
    subscriber.undeclare()
    drawn.undeclare()
    # Next to the plan, its MarkerArray for rviz2 (rosbags decodes it): a cube per box, an
    # arrow per pre-grasp, a text of the reasons, in the cloud's frame.
    assert markers, "no MarkerArray was published for the streamed plan"
    array = decode(markers[0])
    spaces = [m.ns for m in array.markers]
    first = json.loads(received[0])
    assert spaces.count("boxes") == len(first["boxes"])
    assert spaces.count("pregrasps") == len(first["pregrasps"]) and spaces.count("reasons") == 1
    assert all(m.header.frame_id == "camera" for m in array.markers)
    assert received, "no plan was published for the streamed cloud"
    plan = json.loads(received[0])
    assert plan["points"]["input"] == len(small)
    assert plan["frame_id"] == "camera"  # the PointCloud2's header frame
    # This replica plans the robots `robot$*` only (BOXGRASP_ZENOH_ROBOTS): another robot's
    # clouds are left to other replicas.
    other = []
    subscriber = peer.declare_subscriber(
        "boxgrasp/arm1/pregrasps", lambda sample: other.append(sample.payload.to_bytes()))
    time.sleep(0.5)
    for _ in range(4):
        peer.put("boxgrasp/arm1/cloud", pointcloud2_cdr(small), encoding="application/cdr")
        time.sleep(1.0)
    subscriber.undeclare()
    assert not other, "a robot outside zenoh_robots was planned for"


def test_no_server_errors_for_any_input(server):
    """schemathesis against the live OpenAPI spec: whatever it sends, never a 5xx."""
    run = subprocess.run(
        [str(Path(sys.executable).parent / "schemathesis"), "run",
         f"{server['base']}/openapi.json", "--checks", "not_a_server_error",
         "--max-examples", "20", "--request-timeout", "30", "--phases", "examples,fuzzing",
         "--workers", "1"],
        capture_output=True, text=True, timeout=480)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]


def test_graceful_shutdown_finishes_the_request_in_flight(slow):
    running = launch()
    base, process = running["base"], running["process"]
    thread, result = in_background(lambda: httpx.post(
        f"{base}/plan", content=slow.tobytes(), headers=BINARY, timeout=60))
    wait_busy(base)
    # uvicorn shuts down gracefully, then re-raises SIGTERM so the exit status tells why.
    assert stop(process) in (0, -signal.SIGTERM)
    thread.join(timeout=60)
    assert result["value"].status_code == 200
    assert result["value"].json()["points"]["input"] == len(slow)
    # The log is JSON lines, and the request's line carries its id.
    time.sleep(0.2)  # the last lines through the reader
    lines = [json.loads(line) for line in running["log"] if line.startswith("{")]
    planned = [line for line in lines if line.get("message") == "plan"]
    assert planned and planned[-1]["status"] == 200 and len(planned[-1]["request_id"]) == 32


def test_ctrl_c_drains_like_sigterm(slow):
    """Ctrl-C in a terminal signals the whole process group, the workers too: they ignore it,
    the request in flight is answered, and the service stops cleanly."""
    running = launch()
    base, process = running["base"], running["process"]
    thread, result = in_background(lambda: httpx.post(
        f"{base}/plan", content=slow.tobytes(), headers=BINARY, timeout=60))
    wait_busy(base)
    os.killpg(process.pid, signal.SIGINT)
    try:
        code = process.wait(timeout=60)
    except subprocess.TimeoutExpired:
        process.kill()
        raise AssertionError("the service did not stop after SIGINT") from None
    thread.join(timeout=60)
    assert result["value"].status_code == 200, result["value"].text[:300]
    assert code in (0, -signal.SIGINT, 130)


def test_a_bridge_that_fails_to_start_does_not_keep_the_process_alive():
    """The zenoh session opens, then declaring the subscriber fails (a key expression the
    settings' validation would refuse, forced past it): startup fails and the process exits,
    its session and pool given back, instead of hanging on the session's threads."""
    code = (
        "import uvicorn\n"
        "from service.app import create_app\n"
        "from service.settings import Settings\n"
        "if __name__ == '__main__':\n"
        f"    s = Settings(workers=1, zenoh_listen=['tcp/127.0.0.1:{free_port()}'],\n"
        "                 zenoh_scouting=False, log_level='error')\n"
        "    object.__setattr__(s, 'zenoh_robots', 'robot*')\n"
        f"    uvicorn.run(create_app(s), host='127.0.0.1', port={free_port()},\n"
        "                log_config=None, loop='asyncio')\n")
    try:
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail("the service kept running after its startup failed")
    assert result.returncode != 0
    assert b"Application startup failed" in result.stderr, result.stderr[-2000:]
