"""Benchmark: the service end to end, all in one run, against in-process plan() on the same
clouds. Starts `python -m service` on loopback (HTTP and a zenoh peer), then measures:

* P50 / P99 latency for a 10k- and an 86k-point cloud via HTTP binary (float32; the standard
  library's client, and httpx), HTTP JSON and the zenoh queryable, and the typed clients, next
  to plan() in this process;
* throughput (plans/s) of 1 and of 2 workers under 4 concurrent clients.

    python bench/service.py [--requests 40] [--json PATH]

The JSON body (points to 5 decimals, as a controller writes them) is serialised once,
outside the timing. Targets (issue 5): binary HTTP adds <= 10 % + 3 ms over in-process
(printed on each row, with the paired median: each request's time minus the in-process plan
of the same round); zenoh no more than HTTP; 2 workers >= 1.8x the throughput of one;
(issue 17) JSON <= 1.2x the binary request + 5 ms. On this 2-core machine the benchmark
itself shares the cores with the workers, which flatters nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from http.client import HTTPConnection
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _timing import interleaved  # noqa: E402, I001  (one BLAS thread: before numpy)
import httpx  # noqa: E402
import numpy as np  # noqa: E402

from boxgrasp import plan  # noqa: E402
from boxgrasp.teacher.clouds import view_cloud  # noqa: E402
from clients.client import HttpClient, ZenohClient  # noqa: E402

CAMERA = [0.35, -0.25, 0.35]
OPTIONS = {"viewpoint": CAMERA, "up": [0, 0, 1], "task": "show", "hand": {"max_opening": 0.15}}
QUERY = "viewpoint=0.35,-0.25,0.35&up=0,0,1&task=show&hand.max_opening=0.15"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zenoh_bytes(client: ZenohClient, body: bytes) -> bytes:
    """The queryable's JSON answer to a float32 cloud, as raw bytes (the zenoh twin of the
    ``http_binary`` row, which does not parse the answer either)."""
    replies = list(client.session.get(f"{client.prefix}/plan?{QUERY.replace('&', ';')}",
                                      payload=body, encoding="application/octet-stream",
                                      timeout=60))
    if not replies or replies[0].ok is None:
        raise RuntimeError("the zenoh query failed")
    return replies[0].ok.payload.to_bytes()


def raw_post(connection: HTTPConnection, body: bytes) -> bytes:
    """POST a float32 cloud on a kept-alive connection; the answer's bytes."""
    connection.request("POST", f"/plan?{QUERY}", body=body,
                       headers={"content-type": "application/octet-stream"})
    response = connection.getresponse()
    answer = response.read()
    if response.status != 200:
        raise RuntimeError(f"HTTP {response.status}: {answer[:200]!r}")
    return answer


def start(workers: int, zenoh: list[str] | None = None, queue_depth: int = 16, **env: str):
    """`python -m service` on free loopback ports, ready; ``zenoh`` replaces the zenoh flags (a
    peer listening on a free port), ``env`` adds BOXGRASP_* variables."""
    http_port, zenoh_port = free_port(), free_port()
    if zenoh is None:
        zenoh = ["--zenoh-listen", f"tcp/127.0.0.1:{zenoh_port}", "--no-zenoh-scouting"]
    process = subprocess.Popen(
        [sys.executable, "-m", "service", "--port", str(http_port), "--workers", str(workers),
         "--queue-depth", str(queue_depth), *zenoh, "--log-level", "error"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env=dict(os.environ, OMP_NUM_THREADS="1",
                 **{f"BOXGRASP_{k.upper()}": v for k, v in env.items()}))
    base = f"http://127.0.0.1:{http_port}"
    end = time.monotonic() + 120
    while time.monotonic() < end:
        try:
            if httpx.get(f"{base}/readyz", timeout=1).status_code == 200:
                return process, base, f"tcp/127.0.0.1:{zenoh_port}"
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    process.kill()
    raise SystemExit("the service did not start")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--requests", type=int, default=40, help="per measurement")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    clouds = {n: view_cloud("paper_duck", n, camera_position=CAMERA, seed=3).astype("<f4")
              for n in (10_000, 86_000)}
    results: dict = {"latency_ms": {}, "throughput_per_s": {}}
    process, base, endpoint = start(workers=1)
    try:
        http = httpx.Client(base_url=base, timeout=60)
        host, port = base.removeprefix("http://").split(":")
        raw = HTTPConnection(host, int(port), timeout=60)
        http_client = HttpClient(base, timeout=60)
        zenoh_client = ZenohClient([endpoint])
        time.sleep(0.5)
        for n, cloud in clouds.items():
            # The JSON body is made once, outside the timing: the client's own encoder is not
            # the service's cost (httpx's json= would spend ~0.2 s in json.dumps per request).
            body = cloud.tobytes()
            text = json.dumps({"points": np.round(cloud.astype(float), 5).tolist(),
                               **OPTIONS}).encode()
            rows = {
                "in_process": lambda c=cloud: plan(c, **OPTIONS),
                # Raw bytes over a kept-alive connection of the standard library's thin client
                # (as curl would); the same through httpx, which spends about 2.4 ms of CPU
                # per request of its own.
                "http_binary": lambda b=body: raw_post(raw, b),
                "http_binary_httpx": lambda b=body: http.post(
                    f"/plan?{QUERY}", content=b,
                    headers={"content-type": "application/octet-stream"}).raise_for_status(),
                "http_json": lambda t=text: http.post(
                    "/plan", content=t, headers={"content-type": "application/json"}
                ).raise_for_status(),
                "zenoh": lambda b=body: zenoh_bytes(zenoh_client, b),
                # The typed clients: the same, plus building the request and parsing the
                # answer into the shared models.
                "http_client": lambda c=cloud: http_client.plan(c, **OPTIONS),
                "zenoh_client": lambda c=cloud: zenoh_client.plan(c, **OPTIONS),
            }
            times = interleaved(rows, args.requests)
            # "paired": the median over rounds of each request's time minus the in-process
            # plan() of the same round, less swayed by the machine's drift than a difference
            # of medians.
            measured = {name: {"p50": float(np.percentile(t, 50)),
                               "p99": float(np.percentile(t, 99)),
                               "paired": float(np.median(t - times["in_process"]))}
                        for name, t in times.items()}
            results["latency_ms"][n] = measured
            base = measured["in_process"]["p50"]
            for name, row in measured.items():
                extra = row["p50"] - base
                print(f"{n:>6} points {name:>12}: p50 {row['p50']:7.2f} ms  p99 {row['p99']:7.2f}"
                      f" ms  (+{extra:6.2f} ms, {100 * extra / base:+5.1f} % over in-process;"
                      f" paired +{row['paired']:6.2f} ms)  target +{0.1 * base + 3:5.2f} ms")
            binary, text_ms = measured["http_binary_httpx"]["p50"], measured["http_json"]["p50"]
            results.setdefault("json_over_binary", {})[n] = text_ms / binary
            print(f"{n:>6} points JSON / binary (httpx): {text_ms / binary:.2f}x, "
                  f"{text_ms - binary:+.1f} ms (target <= 1.2x + 5 ms: "
                  f"{'met' if text_ms <= 1.2 * binary + 5 else 'missed'})")
        zenoh_client.close()
        http_client.close()
        http.close()
        raw.close()
    finally:
        process.terminate()
        process.wait(timeout=30)
    body = clouds[86_000].tobytes()
    for workers in (1, 2):
        process, base, _ = start(workers)
        try:
            with httpx.Client(base_url=base, timeout=60) as http:
                def one() -> None:
                    http.post(f"/plan?{QUERY}", content=body,
                              headers={"content-type": "application/octet-stream"}
                              ).raise_for_status()
                one()
                start_time = time.perf_counter()
                with ThreadPoolExecutor(4) as pool:
                    list(pool.map(lambda _: one(), range(args.requests)))
                rate = args.requests / (time.perf_counter() - start_time)
        finally:
            process.terminate()
            process.wait(timeout=30)
        results["throughput_per_s"][workers] = rate
        print(f"throughput, {workers} worker(s), 86k points: {rate:6.2f} plans/s")
    one, two = results["throughput_per_s"][1], results["throughput_per_s"][2]
    print(f"2 workers / 1 worker: {two / one:.2f}x  (target >= 1.8x)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
