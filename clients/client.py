"""Typed clients of the boxgrasp service: HTTP (httpx) and zenoh, both returning
:class:`boxgrasp.schema.Plan` and raising :class:`PlanError` with the service's error body.

    from clients.client import HttpClient
    with HttpClient("http://127.0.0.1:8000") as client:
        plan = client.plan(points, viewpoint=[0.5, 0.3, 0.5], up=[0, 0, 1], task="pick")
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass

import numpy as np

from boxgrasp.schema import Plan, PlanRequest


@dataclass
class _Next:
    """An attempt that did not answer: go on to the next target, ``error`` the reason, after
    the round ``wait`` s (its ``Retry-After``; None: no wait of its own)."""

    error: PlanError
    wait: float | None = None


def _rounds(retries: int, targets, attempt, *, idle: float):
    """The clients' retry loop: up to ``retries`` rounds, each asking every one of
    ``targets()`` in turn with ``attempt(target)`` — a plan, a :class:`_Next` to go on, or a
    :class:`PlanError` that ends it — then waiting the least ``Retry-After`` seen (``idle`` s
    when none said one); the last reason when no round answered."""
    last: PlanError | None = None
    for _ in range(max(1, retries)):
        waits = []
        for target in targets():
            outcome = attempt(target)
            if not isinstance(outcome, _Next):
                return outcome
            last = outcome.error
            if outcome.wait is not None:
                waits.append(outcome.wait)
        time.sleep(min(waits, default=idle))
    raise last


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

    def __reduce__(self):
        # Rebuilt from its fields: a worker process's error reaches the parent (the default
        # calls __init__ with the message alone, which fails there and hangs a Pool).
        return (type(self), (self.status, self.code, self.message, self.field,
                             self.retry_after))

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
    """``POST /plan`` over HTTP, to one service or several (``base_url`` a URL or a list of
    them, e.g. replicas without a load balancer). :meth:`plan` sends float32 xyz with the
    options as query parameters (the fast path); :meth:`plan_json` sends a whole
    :class:`PlanRequest`. A busy replica (503) or one that does not answer is left for the
    next; when all are busy the client waits what their ``Retry-After`` says, at most
    ``retries`` rounds."""

    def __init__(self, base_url: str | list[str] = "http://127.0.0.1:8000", *,
                 timeout: float = 30.0, retries: int = 3):
        import httpx

        urls = [base_url] if isinstance(base_url, str) else list(base_url)
        self.clients = [httpx.Client(base_url=url, timeout=timeout) for url in urls]
        self.retries = retries
        self._next = 0

    @property
    def http(self):
        return self.clients[0]

    def close(self) -> None:
        for client in self.clients:
            client.close()

    def _post(self, **request) -> Plan:
        import httpx

        def attempt(client) -> Plan | _Next:
            try:
                response = client.post("/plan", **request)
            except httpx.TransportError as error:
                return _Next(PlanError(503, "unreachable", f"{client.base_url}: {error}"))
            if response.status_code == 503:
                retry = response.headers.get("retry-after")
                wait = float(retry) if retry else None
                return _Next(PlanError.from_body(503, response.content, wait),
                             0.5 if wait is None else wait)
            return self._answer(response)

        return _rounds(self.retries, self._turn, attempt, idle=0.5)

    def _turn(self):
        """Every service once, from the one after the last asked (calls turn among them)."""
        for _ in range(len(self.clients)):
            client = self.clients[self._next % len(self.clients)]
            self._next += 1
            yield client

    def _answer(self, response) -> Plan:
        if response.status_code != 200:
            retry = response.headers.get("retry-after")
            raise PlanError.from_body(response.status_code, response.content,
                                      float(retry) if retry else None)
        return Plan.model_validate_json(response.content)

    def plan(self, points, **options) -> Plan:
        PlanRequest.model_validate(options)  # fail here, not on the wire, for a typo
        return self._post(content=_float32(points), params=query_options(options),
                          headers={"content-type": "application/octet-stream"})

    def plan_images(self, calibration: dict, *, left=None, right=None, depth=None,
                    **options) -> Plan:
        """Send a stereo pair (``left``, ``right``) or a ``depth`` image (arrays, encoded here
        as PNG) with their calibration; ``options`` as for :meth:`plan`."""
        PlanRequest.model_validate(options)
        files = {name: (f"{name}.png", png, "image/png")
                 for name, png in _pngs(left=left, right=right, depth=depth).items()}
        data = {"calibration": json.dumps(calibration), "request": json.dumps(options)}
        return self._post(files=files, data=data)

    def plan_json(self, request: PlanRequest) -> Plan:
        return self._post(content=request.model_dump_json(exclude_unset=True),
                          headers={"content-type": "application/json"})

    def ready(self) -> bool:
        return any(c.get("/readyz").status_code == 200 for c in self.clients)


class ZenohClient(_Client):
    """The service over zenoh (peer mode; ``connect`` endpoints such as
    ``tcp/127.0.0.1:7447``, several for redundancy, or scouting when none are given).

    Replicas announce themselves (a liveliness token on ``<prefix>/replicas/<zid>``) and their
    load (``…/load``); each call goes to the least loaded live replica's own key, so calls
    spread over them; a replica that says 503, or does not answer within ``timeout``, is left
    for another (after the ``Retry-After`` when all are busy), and one whose token goes away
    (stopped or killed) is not asked again. With no replica announced (an older service), the
    shared ``<prefix>/plan`` is asked, which one replica answers."""

    def __init__(self, connect: list[str] | None = None, *, prefix: str = "boxgrasp",
                 timeout: float = 30.0, scouting: bool | None = None, retries: int = 3) -> None:
        import threading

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
        self.retries = retries
        self._lock = threading.Lock()
        self.replicas: dict[str, float] = {}  # zid -> load (busy + waiting per worker)
        self._sampled: dict[str, tuple[float, int]] = {}  # zid -> (when its load came, workers)
        self._turn = 0
        replicas = f"{prefix}/replicas/*"
        self._alive = self.session.liveliness().declare_subscriber(
            replicas, self._on_token, history=True)
        self._loads = self.session.declare_subscriber(f"{replicas}/load", self._on_load)

    def _on_token(self, sample) -> None:
        import zenoh

        zid = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.replicas.pop(zid, None)
            else:
                self.replicas.setdefault(zid, 0.0)

    def _on_load(self, sample) -> None:
        zid = str(sample.key_expr).split("/")[-2]
        try:
            load = json.loads(sample.payload.to_bytes())
            value = (load["busy"] + load["waiting"]) / max(load["workers"], 1)
        except (ValueError, KeyError, TypeError):
            return
        with self._lock:
            if zid in self.replicas:
                self.replicas[zid] = value
                self._sampled[zid] = (time.monotonic(), max(int(load["workers"]), 1))

    def _done(self, zid: str, start: float) -> None:
        """A call to replica ``zid`` that began at ``start`` was answered. A load that came
        while it ran counted it as busy; a replica puts its load only every 0.2 s, and a dozen
        plans of a small cloud fit in that time, so until the next one the call is taken off
        here (else the replica is passed over as busy with a call that has ended)."""
        with self._lock:
            sampled, workers = self._sampled.get(zid, (-math.inf, 1))
            if zid in self.replicas and sampled >= start:
                self.replicas[zid] = max(0.0, self.replicas[zid] - 1.0 / workers)

    def _order(self) -> list[str]:
        """Live replicas, least loaded first, turning among equals (calls spread)."""
        with self._lock:
            zids = sorted(self.replicas)
            self._turn += 1
            if not zids:
                return []
            turned = zids[self._turn % len(zids):] + zids[:self._turn % len(zids)]
            return sorted(turned, key=lambda z: self.replicas[z])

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
        return self._call("", payload, "application/json")

    def plan(self, points, **options) -> Plan:
        PlanRequest.model_validate(options)
        parameters = ";".join(f"{k}={v}" for k, v in query_options(options))
        return self._call(f"?{parameters}" if parameters else "", _float32(points),
                          "application/octet-stream")

    def _call(self, parameters: str, payload: bytes, encoding: str) -> Plan:
        def attempt(zid: str | None) -> Plan | _Next:
            key = f"{self.prefix}/replicas/{zid}/plan" if zid else f"{self.prefix}/plan"
            start = time.monotonic()
            try:
                plan = self._get(key + parameters, payload, encoding)
                if zid:
                    self._done(zid, start)
                return plan
            except PlanError as error:
                if error.status == 503:
                    if zid:  # busy: try the others first
                        with self._lock:
                            if zid in self.replicas:
                                self.replicas[zid] += 1.0
                    return _Next(error, error.retry_after or 0.5)
                if error.code == "no_reply" and zid:
                    with self._lock:  # gone or stuck: not asked again until it announces
                        self.replicas.pop(zid, None)
                    return _Next(error)
                raise

        return _rounds(self.retries, lambda: self._order() or [None], attempt, idle=0.2)

    def _get(self, selector: str, payload: bytes, encoding: str) -> Plan:
        replies = list(self.session.get(selector, payload=payload, encoding=encoding,
                                        timeout=self.timeout))
        good = [r for r in replies if r.ok is not None]
        if good:  # the first good reply wins over a fast error
            return Plan.model_validate_json(good[0].ok.payload.to_bytes())
        if not replies:
            raise PlanError(504, "no_reply", f"no boxgrasp service answered on {selector} "
                            f"within {self.timeout} s")
        body = replies[0].err.payload.to_bytes()
        status = _error_status(body)
        retry = 1.0 if status == 503 else None
        raise PlanError.from_body(status, body, retry)


def _error_status(body: bytes) -> int:
    """Zenoh has no status line: the service puts the HTTP status in the error body."""
    try:
        return int(json.loads(body)["error"]["status"])
    except (ValueError, KeyError, TypeError):
        return 500
