"""Replicas that share the work: a zenoh router replica and two client replicas on loopback (one
worker each, as `docker/compose.yaml` runs them). A plain get is planned once, typed-client
calls spread over the replicas, a replica stopped or killed is left within a second, and the
HTTP client spreads over several URLs. Every loop is bounded in count and time."""

import json
import re
import signal
import threading
import time

import httpx
import pytest
import zenoh
from test_service_live import free_port, launch, stop

from clients.client import HttpClient, PlanError, ZenohClient

import shapes

PLANS = re.compile(r'^boxgrasp_stage_seconds_count\{stage="decompose"\} (\S+)$', re.M)


def planned(base: str) -> int:
    """Plans this replica computed (its decompose stage ran), from its /metrics."""
    match = PLANS.search(httpx.get(f"{base}/metrics", timeout=5).text)
    return int(float(match.group(1))) if match else 0


def counts(replicas) -> list[int]:
    return [planned(r["base"]) for r in replicas]


@pytest.fixture(scope="module")
def cloud():
    return shapes.cloud("T", n=2000, seed=3).astype("<f4")


@pytest.fixture(scope="module")
def cluster():
    """A router replica and two client replicas, each with one worker."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = launch(zenoh=["--zenoh-mode", "router", "--zenoh-listen", endpoint,
                           "--no-zenoh-scouting"])
    router["zenoh"] = endpoint
    members = [router]
    try:
        for _ in range(2):
            member = launch(zenoh=["--zenoh-mode", "client", "--zenoh-connect", endpoint,
                                   "--no-zenoh-scouting"])
            member["zenoh"] = endpoint
            members.append(member)
        yield members
    finally:
        for member in members:
            if member["process"].poll() is None:
                stop(member["process"])


def session_to(endpoint: str):
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


def wait_replicas(client: ZenohClient, n: int, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while len(client.replicas) < n and time.monotonic() < end:
        time.sleep(0.05)
    assert len(client.replicas) == n, f"{len(client.replicas)} replicas announced, not {n}"


def test_a_plain_get_on_the_shared_key_is_planned_once(cluster, cloud):
    before = counts(cluster)
    session = session_to(cluster[0]["zenoh"])
    try:
        for _ in range(20):
            replies = list(session.get("boxgrasp/plan?task=show", payload=cloud.tobytes(),
                                       encoding="application/octet-stream", timeout=30))
            assert len(replies) == 1 and replies[0].ok is not None
            assert json.loads(replies[0].ok.payload.to_bytes())["pregrasps"]
    finally:
        session.close()
    after = counts(cluster)
    assert sum(after) - sum(before) == 20, (before, after)


def test_typed_calls_spread_over_the_replicas(cluster, cloud):
    before = counts(cluster)
    with ZenohClient([cluster[0]["zenoh"]], timeout=30) as client:
        wait_replicas(client, 3)
        for _ in range(30):
            assert client.plan(cloud, task="show").pregrasps
    done = [a - b for a, b in zip(counts(cluster), before, strict=True)]
    assert sum(done) == 30, done
    assert min(done) >= 6, f"each replica should plan at least 20 % of 30 calls: {done}"


def test_calls_in_parallel_are_answered_by_the_idle_replicas(cluster, cloud):
    """Three callers at once: none is refused although each replica has one worker and no
    queue — a busy replica's 503 sends the call on to another."""
    results, errors = [], []
    with ZenohClient([cluster[0]["zenoh"]], timeout=30) as client:
        wait_replicas(client, 3)

        def call():
            try:
                for _ in range(4):
                    results.append(client.plan(cloud, task="show"))
            except PlanError as error:
                errors.append(error)
        threads = [threading.Thread(target=call) for _ in range(3)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=120)
    assert not errors and len(results) == 12


def test_the_http_client_spreads_over_urls_and_skips_a_dead_one(cluster, cloud):
    before = counts(cluster)
    dead = f"http://127.0.0.1:{free_port()}"
    with HttpClient([dead, *(r["base"] for r in cluster)], timeout=30) as client:
        for _ in range(6):
            assert client.plan(cloud, task="show").pregrasps
    done = [a - b for a, b in zip(counts(cluster), before, strict=True)]
    assert done == [2, 2, 2], done


def readiness(replica) -> dict:
    return httpx.get(f"{replica['base']}/readyz", timeout=5).json()


def test_one_replica_leads_the_shared_key(cluster):
    states = [readiness(r)["zenoh"] for r in cluster]
    assert [s["leader"] for s in states].count(True) == 1, states
    leader = next(s["zid"] for s in states if s["leader"])
    assert leader == min(s["zid"] for s in states)
    assert all(s["replicas"] == 3 for s in states), states


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL], ids=["stopped", "killed"])
def test_a_replica_that_goes_away_is_left_within_a_second(cluster, cloud, how):
    """SIGTERM takes the leader of the shared key if a client replica leads, else a client
    replica; SIGKILL then takes a client replica that is left. Typed calls and plain gets on the
    shared key are answered within a second of it going."""
    alive = [r for r in cluster[1:] if r["process"].poll() is None]
    victim = next((r for r in alive if readiness(r)["zenoh"]["leader"]), alive[-1])
    session = session_to(cluster[0]["zenoh"])
    with ZenohClient([cluster[0]["zenoh"]], timeout=30) as client:
        wait_replicas(client, len(alive) + 1)
        for _ in range(3):
            client.plan(cloud, task="show")
        victim["process"].send_signal(how)
        victim["process"].wait(timeout=40)
        gone = time.monotonic()
        slowest = 0.0
        for _ in range(6):
            start = time.monotonic()
            assert client.plan(cloud, task="show").pregrasps
            slowest = max(slowest, time.monotonic() - start)
        assert slowest < 1.0, f"a call took {slowest:.2f} s after the replica went away"
        assert len(client.replicas) == len(alive)
    try:
        answered = None
        while answered is None and time.monotonic() - gone < 1.0:
            replies = list(session.get("boxgrasp/plan?task=show", payload=cloud.tobytes(),
                                       encoding="application/octet-stream", timeout=1))
            answered = next((r for r in replies if r.ok is not None), None)
        assert answered is not None, "no plain get answered within 1 s of the replica going"
    finally:
        session.close()
    states = [readiness(r)["zenoh"] for r in cluster if r["process"].poll() is None]
    assert [s["leader"] for s in states].count(True) == 1, states


def test_a_replicas_load_that_counted_our_own_call_is_taken_down_when_it_is_answered():
    # The client's bookkeeping alone (no session): a load that arrived while our call to the
    # replica ran counted that call as busy; once the call is answered the replica is not
    # passed over for it. A load from before the call is another client's, and stays.
    from types import SimpleNamespace

    client = ZenohClient.__new__(ZenohClient)
    client._lock, client._turn, client._sampled = threading.Lock(), 0, {}
    client.replicas = {"a": 0.0, "b": 0.0}

    def load(zid, busy, workers=1):
        payload = json.dumps({"workers": workers, "busy": busy, "waiting": 0}).encode()
        client._on_load(SimpleNamespace(key_expr=f"boxgrasp/replicas/{zid}/load",
                                        payload=SimpleNamespace(to_bytes=lambda: payload)))

    start = time.monotonic()
    load("a", 1)  # while our call to a runs
    assert client._order()[-1] == "a"
    client._done("a", start)
    assert client.replicas["a"] == 0.0
    load("b", 2, workers=2)  # before our call to b began
    client._done("b", time.monotonic())
    assert client.replicas["b"] == 1.0
    assert client._order()[0] == "a"
