"""The transport-independent core of the service: a request's body in, the plan's JSON bytes
out, every failure a :class:`ServiceError` with its HTTP status. HTTP and zenoh both go
through :meth:`Service.track` (every request counted in ``/metrics`` and logged with its id,
whatever its end) and :meth:`Service.plan` (admission, the pool, the deadline from when the
request arrived)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
import uuid
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from boxgrasp.errors import InputError
from service.decoders import Limits
from service.metrics import Metrics
from service.pool import Busy, Job, Pool, PoolError, Reply, Reservation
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
        return cls(getattr(error, "status", 422), error.code, error.message, error.field)

    @classmethod
    def of(cls, error: BaseException, request_id: str) -> ServiceError:
        """Any failure as the answer a client gets: its own for ours, else a 500 that says
        nothing of the internals (the log has them, under the request id)."""
        if isinstance(error, ServiceError):
            return error
        if isinstance(error, InputError):
            return cls.from_input(error)
        return cls(500, "internal", f"the service failed on this request (request id "
                   f"{request_id}); its log has the details")


class ClientGone(Exception):
    """The client hung up before its answer: nobody to answer (counted as 499)."""


def new_request_id() -> str:
    return uuid.uuid4().hex


@dataclass
class Tracked:
    """One request as :meth:`Service.track` records it."""

    route: str
    request_id: str
    status: int = 200
    points: int | None = None
    extra: dict = field(default_factory=dict)


class Service:
    """Settings, metrics and the worker pool of one running service."""

    def __init__(self, settings: Settings, *, warm: bool = True) -> None:
        self.settings = settings
        self.metrics = Metrics()
        self.limits = Limits(settings.max_points, settings.max_image_pixels)
        self.pool = Pool(settings.workers, settings.queue_depth, warm=warm, limits=self.limits,
                         hard_limit_s=max(30.0, 3 * settings.deadline_ms / 1e3))

    async def start(self) -> None:
        await self.pool.start()

    async def close(self) -> None:
        await self.pool.close(self.settings.shutdown_grace_s)

    def deadline(self, arrived: float, deadline_ms: float | None = None) -> float:
        """When a request that ``arrived`` (``time.monotonic()``) must be answered: its own
        deadline or the server's, whichever is first."""
        ms = min(self.settings.deadline_ms, deadline_ms or self.settings.deadline_ms)
        return arrived + ms / 1e3

    def reserve(self, deadline: float) -> Reservation:
        """A place in the queue, taken before the work (before a body is read: a busy service
        says so at once, 503) and held until the job gets a worker; release it when the
        request ends before that."""
        try:
            return self.pool.reserve(deadline)
        except PoolError as error:
            raise self._pool_error(error) from None

    def _pool_error(self, error: PoolError) -> ServiceError:
        headers = {"Retry-After": str(self.settings.retry_after_s)} if isinstance(
            error, Busy) else None
        return ServiceError(error.status, error.code, str(error), headers=headers)

    @contextlib.asynccontextmanager
    async def track(self, route: str, request_id: str):
        """Count and log the request, whatever ends it: the status of the error that
        escapes (a :class:`ServiceError`, an :class:`InputError`, or anything: 500)."""
        start = time.perf_counter()
        tracked = Tracked(route, request_id)
        try:
            yield tracked
        except BaseException as error:
            if isinstance(error, ClientGone | asyncio.CancelledError):
                tracked.status = 499  # the client went away
            else:
                tracked.status = ServiceError.of(error, request_id).status
                if tracked.status >= 500 and not isinstance(error, ServiceError):
                    log.error("request failed", exc_info=error,
                              extra={"request_id": request_id, "route": route})
            raise
        finally:
            elapsed = time.perf_counter() - start
            self.metrics.requests.labels(route, str(tracked.status)).inc()
            self.metrics.latency.labels(route).observe(elapsed)
            self.metrics.queue.set(self.pool.waiting)
            self.metrics.restarts.set(self.pool.restarts)
            log.info("plan", extra={"request_id": request_id, "route": route,
                                    "status": tracked.status, "ms": round(elapsed * 1e3, 2),
                                    "points": tracked.points, **tracked.extra})

    async def plan(self, job: Job, deadline: float, arrived: float, reservation: Reservation,
                   *, gone: Callable[[], Awaitable[bool]] | None = None) -> bytes:
        """Plan ``job`` on the pool by ``deadline`` in the place ``reservation`` holds; returns
        the plan's JSON bytes or raises :class:`ServiceError`. ``gone``: whether the client
        has hung up (polled while the job waits or plans: a job whose client left is not
        started, or its answer dropped)."""
        return (await self.reply(job, deadline, arrived, reservation, gone=gone)).body

    async def reply(self, job: Job, deadline: float, arrived: float, reservation: Reservation,
                    *, gone: Callable[[], Awaitable[bool]] | None = None) -> Reply:
        """:meth:`plan`, the worker's whole reply (the plan's JSON and, for a job that asks,
        its MarkerArray)."""
        submitted = asyncio.ensure_future(self.pool.submit(job, deadline, arrived,
                                                           reservation))
        try:
            while gone is not None and not submitted.done():
                await asyncio.wait([submitted], timeout=0.1)
                if not submitted.done() and await gone():
                    submitted.cancel()
            reply = await submitted
        except PoolError as error:
            raise self._pool_error(error) from None
        except asyncio.CancelledError:
            if gone is not None and await gone():
                raise ClientGone from None
            raise
        finally:
            if not submitted.done():
                submitted.cancel()
        if reply.kind == "input_error":
            error = reply.error or {}
            raise ServiceError(error.get("status", 422), error.get("code", "invalid"),
                               error.get("message", ""), error.get("field"))
        if reply.kind != "ok":
            error = reply.error or {}
            raise ServiceError(500, error.get("code", "internal"), error.get("message", ""))
        self.metrics.observe_plan(reply.timings or {})
        return reply
