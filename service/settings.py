"""Service settings: flags of ``boxgrasp serve`` and ``BOXGRASP_*`` environment variables."""

from __future__ import annotations

import math
import os
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


def available_cpus(cgroup: Path = Path("/sys/fs/cgroup")) -> int:
    """The cores this process may use: its CPU affinity, capped by a cgroup CPU quota (v2
    ``cpu.max``, v1 ``cpu.cfs_quota_us``/``cpu.cfs_period_us``) rounded up — a container
    limited to 2 CPUs on a 64-core host gets 2 workers, not 64."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    quota = None
    try:
        limit, period = (cgroup / "cpu.max").read_text().split()[:2]
        if limit != "max":
            quota = int(limit) / int(period)
    except (OSError, ValueError):
        try:
            limit = int((cgroup / "cpu" / "cpu.cfs_quota_us").read_text())
            period = int((cgroup / "cpu" / "cpu.cfs_period_us").read_text())
            if limit > 0 and period > 0:
                quota = limit / period
        except (OSError, ValueError):
            pass
    if quota is not None:
        cores = min(cores or 1, math.ceil(quota))
    return max(1, cores or 1)


class Settings(BaseSettings):
    """Every setting has an environment variable ``BOXGRASP_<NAME>`` (lists as JSON)."""

    model_config = SettingsConfigDict(env_prefix="BOXGRASP_", extra="forbid")

    host: str = Field("127.0.0.1", description="HTTP bind address (0.0.0.0 in containers)")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port (0: any free port)")
    workers: int = Field(default_factory=available_cpus, ge=1, le=256,
                         description="planner processes (default: the cores this process may "
                         "use, a cgroup CPU quota included)")
    queue_depth: int = Field(8, ge=0, le=10_000,
                             description="requests that may wait for a worker before 503")
    deadline_ms: float = Field(10_000, gt=0, description="default and upper bound per request")
    max_body_bytes: int = Field(64 * 1024 * 1024, gt=0, description="413 above this")
    max_points: int = Field(2_000_000, gt=0, description="413 above this many points")
    max_image_pixels: int = Field(20_000_000, gt=0, description=(
        "413 for an image whose header declares more pixels (each image)"))
    header_timeout_s: float = Field(10.0, gt=0, description=(
        "a connection that has not sent a whole request head in this long is closed (idle "
        "or half-sent)"))
    body_timeout_s: float = Field(30.0, gt=0, description=(
        "408 for a body that has not arrived in this long"))
    retry_after_s: int = Field(1, ge=0, description="Retry-After of a 503")
    shutdown_grace_s: float = Field(30.0, ge=0, description="time in-flight requests get")
    zenoh: bool = Field(True, description="open a zenoh session next to HTTP")
    zenoh_mode: str = Field("peer", pattern="^(peer|client|router)$")
    zenoh_connect: list[str] = Field([], description="zenoh endpoints to connect to")
    zenoh_listen: list[str] = Field([], description="zenoh endpoints to listen on")
    zenoh_scouting: bool = Field(True, description="multicast scouting for peers")
    zenoh_prefix: str = Field("boxgrasp", min_length=1, description="key prefix")
    zenoh_robots: str = Field(
        "*", pattern=r"^[^/]*$",
        description="the robots whose clouds on <prefix>/<robot>/cloud this replica plans: a "
                    "key-expression chunk (`*` all, `arm-$*` those named arm-…, `arm-1`), "
                    "empty for none; replicas on one router should split the robots, or each "
                    "plans every cloud")
    log_level: str = Field("info", pattern="^(debug|info|warning|error)$")

    @field_validator("zenoh_prefix", "zenoh_robots")
    @classmethod
    def _key_expression(cls, value: str) -> str:
        if value:
            import zenoh

            try:
                zenoh.KeyExpr(f"{value}/cloud")
            except Exception as error:  # noqa: BLE001 - zenoh raises its own ZError
                hint = " (a wildcard inside a name is `$*`, e.g. arm-$*)" if "*" in value else ""
                raise ValueError(f"{value!r} is not a zenoh key expression{hint}: "
                                 f"{str(error).split(' at ')[0]}") from None
        return value
