"""Typed clients of the boxgrasp service: HTTP (httpx) and zenoh, both returning
:class:`boxgrasp.schema.Plan` and raising :class:`PlanError` with the service's error body.

    from clients.client import HttpClient
    with HttpClient("http://127.0.0.1:8000") as client:
        plan = client.plan(points, viewpoint=[0.5, 0.3, 0.5], up=[0, 0, 1], task="pick")
"""

from __future__ import annotations

import json

import numpy as np

from boxgrasp.schema import Plan, PlanRequest


class PlanError(Exception):
    """The service said no: HTTP-like ``status``, machine ``code``, ``message``, ``field``."""

    def __init__(self, status: int, code: str, message: str, field: str | None = None,
                 retry_after: float | None = None) -> None:
        super().__init__(f"{status} {code}: {message}")
        self.status = status
        self.code = code
        self.message = message
        self.field = field
        self.retry_after = retry_after

    @classmethod
    def from_body(cls, status: int, body: bytes, retry_after: float | None = None) -> PlanError:
        try:
            error = json.loads(body)["error"]
        except (ValueError, KeyError, TypeError):
            return cls(status, "unknown", body[:500].decode(errors="replace"))
        return cls(status, error.get("code", "unknown"), error.get("message", ""),
                   error.get("field"), retry_after)


def query_options(options: dict, prefix: str = "") -> list[tuple[str, str]]:
    """Plan options → query parameters: vectors as ``x,y,z``, nested fields with dots."""
    out = []
    for key, value in options.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.extend(query_options(value, f"{name}."))
        elif isinstance(value, list | tuple | np.ndarray):
            out.append((name, ",".join(repr(float(v)) for v in value)))
        elif isinstance(value, bool):
            out.append((name, "true" if value else "false"))
        elif value is not None:
            out.append((name, str(value)))
    return out


def _png(image: np.ndarray) -> bytes:
    """PNG bytes of an image (RGB or grey uint8, or uint16 depth)."""
    import cv2

    array = np.asarray(image)
    ok, data = cv2.imencode(".png", array[:, :, ::-1] if array.ndim == 3 else array)
    if not ok:
        raise ValueError(f"cannot encode an image of {array.dtype} {array.shape} as PNG")
    return data.tobytes()


def _float32(points) -> bytes:
    array = np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3))
    return array.tobytes()


def _pngs(**images) -> dict[str, bytes]:
    """PNG bytes of each image given (``left``, ``right``, ``depth``; None ones skipped)."""
    return {name: _png(image) for name, image in images.items() if image is not None}


class _Client:
    """A connection to the service, closed on leaving a ``with`` block."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        raise NotImplementedError


class HttpClient(_Client):
    """``POST /plan`` over HTTP. :meth:`plan` sends float32 xyz with the options as query
    parameters (the fast path); :meth:`plan_json` sends a whole :class:`PlanRequest`."""

    def __init__(self, base_url: str = "http://127.0.0.1:8000", *, timeout: float = 30.0):
        import httpx

        self.http = httpx.Client(base_url=base_url, timeout=timeout)

    def close(self) -> None:
        self.http.close()

    def _answer(self, response) -> Plan:
        if response.status_code != 200:
            retry = response.headers.get("retry-after")
            raise PlanError.from_body(response.status_code, response.content,
                                      float(retry) if retry else None)
        return Plan.model_validate_json(response.content)

    def plan(self, points, **options) -> Plan:
        PlanRequest.model_validate(options)  # fail here, not on the wire, for a typo
        response = self.http.post("/plan", content=_float32(points),
                                  params=query_options(options),
                                  headers={"content-type": "application/octet-stream"})
        return self._answer(response)

    def plan_images(self, calibration: dict, *, left=None, right=None, depth=None,
                    **options) -> Plan:
        """Send a stereo pair (``left``, ``right``) or a ``depth`` image (arrays, encoded here
        as PNG) with their calibration; ``options`` as for :meth:`plan`."""
        PlanRequest.model_validate(options)
        files = {name: (f"{name}.png", png, "image/png")
                 for name, png in _pngs(left=left, right=right, depth=depth).items()}
        data = {"calibration": json.dumps(calibration), "request": json.dumps(options)}
        return self._answer(self.http.post("/plan", files=files, data=data))

    def plan_json(self, request: PlanRequest) -> Plan:
        response = self.http.post("/plan", content=request.model_dump_json(exclude_unset=True),
                                  headers={"content-type": "application/json"})
        return self._answer(response)

    def ready(self) -> bool:
        return self.http.get("/readyz").status_code == 200


class ZenohClient(_Client):
    """The ``<prefix>/plan`` queryable over zenoh (peer mode; ``connect`` endpoints such as
    ``tcp/127.0.0.1:7447``, or scouting when none are given)."""

    def __init__(self, connect: list[str] | None = None, *, prefix: str = "boxgrasp",
                 timeout: float = 30.0, scouting: bool | None = None) -> None:
        import zenoh

        config = zenoh.Config()
        config.insert_json5("mode", '"peer"')
        if connect:
            config.insert_json5("connect/endpoints", json.dumps(connect))
        if scouting is not None or connect:
            config.insert_json5("scouting/multicast/enabled",
                                json.dumps(bool(scouting) if scouting is not None else False))
        self.session = zenoh.open(config)
        self.prefix = prefix
        self.timeout = timeout

    def close(self) -> None:
        self.session.close()

    def plan_images(self, calibration: dict, *, left=None, right=None, depth=None,
                    **options) -> Plan:
        """As :meth:`HttpClient.plan_images`, over zenoh (base64 PNG in a JSON payload)."""
        import base64

        PlanRequest.model_validate(options)
        images = {name: base64.b64encode(png).decode()
                  for name, png in _pngs(left=left, right=right, depth=depth).items()}
        payload = json.dumps({"images": images, "calibration": calibration,
                              "request": options}).encode()
        return self._get(f"{self.prefix}/plan", payload, "application/json")

    def plan(self, points, **options) -> Plan:
        PlanRequest.model_validate(options)
        parameters = ";".join(f"{k}={v}" for k, v in query_options(options))
        selector = f"{self.prefix}/plan" + (f"?{parameters}" if parameters else "")
        return self._get(selector, _float32(points), "application/octet-stream")

    def _get(self, selector: str, payload: bytes, encoding: str) -> Plan:
        replies = list(self.session.get(selector, payload=payload, encoding=encoding,
                                        timeout=self.timeout))
        if not replies:
            raise PlanError(504, "no_reply", f"no boxgrasp service answered on {selector} "
                            f"within {self.timeout} s")
        reply = replies[0]
        if reply.ok is not None:
            return Plan.model_validate_json(reply.ok.payload.to_bytes())
        body = reply.err.payload.to_bytes()
        raise PlanError.from_body(_error_status(body), body)


def _error_status(body: bytes) -> int:
    """Zenoh has no status line: the service puts the HTTP status in the error body."""
    try:
        return int(json.loads(body)["error"]["status"])
    except (ValueError, KeyError, TypeError):
        return 500
