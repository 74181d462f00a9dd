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
  the encodings above) and each plan appears on ``<prefix>/<robot>/pregrasps``, for the robots
  the ``zenoh_robots`` setting matches (all by default). A robot that streams faster than the
  planner keeps only its latest cloud waiting.
"""

from __future__ import annotations

import asyncio
import json
import logging

import zenoh

from boxgrasp.errors import InputError
from service import decoders
from service.core import Service, ServiceError, new_request_id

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


def decode(payload: bytes, encoding: str, parameters: str, *, default: str) -> dict:
    """The :meth:`Service.plan` arguments (``points``, ``options``, maybe ``images`` and
    ``calibration``) from a zenoh payload, its encoding and selector parameters."""
    kind = decoders.media_type(encoding.split(";")[0]) if encoding else ""
    if kind in ("", "zenoh/bytes"):
        kind = default
    if kind in ("application/json", "text/json", "text/plain"):
        if b'"images"' in payload[:4096]:
            images, calibration, options = decoders.from_json_images(payload)
            return {"points": None, "options": options, "images": images,
                    "calibration": calibration}
        points, options = decoders.from_json(payload)
        return {"points": points, "options": options}
    pairs = [tuple(p.split("=", 1)) for p in parameters.split(";") if "=" in p]
    options = decoders.options_from_query(pairs)
    if kind in CDR:
        return {"points": decoders.from_pointcloud2_cdr(payload), "options": options}
    if kind in (decoders.OCTET, decoders.NPY, *decoders.PCD, *decoders.PLY):
        return {"points": decoders.decode_body(kind, payload), "options": options}
    raise ServiceError(415, "unsupported_media_type", f"encoding {encoding!r} is not JSON, "
                       "float32 xyz, npy, PCD, PLY or CDR PointCloud2", "encoding")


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
        request_id = new_request_id()
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            encoding = str(query.encoding) if query.payload is not None else ""
            arguments = decode(payload, encoding, str(query.parameters),
                               default=decoders.OCTET)
            body = await self.service.plan(**arguments, request_id=request_id, route="zenoh")
            query.reply(query.key_expr, body, encoding="application/json")
        except ServiceError as error:
            query.reply_err(error.json(), encoding="application/json")
        except InputError as error:
            query.reply_err(ServiceError.from_input(error).json(), encoding="application/json")
        except Exception as error:  # noqa: BLE001 - answer, never leave the querier hanging
            log.exception("zenoh query failed")
            query.reply_err(ServiceError(500, "internal", repr(error)).json(),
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
        key = f"{self.settings.zenoh_prefix}/{robot}/pregrasps"
        try:
            while robot in self._latest:
                payload, encoding, _ = self._latest.pop(robot)
                request_id = new_request_id()
                try:
                    arguments = decode(payload, encoding, "", default=CDR[0])
                    body = await self.service.plan(**arguments, request_id=request_id,
                                                   route="zenoh_stream")
                except ServiceError as error:
                    body = error.json()
                except InputError as error:
                    body = ServiceError.from_input(error).json()
                self.session.put(key, body, encoding="application/json")
        finally:
            self._streaming.discard(robot)

    async def close(self) -> None:
        for handle in (getattr(self, "subscriber", None), getattr(self, "queryable", None)):
            if handle is not None:
                handle.undeclare()
        if self.session is not None:
            await self.loop.run_in_executor(None, self.session.close)
