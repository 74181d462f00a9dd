"""Prometheus metrics of one service instance (its own registry, so tests can make many)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

STAGES = ("depth", "stereo", "scene", "decompose", "hypotheses", "filters", "projection", "rank",
          "answer")


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter("boxgrasp_requests", "Requests by route, transport and status",
                                ["route", "status"], registry=self.registry)
        self.latency = Histogram(
            "boxgrasp_request_seconds", "Request latency by route", ["route"],
            buckets=(0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 30),
            registry=self.registry)
        self.stage = Histogram(
            "boxgrasp_stage_seconds", "Time per plan() stage", ["stage"],
            buckets=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 5),
            registry=self.registry)
        self.queue = Gauge("boxgrasp_queue_depth", "Requests waiting for a worker",
                           registry=self.registry)
        self.busy = Gauge("boxgrasp_workers_busy", "Workers planning now",
                          registry=self.registry)
        self.restarts = Gauge("boxgrasp_worker_restarts", "Workers replaced since start",
                              registry=self.registry)

    def observe_plan(self, timings: dict[str, float]) -> None:
        for stage in STAGES:
            if stage in timings:
                self.stage.labels(stage).observe(timings[stage] / 1e3)
