"""The HTTP service in-process (FastAPI's TestClient, real worker processes)."""

import base64
import io

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.decoders import pointcloud2_cdr
from service.settings import Settings

import shapes

CAMERA = "0.5,0.4,0.6"


@pytest.fixture(scope="module")
def client():
    settings = Settings(workers=1, zenoh=False, max_points=50_000, max_body_bytes=2_000_000)
    with TestClient(create_app(settings)) as client:
        yield client


@pytest.fixture(scope="module")
def cloud():
    return shapes.cloud("T", n=4000, seed=2).astype(np.float32)


def binary(client, body, kind, query=f"viewpoint={CAMERA}&up=0,0,1"):
    return client.post(f"/plan?{query}", content=body, headers={"content-type": kind})


def test_json_request(client, cloud):
    response = client.post("/plan", json={"points": cloud.tolist(), "viewpoint": [0.5, 0.4, 0.6],
                                          "up": [0, 0, 1], "task": "pick"},
                           headers={"x-request-id": "abc123"})
    assert response.status_code == 200, response.text
    plan = response.json()
    assert plan["request_id"] == "abc123" and response.headers["x-request-id"] == "abc123"
    assert plan["stages"][0]["name"] == "task" and plan["boxes"]
    assert plan["points"]["input"] == len(cloud)
    assert plan["versions"]["model"]
    for grasp in plan["pregrasps"]:
        assert len(grasp["quaternion"]) == 4 and len(grasp["position"]) == 3
    b64 = base64.b64encode(cloud.astype("<f4").tobytes()).decode()
    again = client.post("/plan", json={"points_b64": b64, "viewpoint": [0.5, 0.4, 0.6],
                                       "up": [0, 0, 1]})
    assert again.status_code == 200
    assert again.json()["stages"] == plan["stages"] or again.json()["boxes"] == plan["boxes"]


def encodings(cloud):
    from plyfile import PlyData, PlyElement
    from pypcd4 import Encoding, PointCloud

    out = {"application/octet-stream": cloud.astype("<f4").tobytes()}
    buffer = io.BytesIO()
    np.save(buffer, cloud)
    out["application/x-npy"] = buffer.getvalue()
    for encoding in (Encoding.ASCII, Encoding.BINARY, Encoding.BINARY_COMPRESSED):
        buffer = io.BytesIO()
        PointCloud.from_xyz_points(cloud).save(buffer, encoding=encoding)
        out[f"application/pcd;{encoding.value}"] = buffer.getvalue()
    vertex = np.zeros(len(cloud), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    for i, axis in enumerate("xyz"):
        vertex[axis] = cloud[:, i]
    for text in (True, False):
        buffer = io.BytesIO()
        PlyData([PlyElement.describe(vertex, "vertex")], text=text).write(buffer)
        out[f"application/ply;{'ascii' if text else 'binary'}"] = buffer.getvalue()
    return out


def test_every_binary_format_gives_the_same_plan(client, cloud):
    plans = {}
    for kind, body in encodings(cloud).items():
        response = binary(client, body, kind)
        assert response.status_code == 200, (kind, response.text)
        plans[kind] = response.json()
    reference = plans["application/octet-stream"]
    for kind, plan in plans.items():
        assert plan["points"]["input"] == len(cloud), kind
        assert np.allclose([b["extents"] for b in plan["boxes"]],
                           [b["extents"] for b in reference["boxes"]], atol=1e-5), kind


def test_query_options_reach_the_planner(client, cloud):
    body = cloud.astype("<f4").tobytes()
    narrow = binary(client, body, "application/octet-stream",
                    f"viewpoint={CAMERA}&hand.max_opening=0.01&max_results=3").json()
    assert narrow["pregrasps"] == [] and "size filter" in narrow["explanation"]
    limited = binary(client, body, "application/octet-stream",
                     f"viewpoint={CAMERA}&max_results=1&filters.visibility.enabled=false").json()
    assert len(limited["pregrasps"]) <= 1


def test_non_finite_points_are_dropped_and_counted(client, cloud):
    points = cloud.copy()
    points[:11] = np.nan
    plan = binary(client, points.astype("<f4").tobytes(), "application/octet-stream").json()
    assert plan["points"]["nonfinite"] == 11 and plan["points"]["object"] == len(cloud) - 11


@pytest.mark.parametrize(
    ("body", "kind", "query", "status", "field"),
    [
        (b"abc", "text/csv", "", 415, "content-type"),
        (b"", None, "", 415, "content-type"),
        (b"x" * 2_000_001, "application/octet-stream", "", 413, "body"),
        (b"\x00" * 13, "application/octet-stream", "", 422, "body"),
        (b"not npy", "application/x-npy", "", 422, "body"),
        (b"VERSION .7\nFIELDS x y", "application/pcd", "", 422, "body"),
        (b"ply\nformat nonsense", "application/ply", "", 422, "body"),
        (np.zeros((60_000, 3), "<f4").tobytes(), "application/octet-stream", "", 413, "points"),
        (np.zeros((10, 3), "<f4").tobytes(), "application/octet-stream", "task=juggle", 422,
         "task"),
        (np.zeros((10, 3), "<f4").tobytes(), "application/octet-stream", "up=1,2", 422, "up"),
        (np.zeros((10, 3), "<f4").tobytes(), "application/octet-stream", "gain=2", 422, "gain"),
        (np.full((10, 3), np.nan, "<f4").tobytes(), "application/octet-stream", "", 422,
         "points"),
        (b"--x\r\n", "multipart/form-data; boundary=x", "", 422, "left"),
    ],
)
def test_bad_input_is_a_clear_4xx(client, body, kind, query, status, field):
    headers = {"content-type": kind} if kind else {}
    response = client.post(f"/plan?{query}", content=body, headers=headers)
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert error["code"] and error["message"]
    assert error.get("field") == field


def test_json_errors_name_the_field(client):
    response = client.post("/plan", json={"points": [[0, 0, 0]] * 10, "task": "juggle"})
    assert response.status_code == 422
    error = response.json()["error"]
    assert error["field"] == "task" and "'pick'" in error["message"]
    response = client.post("/plan", content=b"{not json", headers={"content-type":
                                                                   "application/json"})
    assert response.status_code == 422 and response.json()["error"]["field"] == "body"
    response = client.post("/plan", json={"viewpoint": [0, 0, 0]})
    assert response.status_code == 422 and response.json()["error"]["field"] == "points"


def test_the_manuals_example_plans(client):
    """The request example /docs offers ("Try it out") is answered with pre-grasps."""
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    (example,) = schemas["PlanRequest"]["examples"]
    response = client.post("/plan", json=example)
    assert response.status_code == 200, response.text
    assert response.json()["pregrasps"], response.json()["explanation"]


def test_operations_endpoints(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["status"] == "ready"
    assert len(ready.json()["pids"]) == 1
    models = ready.json()["models"]
    assert ready.json()["model"] == models["parallel_jaw"]["model"] and set(models) == {
        "parallel_jaw", "three_finger", "five_finger"}
    # No model of their own is shipped for the other hands: they say they borrow the jaw's.
    assert all(m["model_taught_with"] == "parallel_jaw" for m in models.values())
    metrics = client.get("/metrics").text
    assert 'boxgrasp_requests_total{route="http",status="200"}' in metrics
    assert "boxgrasp_stage_seconds_bucket" in metrics
    assert "boxgrasp_queue_depth" in metrics and "boxgrasp_worker_restarts" in metrics
    spec = client.get("/openapi.json").json()
    content = spec["paths"]["/plan"]["post"]["requestBody"]["content"]
    assert {"application/json", "application/octet-stream", "application/pcd"} <= set(content)
    assert "PlanRequest" in spec["components"]["schemas"]


def test_pointcloud2_cdr_round_trip(cloud):
    from service.decoders import from_pointcloud2_cdr

    decoded = from_pointcloud2_cdr(pointcloud2_cdr(cloud))
    assert np.allclose(decoded, cloud)


@pytest.fixture(scope="module")
def rendered():
    from boxgrasp.teacher.render import Scene, StereoCamera

    camera = StereoCamera(eye=(0.38, -0.3, 0.37))
    world = Scene(seed=1)
    world.add_mesh("paper_duck", (0.0, 0.0), yaw=0.5)
    world.settle()
    left, right, depth, _ = world.stereo(camera)
    world.close()
    return camera, left, right, depth


def png(image):
    import cv2

    ok, data = cv2.imencode(".png", image[:, :, ::-1] if image.ndim == 3 else image)
    assert ok
    return data.tobytes()


def test_stereo_pair_and_depth_image_over_multipart(client, rendered):
    import json as js

    camera, left, right, depth = rendered
    calibration = {**camera.calibration(), "camera_to_world": camera.camera_to_world().tolist()}
    request = {"up": [0, 0, 1], "task": "show", "stereo": {"near": 0.3, "far": 1.5}}
    files = {"left": ("left.png", png(left), "image/png"),
             "right": ("right.png", png(right), "image/png")}
    data = {"calibration": js.dumps(calibration), "request": js.dumps(request)}
    response = client.post("/plan", files=files, data=data)
    assert response.status_code == 200, response.text
    plan = response.json()
    assert plan["scene"]["objects"] == 1 and plan["scene"]["plane_points"] > 100_000
    assert plan["stages"][0]["kept"] == 24 and plan["boxes"]
    millimetres = np.round(depth * 1000).astype(np.uint16)
    response = client.post("/plan", files={"depth": ("d.png", png(millimetres), "image/png")},
                           data=data)
    assert response.status_code == 200, response.text
    assert response.json()["scene"]["objects"] == 1
    # Sizes that disagree with the calibration are a 422 naming the image.
    small = {"left": ("l.png", png(left[::2, ::2]), "image/png"),
             "right": ("r.png", png(right[::2, ::2]), "image/png")}
    response = client.post("/plan", files=small, data=data)
    assert response.status_code == 422 and response.json()["error"]["field"] == "left"
    assert "320x240" in response.json()["error"]["message"]
    response = client.post("/plan", files={"left": ("l.png", b"nope", "image/png"),
                                           "right": ("r.png", b"nope", "image/png")}, data=data)
    assert response.status_code == 422 and response.json()["error"]["field"] == "left"
    response = client.post("/plan", files=files, data={"request": js.dumps(request)})
    assert response.status_code == 422 and response.json()["error"]["field"] == "calibration"


def test_big_clouds_reach_the_worker_through_one_block_that_grows():
    import asyncio
    import json
    import time
    from multiprocessing.shared_memory import SharedMemory

    from boxgrasp import plan
    from service.pool import SHARED_MEMORY_BYTES, SHARED_MEMORY_STEP, Job, Pool

    clouds = [shapes.cloud("T", n=n, seed=seed).astype(np.float32)  # 360 kB, then 1.44 MB
              for n, seed in ((30_000, 1), (120_000, 2), (30_000, 3))]  # (the block grows)
    assert all(c.nbytes > SHARED_MEMORY_BYTES for c in clouds)

    async def run():
        pool = Pool(1, 1, warm=False)
        await pool.start()
        worker = next(iter(pool.workers))
        names, bodies = [], []
        try:
            for index, points in enumerate(clouds):
                reply = await pool.submit(Job(str(index), points, {"up": [0, 0, 1]}),
                                          time.monotonic() + 60)
                assert reply.kind == "ok", reply.error
                names.append(worker.block.name)
                bodies.append(json.loads(reply.body))
            assert worker.block.size % SHARED_MEMORY_STEP == 0
            assert worker.block.size >= clouds[1].nbytes
        finally:
            await pool.close()
        return names, bodies

    names, bodies = asyncio.run(run())
    assert names[0] != names[1] == names[2]  # grown once, then kept
    for points, body in zip(clouds, bodies, strict=True):  # each job planned on its own points
        expected = json.loads(plan(points, up=[0, 0, 1]).model_dump_json())
        assert body["boxes"] == expected["boxes"]
        assert body["points"]["input"] == len(points)
    for name in set(names):  # the pool unlinked its blocks when it stopped
        with pytest.raises(FileNotFoundError):
            SharedMemory(name=name)


def test_bad_settings_are_a_usage_error_naming_the_setting(capsys, monkeypatch):
    from service.main import parse_args

    with pytest.raises(SystemExit) as stopped:
        parse_args(["--zenoh-robots", "arm*"])  # `*` inside a name is not a key expression
    assert stopped.value.code == 2
    error = capsys.readouterr().err
    assert "zenoh_robots" in error and "$*" in error
    assert parse_args(["--zenoh-robots", "arm-$*"]).zenoh_robots == "arm-$*"
    monkeypatch.setenv("BOXGRASP_WORKERS", "0")
    with pytest.raises(SystemExit):
        parse_args([])
    assert "workers" in capsys.readouterr().err


def test_workers_default_to_the_cgroup_cpu_quota(tmp_path):
    import os

    from service.settings import available_cpus

    cores = len(os.sched_getaffinity(0))
    v2 = tmp_path / "v2"
    v2.mkdir()
    (v2 / "cpu.max").write_text("150000 100000\n")  # 1.5 CPUs: 2 workers
    assert available_cpus(v2) == min(cores, 2)
    (v2 / "cpu.max").write_text("max 100000\n")  # no limit
    assert available_cpus(v2) == cores
    v1 = tmp_path / "v1" / "cpu"
    v1.mkdir(parents=True)
    (v1 / "cpu.cfs_quota_us").write_text("100000\n")
    (v1 / "cpu.cfs_period_us").write_text("100000\n")
    assert available_cpus(v1.parent) == 1
    (v1 / "cpu.cfs_quota_us").write_text("-1\n")  # v1's "no limit"
    assert available_cpus(v1.parent) == cores
    assert available_cpus(tmp_path / "none") == cores
    assert Settings().workers == available_cpus()


def test_a_cloud_too_big_for_dev_shm_goes_through_the_pipe(monkeypatch):
    """A container's /dev/shm is 64 MB by default: a block past it would kill the worker
    with SIGBUS at the first write. With no room, the cloud travels through the pipe."""
    import asyncio
    import time

    from service import pool as pools

    monkeypatch.setattr(pools, "_shm_free", lambda: 0)
    points = shapes.cloud("T", n=30_000, seed=1).astype(np.float32)
    assert points.nbytes > pools.SHARED_MEMORY_BYTES

    async def run():
        pool = pools.Pool(1, 1, warm=False)
        await pool.start()
        try:
            reply = await pool.submit(pools.Job("big", points, {"up": [0, 0, 1]}),
                                      time.monotonic() + 60)
            return reply, next(iter(pool.workers)).block
        finally:
            await pool.close()

    reply, block = asyncio.run(run())
    assert reply.kind == "ok", reply.error
    assert block is None


def test_idle_workers_promised_to_earlier_heads_count_against_the_queue():
    """Requests whose heads came together each hold a place until their bodies are read: with
    2 idle workers and a queue of 4, the seventh is refused at once (503), not admitted to
    wait past its deadline; a place given back is taken again."""
    import asyncio
    import time

    from service.pool import Busy, Pool

    async def run():
        pool = Pool(2, 4, warm=False)
        await pool.start()
        try:
            deadline = time.monotonic() + 60
            held = [pool.reserve(deadline) for _ in range(6)]
            with pytest.raises(Busy, match="queue depth 4"):
                pool.reserve(deadline)
            assert pool.expected_wait() > 0
            held.pop().release()
            held.append(pool.reserve(deadline))
            for reservation in held[:4]:
                reservation.release()
            assert pool.expected_wait() > 0  # two heads hold both idle workers
            held[4].release()
            assert pool.expected_wait() == 0.0  # one head, two idle workers
        finally:
            for reservation in held:
                reservation.release()
            await pool.close()

    asyncio.run(run())
