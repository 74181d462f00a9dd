"""The zenoh face: a queryable ``<prefix>/plan`` and a streaming subscriber.

* Query ``<prefix>/plan`` with a payload: JSON (a PlanRequest, or images: ``{"images":
  {"left": base64 PNG/JPEG, "right": …} or {"depth": …}, "calibration": {…}, "request":
  {…}}``), or a binary cloud whose zenoh
  encoding says what it is (``application/octet-stream`` float32 xyz — also assumed for the
  default ``zenoh/bytes`` —, ``application/x-npy``, ``application/pcd``, ``application/ply``,
  ``application/cdr`` for a ROS 2 PointCloud2) with the options as selector parameters
  (``boxgrasp/plan?task=show;up=0,0,1``). The reply is the plan's JSON, the same as HTTP;
  errors go through ``reply_err`` with the same ``{"error": ...}`` body.
* Replicas: each declares a liveliness token ``<prefix>/replicas/<zid>``, puts its load
  (``{"workers", "busy", "waiting"}``) on ``…/<zid>/load`` and answers on its own
  ``…/<zid>/plan``; the typed client spreads calls over these. The shared ``<prefix>/plan`` is
  declared by one replica only, the leader (least zid alive), so a plain get is planned once
  whatever the topology, and the next replica takes it over when the leader's token goes.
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


def replica_key(prefix: str, zid: str) -> str:
    """A replica's own key: ``<prefix>/replicas/<zid>`` (its liveliness token; ``/plan`` its
    queryable, ``/load`` its load)."""
    return f"{prefix}/replicas/{zid}"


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
        self._closing = False

    async def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.session = await self.loop.run_in_executor(None, zenoh.open,
                                                       zenoh_config(self.settings))
        prefix = self.settings.zenoh_prefix
        self.zid = str(self.session.info.zid())
        # The replica's own key takes the calls a client spreads over the replicas; the shared
        # key is declared by one replica only, the leader (the least zid alive): zenoh routes
        # a query to every queryable it sees on a path, complete or not, so a shared key
        # declared by all would be planned by several.
        self.queryables = [self.session.declare_queryable(
            replica_key(prefix, self.zid) + "/plan", self._on_query, complete=True)]
        self.shared = None
        self.replicas: set[str] = set()
        robots = self.settings.zenoh_robots
        self.subscriber = (self.session.declare_subscriber(f"{prefix}/{robots}/cloud",
                                                           self._on_cloud) if robots else None)
        self.load = self.session.declare_publisher(replica_key(prefix, self.zid) + "/load")
        self._load_task = asyncio.ensure_future(self._publish_load())
        # Alive while the session is: clients and the other replicas see it stop or die at once.
        self.members = self.session.liveliness().declare_subscriber(
            f"{prefix}/replicas/*", self._on_member, history=True)
        self.token = self.session.liveliness().declare_token(replica_key(prefix, self.zid))
        end = time.monotonic() + 2.0  # ready once it has seen itself (and leads if it should)
        while self.zid not in self.replicas and time.monotonic() < end:
            await asyncio.sleep(0.01)
        log.info("zenoh session open", extra={"zid": self.zid,
                                               "mode": self.settings.zenoh_mode})

    async def _publish_load(self, period: float = 0.2) -> None:
        """Put the pool's load on ``<prefix>/replicas/<zid>/load`` when it changes (and every
        second anyway): ``{"workers", "busy", "waiting"}``, what a client picks a replica by."""
        last, quiet = None, 0
        while True:
            pool = self.service.pool
            load = {"workers": pool.size, "busy": pool.busy + pool.overdue,
                    "waiting": pool.waiting}
            if load != last or quiet >= 5:
                self.load.put(json.dumps(load), encoding="application/json")
                last, quiet = load, 0
            else:
                quiet += 1
            await asyncio.sleep(period)

    def _on_member(self, sample) -> None:  # a zenoh thread
        zid = str(sample.key_expr).rsplit("/", 1)[-1]
        gone = sample.kind == zenoh.SampleKind.DELETE
        self.loop.call_soon_threadsafe(self._elect, zid, gone)

    def _elect(self, zid: str, gone: bool) -> None:
        """Keep the shared ``<prefix>/plan`` declared here exactly while this replica is the
        leader: the least zid among the live replicas (its own token included)."""
        if self.session is None or self._closing:
            return
        (self.replicas.discard if gone else self.replicas.add)(zid)
        leader = min(self.replicas | {self.zid}) == self.zid and self.zid in self.replicas
        if leader and self.shared is None:
            self.shared = self.session.declare_queryable(
                f"{self.settings.zenoh_prefix}/plan", self._on_query, complete=True)
            log.info("zenoh leader: answering the shared key", extra={"zid": self.zid})
        elif not leader and self.shared is not None:
            self.shared.undeclare()
            self.shared = None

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
        """Leave in an order that keeps clients answered: the liveliness token and the shared
        key first (no new calls come; the next replica leads), then the queries in flight
        finish, then the replica's own key and the session go."""
        self._closing = True
        for handle in (getattr(self, "token", None), getattr(self, "shared", None),
                       getattr(self, "members", None)):
            if handle is not None:
                handle.undeclare()
        self.shared = None
        if getattr(self, "_load_task", None) is not None:
            self._load_task.cancel()
        end = time.monotonic() + self.settings.shutdown_grace_s
        while self._tasks and time.monotonic() < end:  # the queries and streams in flight
            await asyncio.sleep(0.02)
        for handle in (getattr(self, "subscriber", None), *getattr(self, "queryables", ()),
                       getattr(self, "load", None)):
            if handle is not None:
                handle.undeclare()
        if self.session is not None:
            session, self.session = self.session, None
            await self.loop.run_in_executor(None, session.close)
