"""The zenoh face: a queryable ``<prefix>/plan`` and a streaming subscriber.

* Query ``<prefix>/plan`` with a payload: JSON (a PlanRequest, or images: ``{"images":
  {"left": base64 PNG/JPEG, "right": …} or {"depth": …}, "calibration": {…}, "request":
  {…}}``), or a binary cloud whose zenoh
  encoding says what it is (``application/octet-stream`` float32 xyz — also assumed for the
  default ``zenoh/bytes`` —, ``application/x-npy``, ``application/pcd``, ``application/ply``,
  ``application/cdr`` for a ROS 2 PointCloud2) with the options as selector parameters
  (``boxgrasp/plan?task=show;up=0,0,1``). The reply is the plan's JSON, the same as HTTP;
  errors go through ``reply_err`` with the same ``{"error": ...}`` body.
* Put clouds on ``<prefix>/<robot>/cloud`` (PointCloud2 CDR as rmw_zenoh publishes it, or any of
  the encodings above) and each plan appears on ``<prefix>/<robot>/pregrasps`` (a failure on
  ``<prefix>/<robot>/errors``), with a ``visualization_msgs/msg/MarkerArray`` (CDR, in the
  cloud's frame) on ``<prefix>/<robot>/markers`` for rviz2 over rmw_zenoh, for the robots the
  ``zenoh_robots`` setting matches (all by default). A robot that streams faster than the
  planner keeps only its latest cloud waiting.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time

import zenoh

from service import decoders
from service.core import Service, ServiceError, new_request_id
from service.pool import Job

log = logging.getLogger("boxgrasp.service.zenoh")

CDR = ("application/cdr", "application/x-cdr")


def zenoh_config(settings) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(settings.zenoh_mode))
    if settings.zenoh_connect:
        config.insert_json5("connect/endpoints", json.dumps(settings.zenoh_connect))
    if settings.zenoh_listen:
        config.insert_json5("listen/endpoints", json.dumps(settings.zenoh_listen))
    config.insert_json5("scouting/multicast/enabled", json.dumps(settings.zenoh_scouting))
    return config


def job(request_id: str, payload: bytes, encoding: str, parameters: str, *, default: str,
        service: Service) -> tuple[Job, float | None]:
    """The job of a zenoh payload — its encoding names the format (JSON, float32 xyz, npy,
    PCD, PLY, CDR PointCloud2; ``default`` for none), the selector parameters are the options
    of binary payloads — checked as HTTP bodies are before they are decoded (the worker
    decodes), and the request's deadline_ms where it is known here."""
    if len(payload) > service.settings.max_body_bytes:
        raise ServiceError(413, "too_large", f"payload of {len(payload)} bytes exceeds the "
                           f"limit of {service.settings.max_body_bytes}", "payload")
    kind = decoders.media_type(encoding.split(";")[0]) if encoding else ""
    if kind in ("", "zenoh/bytes"):
        kind = default
    if kind in ("text/json", "text/plain"):
        kind = decoders.JSON
    if kind not in (decoders.JSON, decoders.OCTET, decoders.NPY, *decoders.PCD, *decoders.PLY,
                    *decoders.CDR):
        raise ServiceError(415, "unsupported_media_type", f"encoding {encoding[:80]!r} is not "
                           "JSON, float32 xyz, npy, PCD, PLY or CDR PointCloud2", "encoding")
    query = [tuple(p.split("=", 1)) for p in parameters.split(";") if "=" in p]
    options = decoders.options_from_query(query) if kind != decoders.JSON else {}
    decoders.admit(kind, payload, service.limits)
    return Job(request_id, kind=kind, body=payload, query=query), options.get("deadline_ms")


class ZenohBridge:
    def __init__(self, service: Service) -> None:
        self.service = service
        self.settings = service.settings
        self.session = None
        self._latest: dict[str, object] = {}
        self._streaming: set[str] = set()
        self._tasks: set = set()

    async def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.session = await self.loop.run_in_executor(None, zenoh.open,
                                                       zenoh_config(self.settings))
        prefix = self.settings.zenoh_prefix
        self.queryable = self.session.declare_queryable(f"{prefix}/plan", self._on_query)
        robots = self.settings.zenoh_robots
        self.subscriber = (self.session.declare_subscriber(f"{prefix}/{robots}/cloud",
                                                           self._on_cloud) if robots else None)
        log.info("zenoh session open", extra={"zid": str(self.session.info.zid()),
                                               "mode": self.settings.zenoh_mode})

    def _schedule(self, coroutine) -> None:
        future = asyncio.run_coroutine_threadsafe(coroutine, self.loop)
        self._tasks.add(future)
        future.add_done_callback(self._tasks.discard)

    # --- queryable --------------------------------------------------------------------------

    def _on_query(self, query) -> None:  # a zenoh thread: hand over to the event loop
        self._schedule(self._answer(query))

    async def _answer(self, query) -> None:
        arrived = time.monotonic()
        request_id = new_request_id()
        try:
            async with self.service.track("zenoh", request_id):
                payload = query.payload.to_bytes() if query.payload is not None else b""
                encoding = str(query.encoding) if query.payload is not None else ""
                work, deadline_ms = job(request_id, payload, encoding, str(query.parameters),
                                        default=decoders.OCTET, service=self.service)
                deadline = self.service.deadline(arrived, deadline_ms)
                body = await self.service.plan(work, deadline, arrived,
                                               self.service.reserve(deadline))
            query.reply(query.key_expr, body, encoding="application/json")
        except Exception as error:  # noqa: BLE001 - answer, never leave the querier hanging
            query.reply_err(ServiceError.of(error, request_id).json(),
                            encoding="application/json")
        finally:
            query.drop()

    # --- streaming --------------------------------------------------------------------------

    def _on_cloud(self, sample) -> None:
        parts = str(sample.key_expr).split("/")
        robot = parts[-2]
        data = (sample.payload.to_bytes(), str(sample.encoding), robot)
        self.loop.call_soon_threadsafe(self._enqueue, robot, data)

    def _enqueue(self, robot: str, data) -> None:
        self._latest[robot] = data  # an older cloud still waiting is superseded
        if robot not in self._streaming:
            self._streaming.add(robot)
            self._schedule(self._stream(robot))

    async def _stream(self, robot: str) -> None:
        """Plan the latest cloud of ``robot`` until none waits: the plan goes to
        ``<prefix>/<robot>/pregrasps``, a failure (whatever it is) to
        ``<prefix>/<robot>/errors`` with the same ``{"error": …}`` body as HTTP."""
        prefix = self.settings.zenoh_prefix
        try:
            while robot in self._latest:
                payload, encoding, _ = self._latest.pop(robot)
                arrived = time.monotonic()
                request_id = new_request_id()
                try:
                    async with self.service.track("zenoh_stream", request_id):
                        work, deadline_ms = job(request_id, payload, encoding, "",
                                                default=decoders.CDR[0], service=self.service)
                        work.markers = True
                        deadline = self.service.deadline(arrived, deadline_ms)
                        reply = await self.service.reply(work, deadline, arrived,
                                                         self.service.reserve(deadline))
                    self.session.put(f"{prefix}/{robot}/pregrasps", reply.body,
                                     encoding="application/json")
                    self.session.put(f"{prefix}/{robot}/markers", reply.markers,
                                     encoding="application/cdr")
                except Exception as error:  # noqa: BLE001 - said on the robot's key, logged
                    self.session.put(f"{prefix}/{robot}/errors",
                                     ServiceError.of(error, request_id).json(),
                                     encoding="application/json")
        finally:
            self._streaming.discard(robot)

    async def close(self) -> None:
        for handle in (getattr(self, "subscriber", None), getattr(self, "queryable", None)):
            if handle is not None:
                handle.undeclare()
        if self.session is not None:
            await self.loop.run_in_executor(None, self.session.close)
