"""The service configuration: one TOML file plus command-line overrides, checked once.

Defaults work with no file at all: a peer listening on ``tcp/127.0.0.1:7447``, multicast
scouting off, cell ``cell0``.

```toml
[zenoh]
mode = "peer"                      # or "client" (then set connect to a router)
listen = ["tcp/127.0.0.1:7447"]
connect = []
[service]
cell = "cell0"
prefix = "quadgrasp"
service_id = "svc-<hostname>-<pid>"   # default
workers = 2                        # threads answering queries (each plans one at a time)
processes = 0                      # planner processes (0: plan in the worker threads)
queue_depth = 16                   # queries waiting beyond that are answered "busy"
frames_per_camera = 8              # frames kept per camera for frame_id lookups
max_frame_bytes = 67108864         # 64 MiB
max_frame_pixels = 50000000
rrd = "out/session.rrd"            # record every plan to Rerun (default: off)
rerun_connect = "rerun+http://127.0.0.1:9876/proxy"   # and/or stream to a live viewer
mcap = "out/session.mcap"          # record to MCAP (default: off)
record_queue_depth = 64            # plans waiting to be recorded before they are dropped
```
"""

from __future__ import annotations

import os
import socket
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from quadgrasp_client.errors import ProtocolError
from quadgrasp_client.protocol import check_name, check_prefix
from quadgrasp_client.session import Mode

from service.errors import ConfigError


def _default_service_id() -> str:
    """``svc-<host>-<pid>``, reduced to the allowed name characters."""
    host = "".join(c if c.isalnum() or c in "-_" else "-" for c in socket.gethostname())
    return f"svc-{host[:40] or 'host'}-{os.getpid()}"


@dataclass(frozen=True)
class ZenohSettings:
    """How the service's session joins the Zenoh network."""

    mode: Mode = "peer"
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client"):
            raise ConfigError("zenoh.mode", f"must be 'peer' or 'client', got {self.mode!r}")
        for name in ("listen", "connect"):
            value = getattr(self, name)
            if not all(isinstance(e, str) and "/" in e for e in value):
                raise ConfigError(
                    f"zenoh.{name}", f"endpoints look like tcp/HOST:PORT, got {list(value)!r}"
                )
        if self.mode == "client" and not self.connect:
            raise ConfigError("zenoh.connect", "client mode needs at least one endpoint")
        if self.mode == "peer" and not self.listen and not self.connect:
            raise ConfigError("zenoh", "a peer needs a listen or a connect endpoint")


@dataclass(frozen=True)
class ServiceConfig:
    """Everything the service needs, validated on construction."""

    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    cell: str = "cell0"
    prefix: str = "quadgrasp"
    service_id: str = field(default_factory=_default_service_id)
    workers: int = 2
    # Planner processes: more throughput under many clients (both cores plan), at ~2-3 ms more
    # latency a query for the frame's trip to the process (bench/service.py); 0 by default.
    processes: int = 0
    queue_depth: int = 16
    frames_per_camera: int = 8
    max_frame_bytes: int = 64 * 1024 * 1024
    max_frame_pixels: int = 50_000_000
    rrd: str | None = None
    rerun_connect: str | None = None
    mcap: str | None = None
    record_queue_depth: int = 64

    def __post_init__(self) -> None:
        try:
            check_name("cell", self.cell)
            check_prefix(self.prefix)
            check_name("service", self.service_id)
        except ProtocolError as exc:
            raise ConfigError("service", str(exc)) from exc
        for name, lo, hi in (
            ("workers", 1, 64),
            ("processes", 0, 64),
            ("queue_depth", 1, 100_000),
            ("record_queue_depth", 1, 100_000),
            ("frames_per_camera", 1, 1000),
            ("max_frame_bytes", 1024, 2**40),
            ("max_frame_pixels", 64, 2**31),
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
                raise ConfigError(
                    f"service.{name}", f"must be an integer in [{lo}, {hi}], got {value!r}"
                )

        for name in ("rrd", "rerun_connect", "mcap"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value):
                raise ConfigError(f"service.{name}", f"must be a non-empty string, got {value!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (the health queryable reports it)."""
        d = asdict(self)
        d["zenoh"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["zenoh"].items()}
        return d

    @staticmethod
    def load(path: Path | None = None, **overrides: Any) -> ServiceConfig:
        """Read a TOML file (optional), then apply overrides (None values are ignored).

        Overrides use the flat field names, plus ``mode``, ``listen`` and ``connect`` for the
        ``[zenoh]`` table.
        """
        data: dict[str, Any] = {}
        if path is not None:
            try:
                data = tomllib.loads(Path(path).read_text())
            except (OSError, tomllib.TOMLDecodeError) as exc:
                raise ConfigError(str(path), str(exc)) from exc
        extra = set(data) - {"zenoh", "service"}
        if extra:
            raise ConfigError(str(path), f"unknown tables {sorted(extra)}; use [zenoh], [service]")
        z = dict(data.get("zenoh", {}))
        s = dict(data.get("service", {}))
        for key in ("mode", "listen", "connect"):
            if overrides.get(key) is not None:
                z[key] = overrides.pop(key)
            else:
                overrides.pop(key, None)
        s.update({k: v for k, v in overrides.items() if v is not None})
        znames = {f.name for f in fields(ZenohSettings)}
        snames = {f.name for f in fields(ServiceConfig)} - {"zenoh"}
        if set(z) - znames:
            raise ConfigError("[zenoh]", f"unknown keys {sorted(set(z) - znames)}")
        if set(s) - snames:
            raise ConfigError("[service]", f"unknown keys {sorted(set(s) - snames)}")
        for key in ("listen", "connect"):
            if key in z:
                if isinstance(z[key], str):
                    z[key] = [z[key]]
                z[key] = tuple(z[key])
        return ServiceConfig(zenoh=ZenohSettings(**z), **s)
