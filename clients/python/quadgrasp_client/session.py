"""Opening Zenoh sessions the way the project expects: explicit endpoints, no multicast."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Literal

import zenoh

from quadgrasp_client.errors import QuadgraspError

Mode = Literal["peer", "client"]
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def zenoh_config(
    *,
    mode: Mode = "client",
    connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    listen: Sequence[str] = (),
    connect_timeout_s: float = 10.0,
) -> zenoh.Config:
    """A Zenoh config with multicast scouting off and only the given endpoints.

    A peer with no ``listen`` endpoint would listen on every interface, and multicast scouting
    is on by default; both are set explicitly here. Opening waits up to ``connect_timeout_s``
    for the first connection (so a client may start before its router or service), and lost
    connections are retried every 0.1..2 s.
    """
    if mode not in ("peer", "client"):
        raise QuadgraspError(f"zenoh mode must be 'peer' or 'client', got {mode!r}")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if mode == "peer":
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    if connect:
        cfg.insert_json5("connect/timeout_ms", json.dumps({mode: int(connect_timeout_s * 1000)}))
        cfg.insert_json5(
            "connect/retry",
            json.dumps({"period_init_ms": 100, "period_max_ms": 2000, "period_increase_factor": 2}),
        )
    return cfg


def open_session(
    *,
    mode: Mode = "client",
    connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    listen: Sequence[str] = (),
    connect_timeout_s: float = 10.0,
) -> zenoh.Session:
    """Open a session (see :func:`zenoh_config`); a Zenoh failure becomes QuadgraspError."""
    try:
        return zenoh.open(
            zenoh_config(
                mode=mode, connect=connect, listen=listen, connect_timeout_s=connect_timeout_s
            )
        )
    except zenoh.ZError as exc:
        raise QuadgraspError(
            f"cannot open a zenoh session ({mode}, connect={list(connect)}, "
            f"listen={list(listen)}): {exc}"
        ) from exc
