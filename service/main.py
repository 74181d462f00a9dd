"""``boxgrasp serve`` / ``python -m service``: uvicorn with the app and the zenoh bridge; and
:func:`cli`, the ``boxgrasp`` console script around the method's own command line."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

from pydantic import ValidationError

from service.settings import Settings


class JsonFormatter(logging.Formatter):
    """One JSON object per line, with any ``extra`` fields (request_id, status, ms, …)."""

    RESERVED = set(logging.LogRecord("", 0, "", 0, "", None, None).__dict__) | {"message"}

    def format(self, record: logging.LogRecord) -> str:
        entry = {"time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)),
                 "level": record.levelname.lower(), "logger": record.name,
                 "message": record.getMessage()}
        entry.update({k: v for k, v in record.__dict__.items() if k not in self.RESERVED})
        if record.exc_info:
            entry["exception"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


def configure_logging(level: str) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())


def parse_args(argv: list[str] | None) -> Settings:
    parser = argparse.ArgumentParser(prog="boxgrasp serve", description=__doc__)
    parser.add_argument("--host")
    parser.add_argument("--port", type=int)
    parser.add_argument("--workers", type=int, help="planner processes (default: cores)")
    parser.add_argument("--queue-depth", type=int, help="waiting requests before 503")
    parser.add_argument("--deadline-ms", type=float, help="default per-request deadline")
    parser.add_argument("--max-points", type=int)
    parser.add_argument("--no-zenoh", dest="zenoh", action="store_false", default=None)
    parser.add_argument("--zenoh-mode", choices=("peer", "client", "router"))
    parser.add_argument("--zenoh-connect", action="append", help="endpoint, e.g. tcp/1.2.3.4:7447")
    parser.add_argument("--zenoh-listen", action="append", help="endpoint, e.g. tcp/0.0.0.0:7447")
    parser.add_argument("--no-zenoh-scouting", dest="zenoh_scouting", action="store_false",
                        default=None)
    parser.add_argument("--zenoh-prefix")
    parser.add_argument("--zenoh-robots", help="robots whose streamed clouds to plan: '*' "
                        "(all), 'arm-$*', 'arm-1', or '' (none)")
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    args = parser.parse_args(argv)
    overrides = {k: v for k, v in vars(args).items() if v is not None}
    try:
        return Settings(**overrides)
    except ValidationError as error:  # a flag or BOXGRASP_* variable out of its range
        parser.error("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}"
                               for e in error.errors()))


def head_timeout_protocol(timeout: float):
    """uvicorn's httptools protocol, closing a connection that has not sent a whole request
    head within ``timeout`` s of connecting or of starting a request (uvicorn's own keep-alive
    timeout only starts after a response: idle and half-sent connections would stay open)."""
    from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

    class HeadTimeout(HttpToolsProtocol):
        _head_timer = None

        def _arm(self) -> None:
            if self._head_timer is None:
                self._head_timer = self.loop.call_later(timeout, self._too_slow)

        def _disarm(self) -> None:
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None

        def _too_slow(self) -> None:
            self._head_timer = None
            if not self.transport.is_closing():
                self.transport.close()

        def connection_made(self, transport) -> None:
            super().connection_made(transport)
            self._arm()

        def on_message_begin(self) -> None:
            super().on_message_begin()
            self._arm()

        def on_headers_complete(self) -> None:
            self._disarm()
            super().on_headers_complete()

        def connection_lost(self, exc) -> None:
            self._disarm()
            super().connection_lost(exc)

    return HeadTimeout


def serve(argv: list[str] | None = None) -> int:
    import uvicorn

    from service.app import create_app

    settings = parse_args(argv)
    configure_logging(settings.log_level)
    app = create_app(settings)
    # asyncio loop: the pool waits on worker pipes with loop.add_reader (uvloop answers
    # differently there); httptools parses HTTP. SIGINT (Ctrl-C) drains like SIGTERM: the
    # workers ignore it and uvicorn shuts down gracefully on either.
    uvicorn.run(app, host=settings.host, port=settings.port, log_config=None, loop="asyncio",
                http=head_timeout_protocol(settings.header_timeout_s),
                timeout_graceful_shutdown=int(settings.shutdown_grace_s), access_log=False)
    return 0


def cli(argv: list[str] | None = None) -> int:
    """The ``boxgrasp`` console script: ``serve`` (this room) and the method's own commands,
    ``decompose`` and ``plan`` (:mod:`boxgrasp.cli`)."""
    from boxgrasp.cli import build_parser

    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["serve"]:
        return serve(argv[1:])
    parser, commands = build_parser()
    commands.add_parser("serve", help="run the HTTP + zenoh service (see boxgrasp serve -h)")
    args = parser.parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(serve())
