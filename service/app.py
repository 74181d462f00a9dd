"""The HTTP face: FastAPI routes over :class:`service.core.Service`.

``POST /plan`` takes a JSON :class:`~boxgrasp.schema.PlanRequest`, a binary cloud (float32
xyz, ``.npy``, PCD, PLY) with the options as query parameters, or images (multipart: a stereo
pair or a depth image, calibration and request); it answers the
:class:`~boxgrasp.schema.Plan` or ``{"error": {code, message, field, status}}`` with 413, 415,
422, 500, 503 (``Retry-After``) or 504. ``/docs`` is the manual.
"""

from __future__ import annotations

import asyncio
import time
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from boxgrasp.errors import InputError
from boxgrasp.ranking import model_version, model_versions
from boxgrasp.schema import Calibration, HandType, Plan, PlanRequest
from boxgrasp.version import __version__
from service import decoders
from service.core import ClientGone, Service, ServiceError, new_request_id
from service.pool import Job
from service.settings import Settings

#: The viewer's page and script (``/viewer``).
VIEWER = Path(__file__).parent / "viewer"
ERROR_SCHEMA = {
    "type": "object",
    "properties": {"error": {"type": "object", "properties": {
        "code": {"type": "string"}, "message": {"type": "string"},
        "field": {"type": "string"}, "status": {"type": "integer"}},
        "required": ["code", "message"]}},
    "required": ["error"],
}
ERRORS = {
    status: {"description": text, "content": {"application/json": {"schema": ERROR_SCHEMA}}}
    for status, text in [
        (408, "the body did not arrive in time"),
        (413, "body, points or pixels over the limit"), (415, "unsupported media type"),
        (422, "bad input: the field and the limit"), (500, "a worker died"),
        (503, "busy: all workers taken and the queue full (see Retry-After)"),
        (504, "the deadline passed")]
}
BINARY = {"schema": {"type": "string", "format": "binary"}}
IMAGES = {"schema": {"type": "object", "properties": {
    "left": {"type": "string", "format": "binary", "description": "PNG/JPEG, left camera"},
    "right": {"type": "string", "format": "binary", "description": "PNG/JPEG, right camera"},
    "depth": {"type": "string", "format": "binary", "description": "16-bit PNG depth image"},
    "calibration": {"type": "string", "description": "JSON: see the Calibration schema"},
    "request": {"type": "string", "description": "JSON: the PlanRequest options"}},
    "required": ["calibration"]}}
DESCRIPTION = """Grasp planning by minimum-volume box decomposition (Huebner, Ruthotto & Kragic
2008). Send the points of one object; get ranked pre-grasps, every rejected hypothesis with the
filter and the reason, per-stage counts, the boxes and the decomposition steps.

Binary bodies (`application/octet-stream`: little-endian float32 xyz triples,
`application/x-npy`, PCD as `application/pcd`, PLY as `application/ply`) take the request's
options as query parameters: vectors as `x,y,z`, nested fields with dots, e.g.
`?viewpoint=0.5,0.3,0.5&up=0,0,1&task=pick&hand.max_opening=0.1`.

Images (`multipart/form-data`): parts `left` and `right` (a stereo pair, PNG or JPEG) or
`depth` (a 16-bit PNG), `calibration` (JSON, the Calibration schema) and `request` (JSON, the
PlanRequest options). The plan then also says what segmentation removed (`scene`)."""
QUERY_OPTIONS = [
    {"name": name, "in": "query", "required": False, "schema": {"type": "string"},
     "description": text}
    for name, text in [
        ("viewpoint", "camera position x,y,z (binary bodies)"),
        ("up", "direction against gravity x,y,z (binary bodies)"),
        ("task", "pick | show | push | handover | place (binary bodies)"),
        ("box", "box criterion or id (binary bodies)"),
        ("gain", "decomposition threshold (binary bodies)"),
        ("max_results", "how many pre-grasps (binary bodies)"),
        ("deadline_ms", "time budget in ms, at most the server's (binary bodies)"),
    ]
]


def create_app(settings: Settings | None = None, *, warm: bool = True) -> FastAPI:
    """The application; the worker pool starts with it (lifespan) and stops with it."""
    settings = settings or Settings()
    service = Service(settings, warm=warm)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        await service.start()
        bridge = None
        try:  # a bridge that fails to start still gives its session and the pool back
            if settings.zenoh:
                from service.zenoh_bridge import ZenohBridge

                bridge = ZenohBridge(service)
                await bridge.start()
            app.state.zenoh = bridge
            yield
        finally:
            if bridge is not None:
                await bridge.close()
            await service.close()

    # /docs and /redoc with the Swagger UI and ReDoc files served from the package (a robot
    # cell has no internet: FastAPI's default pages load them from a CDN).
    app = FastAPIOffline(title="boxgrasp", version=__version__, description=DESCRIPTION,
                         lifespan=lifespan)
    app.mount("/viewer", StaticFiles(directory=VIEWER, html=True), name="viewer")
    app.state.service = service

    @app.exception_handler(ServiceError)
    async def service_error(_: Request, error: ServiceError) -> JSONResponse:
        return JSONResponse(error.body(), status_code=error.status, headers=error.headers)

    @app.exception_handler(InputError)
    async def input_error(_: Request, error: InputError) -> JSONResponse:
        answer = ServiceError.from_input(error)
        return JSONResponse(answer.body(), status_code=answer.status)

    @app.exception_handler(ClientGone)
    async def client_gone(_: Request, __: ClientGone) -> Response:
        return Response(status_code=499)  # nobody reads it; the log and metrics say 499

    @app.exception_handler(Exception)
    async def any_error(request: Request, error: Exception) -> JSONResponse:
        answer = ServiceError.of(error, request.headers.get("x-request-id") or "-")
        return JSONResponse(answer.body(), status_code=answer.status)

    @app.exception_handler(RequestValidationError)
    async def validation_error(_: Request, error: RequestValidationError) -> JSONResponse:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        return JSONResponse(ServiceError(422, "invalid", f"{where}: {first['msg']}",
                                         where).body(), status_code=422)

    @app.post(
        "/plan",
        summary="Plan pre-grasps for the points of one object",
        response_model=Plan,
        responses=ERRORS,
        openapi_extra={
            "parameters": QUERY_OPTIONS,
            "requestBody": {"required": True, "content": {
                decoders.JSON: {"schema": {"$ref": "#/components/schemas/PlanRequest"}},
                decoders.OCTET: BINARY, decoders.NPY: BINARY, decoders.PCD[0]: BINARY,
                decoders.PLY[0]: BINARY, decoders.MULTIPART: IMAGES}},
        },
    )
    async def plan(request: Request) -> Response:
        arrived = time.monotonic()
        request_id = request.headers.get("x-request-id") or new_request_id()
        async with service.track("http", request_id) as tracked:
            kind = decoders.media_type(request.headers.get("content-type"))
            if kind not in decoders.MEDIA_TYPES:
                raise ServiceError(415, "unsupported_media_type",
                                   f"content type {kind[:80] or '(none)'!r} is not one of "
                                   f"{', '.join(decoders.MEDIA_TYPES)}", "content-type")
            query = request.query_params.multi_items()
            # A binary body's options are the query: a bad one is a 422 now, before the body.
            options = decoders.options_from_query(query) if kind != decoders.JSON else {}
            deadline = service.deadline(arrived, options.get("deadline_ms"))
            # A place in the queue before the body is read: a full service says so at once.
            reservation = service.reserve(deadline)
            try:
                body = await _read_body(request, settings.max_body_bytes,
                                        settings.body_timeout_s)
                if kind == decoders.MULTIPART:
                    parts = await decoders.multipart_parts(request.headers, body)
                    for name in decoders.IMAGE_PARTS:
                        if name in parts:
                            decoders.admit_image(name, parts[name], service.limits)
                    job = Job(request_id, parts=parts)
                else:
                    tracked.points = decoders.admit(kind, body, service.limits)
                    job = Job(request_id, kind=kind, body=body, query=query)
                plan_json = await service.plan(job, deadline, arrived, reservation,
                                               gone=request.is_disconnected)
            finally:
                reservation.release()
        return Response(plan_json, media_type="application/json",
                        headers={"X-Request-ID": request_id})

    @app.get("/healthz", summary="The process is alive")
    async def healthz() -> dict:
        return {"status": "ok"}

    @app.get("/readyz", summary="Workers are warm and the model is loaded",
             responses={503: {"description": "not ready"}})
    async def readyz() -> JSONResponse:
        pool = service.pool
        body = {"status": "ready" if pool.ready else "starting", "workers": pool.size,
                "pids": sorted(w.pid for w in pool.workers), "idle": pool.idle.qsize(),
                "busy": pool.busy, "waiting": pool.waiting, "restarts": pool.restarts,
                "model": model_version(),
                "models": {str(hand): model_versions(hand) for hand in HandType}}
        bridge = getattr(app.state, "zenoh", None)
        if bridge is not None and bridge.session is not None:
            body["zenoh"] = {"zid": bridge.zid, "leader": bridge.shared is not None,
                             "replicas": len(bridge.replicas)}
        return JSONResponse(body, status_code=200 if pool.ready else 503)

    @app.get("/metrics", summary="Prometheus metrics", response_class=Response)
    async def metrics() -> Response:
        service.metrics.busy.set(service.pool.busy)
        return Response(generate_latest(service.metrics.registry),
                        media_type=CONTENT_TYPE_LATEST)

    _add_request_schema(app)
    return app


async def _read_body(request: Request, limit: int, timeout: float) -> bytes:
    """The body, at most ``limit`` bytes (413) and within ``timeout`` s (408); a client that
    hangs up half way is a disconnect, not an error."""
    from starlette.requests import ClientDisconnect

    length = request.headers.get("content-length")
    if length and length.isdigit() and int(length) > limit:
        raise ServiceError(413, "too_large", f"body of {length} bytes exceeds the limit of "
                           f"{limit}", "body")
    chunks, size = [], 0
    try:
        async with asyncio.timeout(timeout):
            async for chunk in request.stream():
                size += len(chunk)
                if size > limit:
                    raise ServiceError(413, "too_large",
                                       f"body exceeds the limit of {limit} bytes", "body")
                chunks.append(chunk)
    except TimeoutError:
        raise ServiceError(408, "body_timeout", f"the body did not arrive within {timeout:g} s "
                           f"({size} bytes came)", "body") from None
    except ClientDisconnect:
        raise ClientGone from None
    return b"".join(chunks)


def _add_request_schema(app: FastAPI) -> None:
    """Put PlanRequest (taken from the raw body, not a parameter) into the OpenAPI spec."""
    base = app.openapi

    def openapi() -> dict:
        if app.openapi_schema:
            return app.openapi_schema
        spec = base()
        schema = PlanRequest.model_json_schema(ref_template="#/components/schemas/{model}")
        components = spec.setdefault("components", {}).setdefault("schemas", {})
        components.update(schema.pop("$defs", {}))
        components["PlanRequest"] = schema
        calibration = Calibration.model_json_schema(ref_template="#/components/schemas/{model}")
        components.update(calibration.pop("$defs", {}))
        components["Calibration"] = calibration
        return spec

    app.openapi = openapi
