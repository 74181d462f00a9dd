"""The image, built and run: docker/build-offline.sh makes a Debian base with mmdebstrap and
builds docker/Dockerfile with podman (no container registry); the container answers /readyz and
plans on a published loopback port, runs as uid 10001, passes its own health check on the port
it was configured with (not 8000), and exits 0 on `podman stop`. Skipped, with the reason,
where podman cannot run here; podman is driven through docker/podman.sh, the flags the build
uses. Every loop is bounded in count and time."""

import json
import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import httpx
import pytest

import shapes

pytestmark = pytest.mark.slow

ROOT = Path(__file__).parent.parent
PODMAN = ["bash", str(ROOT / "docker" / "podman.sh")]
IMAGE = "boxgrasp:test"
PORT = 8123  # the service's port inside: not the image's default 8000


def podman(*args: str, timeout: float = 60, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run([*PODMAN, *args], capture_output=True, text=True, timeout=timeout)
    if check and done.returncode:
        raise AssertionError(f"podman {' '.join(args)}: exit {done.returncode}\n"
                             f"{done.stderr[-3000:]}")
    return done


def why_not() -> str | None:
    """Why podman cannot build and run the image here, or None."""
    for tool in ("podman", "mmdebstrap"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (bash .ci/run installs it)"
    try:
        info = podman("info", timeout=60, check=False)
    except subprocess.TimeoutExpired:
        return "`podman info` did not answer in 60 s"
    if info.returncode:
        lines = info.stderr.strip().splitlines() or ["(no output)"]
        return f"`podman info` failed: {lines[-1]}"
    return None


@pytest.fixture(scope="module")
def image() -> str:
    reason = why_not()
    if reason:
        pytest.skip(reason)
    try:
        built = subprocess.run(["bash", str(ROOT / "docker" / "build-offline.sh")],
                               env=dict(os.environ, IMAGE=IMAGE), cwd=ROOT,
                               capture_output=True, text=True, timeout=900)
    except subprocess.TimeoutExpired as error:
        raise AssertionError("docker/build-offline.sh did not finish in 900 s") from error
    assert built.returncode == 0, (built.stdout + built.stderr)[-4000:]
    return IMAGE


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Container:
    """`podman run -d` of the image, the service's port published on a free loopback port;
    removed on exit, whatever happened."""

    count = 0

    def __init__(self, image: str):
        Container.count += 1
        self.name = f"boxgrasp-test-{os.getpid()}-{Container.count}"
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        podman("run", "-d", "--name", self.name, "-e", f"BOXGRASP_PORT={PORT}",
               "-e", "BOXGRASP_WORKERS=1", "-p", f"127.0.0.1:{self.port}:{PORT}", image)

    def __enter__(self) -> "Container":
        return self

    def __exit__(self, *_) -> None:
        podman("rm", "--force", "--time", "0", self.name, check=False)

    def state(self, field: str) -> str:
        return podman("inspect", "--format", f"{{{{.State.{field}}}}}", self.name).stdout.strip()

    def logs(self) -> str:
        done = podman("logs", self.name, check=False)
        return (done.stdout + done.stderr)[-3000:]

    def wait_ready(self, timeout: float = 90.0) -> float:
        """Seconds until GET /readyz answers 200 (at most ``timeout``, 0.25 s apart)."""
        start = time.monotonic()
        for _ in range(int(timeout / 0.25)):
            try:
                if httpx.get(f"{self.base}/readyz", timeout=2).status_code == 200:
                    return time.monotonic() - start
            except httpx.HTTPError:
                pass
            if self.state("Running") != "true":
                raise AssertionError(f"the container exited:\n{self.logs()}")
            if time.monotonic() - start > timeout:
                break
            time.sleep(0.25)
        raise AssertionError(f"/readyz not 200 after {timeout} s:\n{self.logs()}")


@pytest.fixture(scope="module")
def running(image):
    with Container(image) as container:
        container.wait_ready()
        yield container


def test_the_container_plans_over_http(running):
    cloud = shapes.cloud("T", n=3000, seed=4).astype("<f4")
    response = httpx.post(f"{running.base}/plan", content=cloud.tobytes(), timeout=60,
                          headers={"content-type": "application/octet-stream"})
    assert response.status_code == 200, response.text[:2000]
    assert response.json()["pregrasps"]


def test_the_service_runs_as_uid_10001(running):
    assert podman("exec", running.name, "id", "-u").stdout.strip() == "10001"
    # PID 1 is the service itself (uvicorn in `boxgrasp serve`), not a shell around it.
    status = podman("exec", running.name, "cat", "/proc/1/status").stdout
    assert "\nUid:\t10001\t" in status


def test_the_health_check_asks_the_configured_port(image, running):
    check = json.loads(podman("image", "inspect", "--format", "{{json .Config.Healthcheck}}",
                              image).stdout)
    assert check and check["Test"][0] == "CMD-SHELL", check  # kept: a docker-format image
    assert podman("healthcheck", "run", running.name, check=False).returncode == 0
    # The same command with the image's default port fails here: nothing listens on 8000,
    # so the pass above came from BOXGRASP_PORT.
    wrong = podman("exec", "-e", "BOXGRASP_PORT=8000", running.name, "sh", "-c",
                   check["Test"][1], check=False)
    assert wrong.returncode != 0


def test_podman_stop_ends_the_service_cleanly(image):
    with Container(image) as container:
        container.wait_ready()
        start = time.monotonic()
        podman("stop", "--time", "40", container.name, timeout=90)
        assert time.monotonic() - start < 40, "SIGTERM did not end it: podman killed it"
        assert container.state("ExitCode") == "0", container.logs()
        assert "Application shutdown complete" in container.logs()
