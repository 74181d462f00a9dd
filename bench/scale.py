"""Benchmark: replicas on one zenoh router, on loopback — what each topology computes and how
calls spread. A router (a zenoh session in router mode, as zenohd) and N replicas in client
mode, one worker each (as docker/compose.yaml and deploy/k8s run them):

* plain ``get`` on the shared ``boxgrasp/plan``: replies and plans computed (from each
  replica's /metrics) — one plan per query;
* the typed :class:`ZenohClient`: calls per replica, sequential and from C callers at once;
* throughput (plans/s) of C concurrent callers over 1 replica and over N, the ratio in the
  same run;
* a streamed cloud on ``boxgrasp/<robot>/cloud``: plans computed with every replica matching
  all robots (the default ``*``), and with the robots split between them.

    python bench/scale.py [--replicas 3] [--calls 30] [--json PATH]

Target (issue 16): N=3 replicas of 1 worker >= 2.5x one replica — on a machine with the cores
for it. On a 2-core machine three planners share two cores with the clients: the ratio shows
the spread, not capacity.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import httpx  # noqa: E402
import zenoh  # noqa: E402

from boxgrasp.teacher.clouds import view_cloud  # noqa: E402
from clients.client import ZenohClient, query_options  # noqa: E402
from service import free_port, start  # noqa: E402  (bench/service.py)

PLANS = re.compile(r'^boxgrasp_stage_seconds_count\{stage="decompose"\} (\S+)$', re.M)
OPTIONS = {"viewpoint": [0.35, -0.25, 0.35], "up": [0, 0, 1], "task": "show"}


def planned(base: str) -> int:
    match = PLANS.search(httpx.get(f"{base}/metrics", timeout=5).text)
    return int(float(match.group(1))) if match else 0


def session(mode: str, **endpoints) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    for kind, endpoint in endpoints.items():
        config.insert_json5(f"{kind}/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def replicas_of(n: int, endpoint: str, robots: list[str]):
    return [start(1, ["--zenoh-mode", "client", "--zenoh-connect", endpoint,
                      "--no-zenoh-scouting"], zenoh_robots=robots[i])
            for i in range(n)]


def stop(processes, router: zenoh.Session) -> None:
    """SIGTERM every replica, wait for each to drain, close the router."""
    for process, _, _ in processes:
        process.send_signal(signal.SIGTERM)
    for process, _, _ in processes:
        process.wait(timeout=60)
    router.close()


def await_replicas(client: ZenohClient, n: int, timeout: float = 10.0) -> None:
    """Until ``client`` has seen ``n`` replicas' liveliness tokens (at most ``timeout`` s)."""
    end = time.monotonic() + timeout
    while len(client.replicas) < n and time.monotonic() < end:
        time.sleep(0.05)


def spread(bases, before) -> list[int]:
    return [planned(b) - a for b, a in zip(bases, before, strict=True)]


def throughput(endpoint: str, body, callers: int, calls: int, n: int) -> float:
    with ZenohClient([endpoint], timeout=60, retries=50) as client:
        await_replicas(client, n)
        done = []

        def call():
            for _ in range(calls // callers):
                done.append(client.plan(body, **OPTIONS))
        threads = [threading.Thread(target=call) for _ in range(callers)]
        start_time = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=600)
        return len(done) / (time.perf_counter() - start_time)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--replicas", type=int, default=3)
    parser.add_argument("--calls", type=int, default=30)
    parser.add_argument("--callers", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    points = view_cloud("paper_duck", 10_000, seed=3).astype("<f4")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = session("router", listen=endpoint)
    results: dict = {"replicas": args.replicas, "calls": args.calls, "points": len(points)}
    processes = []
    try:
        # One replica first: the baseline of the throughput ratio.
        processes = replicas_of(1, endpoint, ["*"])
        results["throughput_1"] = throughput(endpoint, points, args.callers, args.calls, 1)
        processes += replicas_of(args.replicas - 1, endpoint, ["*"] * args.replicas)
        bases = [base for _, base, _ in processes]

        querier = session("peer", connect=endpoint)
        time.sleep(0.5)
        before = [planned(b) for b in bases]
        replies = 0
        selector = "boxgrasp/plan?" + ";".join(f"{k}={v}" for k, v in query_options(OPTIONS))
        for _ in range(20):
            replies += len(list(querier.get(selector, payload=points.tobytes(),
                                            encoding="application/octet-stream", timeout=60)))
        results["plain_get"] = {"queries": 20, "replies": replies,
                                "plans": spread(bases, before)}

        before = [planned(b) for b in bases]
        with ZenohClient([endpoint], timeout=60) as client:
            await_replicas(client, args.replicas)
            for _ in range(args.calls):
                client.plan(points, **OPTIONS)
        results["typed_sequential"] = {"calls": args.calls, "plans": spread(bases, before)}

        before = [planned(b) for b in bases]
        results[f"throughput_{args.replicas}"] = throughput(endpoint, points, args.callers,
                                                            args.calls, args.replicas)
        results["typed_concurrent"] = {"calls": args.calls, "callers": args.callers,
                                       "plans": spread(bases, before)}
        results["ratio"] = results[f"throughput_{args.replicas}"] / results["throughput_1"]

        # Streams: one cloud on robot-1's key, every replica matching all robots.
        before = [planned(b) for b in bases]
        querier.put("boxgrasp/robot-1/cloud", points.tobytes(),
                    encoding="application/octet-stream")
        time.sleep(3)
        results["stream_all_match"] = {"clouds": 1, "plans": spread(bases, before)}
        querier.close()
    finally:
        stop(processes, router)

    # Streams split by robots: each replica its own group.
    router = session("router", listen=endpoint)
    try:
        groups = [f"robot-{i}" for i in range(args.replicas)]
        processes = replicas_of(args.replicas, endpoint, groups)
        bases = [base for _, base, _ in processes]
        publisher = session("peer", connect=endpoint)
        time.sleep(0.5)
        before = [planned(b) for b in bases]
        for group in groups:
            publisher.put(f"boxgrasp/{group}/cloud", points.tobytes(),
                          encoding="application/octet-stream")
        time.sleep(3)
        results["stream_split"] = {"clouds": len(groups), "plans": spread(bases, before)}
        publisher.close()
    finally:
        stop(processes, router)

    width = max(len(k) for k in results)
    for key, value in results.items():
        print(f"{key:<{width}}  {value:.2f}" if isinstance(value, float) else
              f"{key:<{width}}  {value}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
