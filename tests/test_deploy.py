"""The cluster recipe and the nginx example: the Kubernetes manifests are valid resources
(kubernetes-validate's schemas, offline) that say what the service needs (probes on its routes
and port, a drain shorter than the grace period, a memory-backed /dev/shm, valid settings,
selectors that select); nginx, in front of two live replicas, passes a camera-sized cloud and
sends a request a busy replica refused (503) on to the other."""

import json
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import httpx
import kubernetes_validate
import numpy as np
import pytest
import yaml
from test_service_live import BINARY, free_port, in_background, launch, stop, wait_busy

from service.settings import Settings

import shapes

ROOT = Path(__file__).parent.parent
K8S = ROOT / "deploy" / "k8s"
KUBERNETES = "1.30.0"
KUSTOMIZATION = yaml.safe_load((K8S / "kustomization.yaml").read_text())
DOCUMENTS = [(name, doc) for name in KUSTOMIZATION["resources"]
             for doc in yaml.safe_load_all((K8S / name).read_text()) if doc]


def of_kind(kind: str) -> list[dict]:
    return [doc for _, doc in DOCUMENTS if doc["kind"] == kind]


def planners() -> list[dict]:
    return [d for d in of_kind("Deployment") if d["metadata"]["name"].startswith("boxgrasp")
            and d["metadata"]["name"] != "boxgrasp-router"]


def test_the_kustomization_lists_every_manifest():
    assert sorted(KUSTOMIZATION["resources"]) == sorted(
        p.name for p in K8S.glob("*.yaml") if p.name != "kustomization.yaml")


@pytest.mark.parametrize("index", range(len(DOCUMENTS)),
                         ids=[f"{n}:{d['kind']}/{d['metadata']['name']}" for n, d in DOCUMENTS])
def test_every_manifest_is_a_valid_kubernetes_resource(index):
    _, document = DOCUMENTS[index]
    kubernetes_validate.validate(document, KUBERNETES, strict=True)  # raises on a bad field


@pytest.mark.parametrize("deployment", planners(), ids=lambda d: d["metadata"]["name"])
def test_a_replica_pod_is_what_the_service_needs(deployment, monkeypatch):
    pod = deployment["spec"]["template"]["spec"]
    (container,) = pod["containers"]
    environment = {e["name"]: e["value"] for e in container["env"]}
    for key, value in environment.items():
        monkeypatch.setenv(key, value)
    settings = Settings()  # every setting valid (raises otherwise)
    assert "BOXGRASP_WORKERS" not in environment  # the workers follow the CPU limit
    ports = {p["name"]: p["containerPort"] for p in container["ports"]}
    assert ports["http"] == settings.port
    assert container["readinessProbe"]["httpGet"] == {"path": "/readyz", "port": "http"}
    assert container["livenessProbe"]["httpGet"] == {"path": "/healthz", "port": "http"}
    assert pod["terminationGracePeriodSeconds"] > settings.shutdown_grace_s
    assert pod["securityContext"]["runAsUser"] == 10001 and pod["securityContext"]["runAsNonRoot"]
    limits = container["resources"]["limits"]
    assert float(limits["cpu"]) >= 1 and limits["memory"]
    (shm,) = [m for m in container["volumeMounts"] if m["mountPath"] == "/dev/shm"]
    volume = next(v for v in pod["volumes"] if v["name"] == shm["name"])
    assert volume["emptyDir"]["medium"] == "Memory"
    router = next(s for s in of_kind("Service") if s["metadata"]["name"] == "boxgrasp-router")
    assert settings.zenoh_mode == "client"
    assert settings.zenoh_connect == [f"tcp/boxgrasp-router:{router['spec']['ports'][0]['port']}"]


def test_selectors_select_and_stream_groups_are_disjoint():
    labels = {d["metadata"]["name"]: d["spec"]["template"]["metadata"]["labels"]
              for d in of_kind("Deployment")}
    for deployment in of_kind("Deployment"):
        selector = deployment["spec"]["selector"]["matchLabels"]
        assert selector.items() <= labels[deployment["metadata"]["name"]].items()
    selected = [s["spec"]["selector"] for s in of_kind("Service")]
    selected += [p["spec"]["selector"]["matchLabels"] for p in of_kind("PodDisruptionBudget")]
    for selector in selected:
        assert any(selector.items() <= pod.items() for pod in labels.values()), selector
    (autoscaler,) = of_kind("HorizontalPodAutoscaler")
    assert autoscaler["spec"]["scaleTargetRef"]["name"] in labels
    queries = [d for d in planners() if d["spec"]["template"]["metadata"]["labels"]
               .get("boxgrasp/role") == "queries"]
    assert autoscaler["spec"]["scaleTargetRef"]["name"] in {d["metadata"]["name"]
                                                           for d in queries}
    robots = {}
    for deployment in planners():
        env = {e["name"]: e["value"]
               for e in deployment["spec"]["template"]["spec"]["containers"][0]["env"]}
        robots[deployment["metadata"]["name"]] = env["BOXGRASP_ZENOH_ROBOTS"]
        if env["BOXGRASP_ZENOH_ROBOTS"]:  # a stream group: one replica plans each cloud
            assert deployment["spec"]["replicas"] == 1
            assert deployment["spec"]["strategy"]["type"] == "Recreate"
    assert all(robots[d["metadata"]["name"]] == "" for d in queries)
    import zenoh

    groups = [zenoh.KeyExpr(f"boxgrasp/{r}/cloud") for r in robots.values() if r]
    assert len(groups) >= 2
    for i, a in enumerate(groups):
        for b in groups[i + 1:]:
            assert not a.intersects(b), f"{a} and {b} would both plan a robot's clouds"


# --- nginx -----------------------------------------------------------------------------------

NGINX = shutil.which("nginx") or "/usr/sbin/nginx"


def metric(base: str, status: str) -> int:
    text = httpx.get(f"{base}/metrics", timeout=5).text
    match = re.search(rf'^boxgrasp_requests_total\{{route="http",status="{status}"\}} (\S+)$',
                      text, re.M)
    return int(float(match.group(1))) if match else 0


@pytest.fixture(scope="module")
def proxied(tmp_path_factory):
    if not Path(NGINX).exists():
        pytest.skip("nginx is not installed (.ci/run installs Debian's nginx-light)")
    replicas = [launch(workers=1, queue_depth=0) for _ in range(2)]
    try:
        port = free_port()
        site = (ROOT / "deploy" / "nginx" / "boxgrasp.conf").read_text()
        ports = [r["base"].rsplit(":", 1)[1] for r in replicas]
        site = site.replace("127.0.0.1:8001", f"127.0.0.1:{ports[0]}")
        site = site.replace("127.0.0.1:8002", f"127.0.0.1:{ports[1]}")
        site = site.replace("listen 8000;", f"listen 127.0.0.1:{port};")
        prefix = tmp_path_factory.mktemp("nginx")
        (prefix / "logs").mkdir()
        (prefix / "site.conf").write_text(site)
        (prefix / "nginx.conf").write_text(
            "worker_processes 1;\nerror_log logs/error.log warn;\npid logs/nginx.pid;\n"
            "events { worker_connections 64; }\n"
            "http {\n  access_log off;\n  client_body_temp_path body;\n"
            "  proxy_temp_path proxy;\n  include site.conf;\n}\n")
        user = ["-g", "daemon off; user root;"]
        check = subprocess.run([NGINX, "-t", "-p", str(prefix), "-c", "nginx.conf", *user],
                               capture_output=True, text=True, timeout=30)
        assert check.returncode == 0, check.stderr
        process = subprocess.Popen([NGINX, "-p", str(prefix), "-c", "nginx.conf", *user],
                                   stderr=subprocess.PIPE)
        base = f"http://127.0.0.1:{port}"
        end = time.monotonic() + 20
        while time.monotonic() < end:
            try:
                httpx.get(f"{base}/healthz", timeout=1)
                break
            except httpx.HTTPError:
                time.sleep(0.1)
        yield {"base": base, "replicas": replicas}
        process.send_signal(signal.SIGQUIT)
        process.wait(timeout=20)
    finally:
        for replica in replicas:
            stop(replica["process"])


def test_nginx_passes_a_camera_sized_cloud(proxied):
    """A 640 x 480 camera's worth of points, 3.7 MB: over nginx's default 1 MB limit."""
    rng = np.random.default_rng(1)
    cloud = (rng.normal(size=(307_200, 3)) * [0.05, 0.04, 0.03] + [0, 0, 0.1]).astype("<f4")
    response = httpx.post(f"{proxied['base']}/plan?task=show", content=cloud.tobytes(),
                          headers=BINARY, timeout=60)
    assert response.status_code == 200, response.text[:300]
    assert response.json()["points"]["input"] == len(cloud)


def test_nginx_sends_a_refused_request_to_the_other_replica(proxied):
    busy, other = proxied["replicas"]
    rng = np.random.default_rng(0)
    slow = (rng.normal(size=(1_000_000, 3)) * [0.08, 0.05, 0.03]).astype("<f4")
    small = shapes.cloud("T", n=3000, seed=4).astype("<f4")
    refused, planned = metric(busy["base"], "503"), metric(other["base"], "200")
    thread, result = in_background(lambda: httpx.post(
        f"{busy['base']}/plan", content=slow.tobytes(), headers=BINARY, timeout=60))
    wait_busy(busy["base"])
    answers = [httpx.post(f"{proxied['base']}/plan?task=show", content=small.tobytes(),
                          headers=BINARY, timeout=30) for _ in range(4)]
    busy_still = httpx.get(f"{busy['base']}/readyz", timeout=5).json()["busy"]
    thread.join(timeout=60)
    assert [a.status_code for a in answers] == [200] * 4, [a.text[:200] for a in answers]
    assert all(json.loads(a.content)["pregrasps"] for a in answers)
    assert busy_still == 1, "the slow plan ended before the requests went through nginx"
    assert metric(busy["base"], "503") > refused  # nginx did try the busy one, and went on
    assert metric(other["base"], "200") - planned == 4
    assert result["value"].status_code == 200
