"""The transport-independent core of the service: decoded points and options in, the plan's
JSON bytes out, every failure as a :class:`ServiceError` with its HTTP status. HTTP and zenoh
both call :meth:`Service.plan`."""

from __future__ import annotations

import json
import logging
import time
import uuid

import numpy as np

from boxgrasp.errors import InputError
from service.metrics import Metrics
from service.pool import Busy, Job, Pool, PoolError
from service.settings import Settings

log = logging.getLogger("boxgrasp.service")


class ServiceError(Exception):
    """An error answer: HTTP ``status``, machine ``code``, a ``message``, maybe a ``field``."""

    def __init__(self, status: int, code: str, message: str, field: str | None = None,
                 headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.field = field
        self.headers = headers or {}

    def body(self) -> dict:
        error = {"code": self.code, "message": self.message, "status": self.status}
        if self.field:
            error["field"] = self.field
        return {"error": error}

    def json(self) -> bytes:
        return json.dumps(self.body()).encode()

    @classmethod
    def from_input(cls, error: InputError) -> ServiceError:
        return cls(422, error.code, error.message, error.field)


def new_request_id() -> str:
    return uuid.uuid4().hex


class Service:
    """Settings, metrics and the worker pool of one running service."""

    def __init__(self, settings: Settings, *, warm: bool = True) -> None:
        self.settings = settings
        self.metrics = Metrics()
        self.pool = Pool(settings.workers, settings.queue_depth, warm=warm)

    async def start(self) -> None:
        await self.pool.start()

    async def close(self) -> None:
        await self.pool.close(self.settings.shutdown_grace_s)

    def check_points(self, points: np.ndarray) -> np.ndarray:
        """``(N, 3)``, or ``(H, W, 3)`` organized; at most ``max_points`` of them."""
        if points.ndim not in (2, 3) or points.shape[-1] != 3:
            raise ServiceError(422, "bad_shape", f"points must be (N, 3) or (H, W, 3), got "
                               f"{points.shape}", "points")
        count = int(np.prod(points.shape[:-1]))
        if count > self.settings.max_points:
            raise ServiceError(413, "too_many_points",
                               f"{count} points exceed the limit of "
                               f"{self.settings.max_points}", "points")
        return points

    async def plan(self, points: np.ndarray | None, options: dict, *, request_id: str,
                   route: str, images: dict | None = None,
                   calibration: dict | None = None) -> bytes:
        """Plan on the pool — from points, or from encoded images and their calibration;
        returns the plan's JSON bytes or raises :class:`ServiceError`."""
        start = time.perf_counter()
        status = 200
        try:
            if points is not None:
                self.check_points(points)
            deadline_ms = min(self.settings.deadline_ms,
                              options.get("deadline_ms") or self.settings.deadline_ms)
            self.metrics.queue.set(self.pool.waiting)
            try:
                reply = await self.pool.submit(Job(request_id, points, options, images,
                                                   calibration),
                                               time.monotonic() + deadline_ms / 1e3)
            except Busy as error:
                raise ServiceError(503, error.code, str(error), headers={
                    "Retry-After": str(self.settings.retry_after_s)}) from None
            except PoolError as error:
                raise ServiceError(error.status, error.code, str(error)) from None
            finally:
                self.metrics.queue.set(self.pool.waiting)
                self.metrics.restarts.set(self.pool.restarts)
            if reply.kind == "input_error":
                error = reply.error or {}
                raise ServiceError(422, error.get("code", "invalid"), error.get("message", ""),
                                   error.get("field"))
            if reply.kind != "ok":
                raise ServiceError(500, "internal", (reply.error or {}).get("message", ""))
            self.metrics.observe_plan(reply.timings or {})
            return reply.body
        except ServiceError as error:
            status = error.status
            raise
        finally:
            elapsed = time.perf_counter() - start
            self.metrics.requests.labels(route, str(status)).inc()
            self.metrics.latency.labels(route).observe(elapsed)
            log.info("plan", extra={"request_id": request_id, "route": route,
                                    "status": status, "ms": round(elapsed * 1e3, 2),
                                    "points": None if points is None else
                                    int(np.prod(points.shape[:-1])),
                                    "images": sorted(images) if images else None})
