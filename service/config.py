"""The service configuration: one TOML file plus command-line overrides, checked once.

Defaults work with no file at all: a peer listening on ``tcp/127.0.0.1:7447``, multicast
scouting off, cell ``cell0``.

```toml
[zenoh]
mode = "peer"                      # or "client" (then set connect to a router)
listen = ["tcp/127.0.0.1:7447"]
connect = []
# [zenoh.tls], [zenoh.auth], [zenoh.access_control]: TLS, users, who may do what
# (service/security.py, docs/security.md); off by default.
[service]
cell = "cell0"
prefix = "quadgrasp"
# service_id = "svc-a"            # default "svc-<hostname>-<pid>"
workers = 2                        # threads answering queries (each plans one at a time)
processes = 0                      # planner processes (0: plan in the worker threads);
                                   # they take frames through /dev/shm (docker/README.md)
queue_depth = 16                   # queries waiting beyond that are answered "busy"
frames_per_camera = 8              # frames kept per camera for frame_id lookups
max_frame_bytes = 67108864         # 64 MiB
max_frame_pixels = 50000000
max_frame_store_bytes = 1073741824 # 1 GiB: camera frames kept in all; the oldest go first
rrd = "out/session.rrd"            # record every plan to Rerun (default: off)
rerun_connect = "rerun+http://127.0.0.1:9876/proxy"   # and/or stream to a live viewer
mcap = "out/session.mcap"          # record to MCAP (default: off)
record_queue_depth = 64            # plans waiting to be recorded before they are dropped
record_keep_files = 0              # finished rotated files kept per recording (0: all)
record_min_free_mib = 64           # recording pauses while its disk has less free (0: never)

[cameras.cam0]                     # a calibrated camera: replies carry grasps in table mm
frame = "table"
table_from_image = [[0.5, 0.0, -160.0], [0.0, -0.5, 120.0], [0.0, 0.0, 1.0]]   # px -> mm
# or a lens model and the table's pose (see service/calibration.py; grasp-calibrate writes it):
# camera_matrix = [[800, 0, 319.5], [0, 800, 239.5], [0, 0, 1]]
# dist_coeffs = [-0.2, 0.05, 0, 0, 0]
# camera_from_table_rvec = [3.14159, 0, 0]
# camera_from_table_tvec_mm = [0, 0, 500]
```
"""

from __future__ import annotations

import json
import os
import socket
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import zenoh
from quadgrasp_client.errors import ProtocolError, QuadgraspError
from quadgrasp_client.protocol import Keys, check_name, check_prefix
from quadgrasp_client.session import (
    Mode,
    SessionConfigError,
    check_endpoints,
    reachability,
    zenoh_config,
)

from service.calibration import TableMapping
from service.errors import ConfigError
from service.security import (
    AccessControl,
    AuthSettings,
    TlsSettings,
    access_control_from_toml,
    auth_from_toml,
    check_security,
    tls_from_toml,
)


def _default_service_id() -> str:
    """``svc-<host>-<pid>``, reduced to the allowed name characters."""
    host = "".join(c if c.isalnum() or c in "-_" else "-" for c in socket.gethostname())
    return f"svc-{host[:40] or 'host'}-{os.getpid()}"


DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)
"""Where a peer listens unless told otherwise (a client listens nowhere)."""


@dataclass(frozen=True)
class ZenohSettings:
    """How the service's session joins the Zenoh network.

    ``listen`` defaults to :data:`DEFAULT_LISTEN` for a peer. A client (``mode="client"``)
    only connects: it listens nowhere, so the peer's default is dropped there, and any other
    listen endpoint is refused (it would be ignored, and with ``tls`` it would fail the
    encryption check).
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = DEFAULT_LISTEN
    connect: tuple[str, ...] = ()
    # Security (service/security.py); None: off.
    tls: TlsSettings | None = None
    auth: AuthSettings | None = None
    access_control: AccessControl | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client"):
            raise ConfigError("zenoh.mode", f"must be 'peer' or 'client', got {self.mode!r}")
        if self.mode == "client" and self.listen == DEFAULT_LISTEN:
            object.__setattr__(self, "listen", ())
        for name in ("listen", "connect"):
            # As Zenoh parses them (strings, PROTOCOL/ADDRESS): --check-config passed "tcp/",
            # with which the service then could not start.
            try:
                check_endpoints(name, getattr(self, name))
            except SessionConfigError as exc:
                raise ConfigError(f"zenoh.{name}", str(exc).split(": ", 1)[-1]) from exc
        if self.mode == "client" and not self.connect:
            raise ConfigError("zenoh.connect", "client mode needs at least one endpoint")
        if self.mode == "client" and self.listen:
            raise ConfigError(
                "zenoh.listen",
                f"a client listens nowhere, got {list(self.listen)!r}: remove it, or use "
                "mode = 'peer'",
            )
        if self.mode == "peer" and not self.listen and not self.connect:
            raise ConfigError("zenoh", "a peer needs a listen or a connect endpoint")
        for name, cls in (("tls", TlsSettings), ("auth", AuthSettings)):
            if not isinstance(getattr(self, name), cls | None):
                raise ConfigError(f"zenoh.{name}", f"must be a {cls.__name__}")
        if not isinstance(self.access_control, AccessControl | None):
            raise ConfigError("zenoh.access_control", "must be an AccessControl")
        check_security(
            mode=self.mode,
            listen=self.listen,
            connect=self.connect,
            tls=self.tls,
            auth=self.auth,
            access_control=self.access_control,
        )

    def to_dict(self) -> dict[str, Any]:
        """``mode``, ``listen``, ``connect``, and the security tables that are set (paths
        and user names, never a password)."""
        d: dict[str, Any] = {
            "mode": self.mode,
            "listen": list(self.listen),
            "connect": list(self.connect),
        }
        for name in ("tls", "auth", "access_control"):
            value = getattr(self, name)
            if value is not None:
                d[name] = value.to_dict()
        return d

    def zenoh_config(self, keys: Keys) -> zenoh.Config:
        """The service session's Zenoh config: that of
        :func:`quadgrasp_client.session.zenoh_config`, plus TLS (then no other protocol),
        user/password and the access control on the cell of ``keys``, if set. Reads the
        password file now.
        """
        cfg = zenoh_config(mode=self.mode, connect=self.connect, listen=self.listen)
        if self.tls is not None:
            cfg.insert_json5("transport/link/tls", json.dumps(self.tls.to_zenoh()))
            cfg.insert_json5("transport/link/protocols", json.dumps(["tls"]))
        if self.auth is not None:
            cfg.insert_json5("transport/auth/usrpwd", json.dumps(self.auth.to_zenoh()))
        if self.access_control is not None:
            cfg.insert_json5("access_control", json.dumps(self.access_control.to_zenoh(keys)))
        return cfg

    def open_session(self, keys: Keys) -> zenoh.Session:
        """Open the session of :meth:`zenoh_config`; a Zenoh failure becomes QuadgraspError."""
        try:
            return zenoh.open(self.zenoh_config(keys))
        except zenoh.ZError as exc:
            hint = reachability(self.connect)
            raise QuadgraspError(
                f"cannot open the service's zenoh session ({self.mode}, "
                f"listen={list(self.listen)}, connect={list(self.connect)}): {exc}"
                + (f"; {hint}" if hint else "")
            ) from exc


@dataclass(frozen=True)
class ServiceConfig:
    """Everything the service needs, validated on construction."""

    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    cell: str = "cell0"
    prefix: str = "quadgrasp"
    service_id: str = field(default_factory=_default_service_id)
    workers: int = 2
    # Planner processes: more throughput under many clients (both cores plan; bench/soak.py),
    # at ~1 ms more latency a query for a client asking one at a time (bench/service.py case
    # 5: the hand-over, and a planner woken from idle); 0 by default.
    processes: int = 0
    queue_depth: int = 16
    frames_per_camera: int = 8
    max_frame_bytes: int = 64 * 1024 * 1024
    max_frame_pixels: int = 50_000_000
    # All the camera frames kept, payload bytes: beyond it the oldest go first (of whichever
    # camera), so what the cameras send cannot exhaust memory (64 cameras x 8 frames of
    # max_frame_bytes would be 32 GiB).
    max_frame_store_bytes: int = 1 << 30
    rrd: str | None = None
    rerun_connect: str | None = None
    mcap: str | None = None
    record_queue_depth: int = 64
    # Finished rotated files kept per recording besides the one being written, the newest
    # (0: every file): a bound on its disk use.
    record_keep_files: int = 0
    # A recording pauses (counted, logged) while its folder's disk has less free than this,
    # MiB: a full disk breaks the log and the cell's other programs too (service/sinks/disk.py).
    record_min_free_mib: int = 64
    # Per camera name: its image-to-table mapping. Cameras not listed answer in pixels only.
    cameras: Mapping[str, TableMapping] = field(default_factory=dict)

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
            ("record_keep_files", 0, 1_000_000),
            ("record_min_free_mib", 0, 2**30),
            ("frames_per_camera", 1, 1000),
            ("max_frame_bytes", 1024, 2**40),
            ("max_frame_pixels", 64, 2**31),
            ("max_frame_store_bytes", 1024, 2**44),
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
                raise ConfigError(
                    f"service.{name}", f"must be an integer in [{lo}, {hi}], got {value!r}"
                )

        if self.max_frame_store_bytes < self.max_frame_bytes:
            raise ConfigError(
                "service.max_frame_store_bytes",
                f"must hold a frame of max_frame_bytes ({self.max_frame_bytes}), "
                f"got {self.max_frame_store_bytes}",
            )
        for name in ("rrd", "rerun_connect", "mcap"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, str) or not value):
                raise ConfigError(f"service.{name}", f"must be a non-empty string, got {value!r}")
        for camera, mapping in self.cameras.items():
            try:
                check_name("camera", camera)
            except ProtocolError as exc:
                raise ConfigError(f"cameras.{camera}", str(exc)) from exc
            if not isinstance(mapping, TableMapping):
                raise ConfigError(f"cameras.{camera}", "must be a TableMapping")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (the health queryable reports it)."""
        d = asdict(replace(self, cameras={}))
        d["zenoh"] = self.zenoh.to_dict()
        d["cameras"] = {name: m.to_dict() for name, m in self.cameras.items()}
        return d

    @staticmethod
    def load(path: Path | None = None, **overrides: Any) -> ServiceConfig:
        """Read a TOML file (optional), then apply overrides (None values are ignored).

        Overrides use the flat field names, plus ``mode``, ``listen`` and ``connect`` for the
        ``[zenoh]`` table. Relative paths in ``[zenoh.tls]`` and ``[zenoh.auth]`` are taken
        from the file's folder (so a config and its certificates move together), and every
        file they name must be readable now.
        """
        data: dict[str, Any] = {}
        if path is not None:
            try:
                data = tomllib.loads(Path(path).read_text())
            except (OSError, tomllib.TOMLDecodeError) as exc:
                raise ConfigError(str(path), str(exc)) from exc
        extra = set(data) - {"zenoh", "service", "cameras"}
        if extra:
            raise ConfigError(
                str(path), f"unknown tables {sorted(extra)}; use [zenoh], [service], [cameras.*]"
            )
        cameras_table = data.get("cameras", {})
        if not isinstance(cameras_table, dict) or not all(
            isinstance(v, dict) for v in cameras_table.values()
        ):
            raise ConfigError("cameras", "must be tables [cameras.NAME] of mapping fields")
        cameras = {
            name: TableMapping.from_dict(table, owner=f"cameras.{name}")
            for name, table in cameras_table.items()
        }
        z = _table(data, "zenoh")
        s = _table(data, "service")
        for key in ("mode", "listen", "connect"):
            if overrides.get(key) is not None:
                z[key] = overrides.pop(key)
            else:
                overrides.pop(key, None)
        s.update({k: v for k, v in overrides.items() if v is not None})
        znames = {f.name for f in fields(ZenohSettings)}
        snames = {f.name for f in fields(ServiceConfig)} - {"zenoh", "cameras"}
        if set(z) - znames:
            raise ConfigError("[zenoh]", f"unknown keys {sorted(set(z) - znames)}")
        base = Path.cwd() if path is None else Path(path).parent
        if "tls" in z:
            z["tls"] = tls_from_toml(z["tls"], base)
        if "auth" in z:
            z["auth"] = auth_from_toml(z["auth"], base)
        if "access_control" in z:
            z["access_control"] = access_control_from_toml(z["access_control"])
        if set(s) - snames:
            raise ConfigError("[service]", f"unknown keys {sorted(set(s) - snames)}")
        for key in ("listen", "connect"):
            if key in z:
                value = [z[key]] if isinstance(z[key], str) else z[key]
                if not isinstance(value, list | tuple):
                    raise ConfigError(
                        f"zenoh.{key}", f"must be an endpoint or a list of them, got {value!r}"
                    )
                z[key] = tuple(value)
        return ServiceConfig(zenoh=ZenohSettings(**z), cameras=cameras, **s)


def _table(data: dict[str, Any], name: str) -> dict[str, Any]:
    """A copy of the TOML table ``[name]`` (empty if absent); ConfigError if not a table."""
    value = data.get(name, {})
    if not isinstance(value, dict):
        raise ConfigError(name, f"must be a table [{name}], got {value!r}")
    return dict(value)
