"""Opening Zenoh sessions the way the project expects: explicit endpoints, no multicast.

A session may also use TLS (:class:`TlsClientSettings`: the CA that signed the service's or
router's certificate, and a client certificate for mutual TLS) and Zenoh's user/password
authentication (:class:`Credentials`); see ``docs/security.md``.
"""

from __future__ import annotations

import json
import math
import numbers
import socket
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh

from quadgrasp_client.errors import QuadgraspError

Mode = Literal["peer", "client"]
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MAX_TIMEOUT_S = float(threading.TIMEOUT_MAX)
"""The longest timeout (s) a wait can have: Python's threading limit, ~292 years."""


class SessionConfigError(QuadgraspError, ValueError):
    """The endpoints, TLS settings or credentials of a session are unusable (the message
    names which)."""


def checked_timeout(name: str, value: object) -> float:
    """``value`` as a float if it is a finite number of seconds > 0 and at most
    :data:`MAX_TIMEOUT_S`, else QuadgraspError naming ``name``."""
    # Any real number but a bool (numpy's too: a timeout computed with numpy).
    if (
        not isinstance(value, numbers.Real)
        or isinstance(value, bool)
        or not math.isfinite(value)
        or not 0 < float(value) <= MAX_TIMEOUT_S
    ):
        raise QuadgraspError(
            f"{name} must be a finite number of seconds > 0 (at most {MAX_TIMEOUT_S:.0f}), "
            f"got {value!r}"
        )
    return float(value)


# Zenoh's link protocols; those over IP take HOST:PORT.
_PROTOCOLS = frozenset(
    {"tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock"}
)
_IP_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})


def check_endpoints(kind: str, endpoints: Sequence[str]) -> list[str]:
    """``endpoints`` as a list if Zenoh can parse every one (``tcp/HOST:PORT``,
    ``tls/HOST:PORT``, ...), of a protocol Zenoh has, with a port 0..65535 for those over IP;
    else SessionConfigError naming ``kind`` and the endpoint. (Zenoh's own parse passes
    ``tcp/HOST`` without a port, ``tcp/HOST:99999`` and ``foo/HOST:1``: a configuration
    check passed them, and the session then failed to open.)"""
    if isinstance(endpoints, str) or not all(isinstance(e, str) for e in endpoints):
        raise SessionConfigError(f"{kind}: expected a list of endpoint strings, got {endpoints!r}")
    for endpoint in endpoints:
        try:
            zenoh.Config().insert_json5("connect/endpoints", json.dumps([endpoint]))
        except zenoh.ZError as exc:
            # (Zenoh's own message is a JSON5 error quoting its Rust sources: kept as the cause.)
            raise SessionConfigError(
                f"{kind}: {endpoint!r} is not a zenoh endpoint PROTOCOL/ADDRESS[?METADATA]"
                f"[#CONFIG] (e.g. {DEFAULT_ENDPOINT})"
            ) from exc
        protocol, _, address = endpoint.partition("/")
        address = address.split("?", 1)[0].split("#", 1)[0]
        if protocol not in _PROTOCOLS:
            raise SessionConfigError(
                f"{kind}: {endpoint!r}: unknown protocol {protocol!r} (one of "
                f"{', '.join(sorted(_PROTOCOLS))})"
            )
        if protocol in _IP_PROTOCOLS:
            host, colon, port = address.rpartition(":")
            if not colon or not host or not port.isdigit() or int(port) > 65535:
                raise SessionConfigError(
                    f"{kind}: {endpoint!r}: expected {protocol}/HOST:PORT with a port "
                    f"0..65535 (e.g. {DEFAULT_ENDPOINT})"
                )
    return list(endpoints)


def pem_file(what: str, path: object) -> Path:
    """``path`` as a Path if it is a readable PEM file, else SessionConfigError."""
    if not isinstance(path, str | Path) or not str(path):
        raise SessionConfigError(f"{what}: expected a file path, got {path!r}")
    p = Path(path)
    try:
        head = p.read_bytes()[:65536]
    except OSError as exc:
        raise SessionConfigError(f"{what}: cannot read {str(p)!r}: {exc.strerror}") from exc
    if b"-----BEGIN " not in head:
        raise SessionConfigError(f"{what}: {str(p)!r} is not a PEM file")
    return p


@dataclass(frozen=True)
class TlsClientSettings:
    """How a session connecting to ``tls/...`` endpoints checks the other side, and proves
    its own identity for mutual TLS.

    Parameters
    ----------
    root_ca_certificate : path
        PEM file of the certificate authority that signed the service's (or router's)
        certificate; only certificates it signed are accepted.
    certificate, private_key : path, optional
        PEM files of this client's own certificate and key, for a service or router that
        requires mutual TLS (its access control can then name the certificate's common name).
        Both or neither.
    verify_name_on_connect : bool
        Check that the certificate presented is for the host name or address of the endpoint
        (default True; turn off only for endpoints whose name is not in the certificate).

    Raises
    ------
    SessionConfigError
        A file is missing, unreadable or not PEM, or only one of ``certificate`` and
        ``private_key`` is given.
    """

    # Paths may be given as str; they are Path objects once the settings are made.
    root_ca_certificate: str | Path
    certificate: str | Path | None = None
    private_key: str | Path | None = None
    verify_name_on_connect: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "root_ca_certificate",
            pem_file("tls root_ca_certificate", self.root_ca_certificate),
        )
        if (self.certificate is None) != (self.private_key is None):
            raise SessionConfigError(
                "tls certificate and private_key: give both (mutual TLS) or neither"
            )
        if self.certificate is not None and self.private_key is not None:
            object.__setattr__(self, "certificate", pem_file("tls certificate", self.certificate))
            object.__setattr__(self, "private_key", pem_file("tls private_key", self.private_key))
        if not isinstance(self.verify_name_on_connect, bool):
            raise SessionConfigError(
                f"tls verify_name_on_connect must be a bool, got {self.verify_name_on_connect!r}"
            )

    def to_zenoh(self) -> dict[str, object]:
        """The ``transport/link/tls`` object of a Zenoh config."""
        out: dict[str, object] = {
            "root_ca_certificate": str(self.root_ca_certificate),
            "verify_name_on_connect": self.verify_name_on_connect,
        }
        if self.certificate is not None and self.private_key is not None:
            out |= {
                "enable_mtls": True,
                "connect_certificate": str(self.certificate),
                "connect_private_key": str(self.private_key),
            }
        return out


def _check_credential(what: str, value: object, *, colon: bool) -> str:
    """A user name or password Zenoh's dictionary can hold: one line, no surrounding space."""
    if not isinstance(value, str) or not value:
        raise SessionConfigError(f"{what} must be a non-empty string")
    if value != value.strip() or any(c in value for c in "\r\n"):
        raise SessionConfigError(f"{what} must be one line without surrounding whitespace")
    if not colon and ":" in value:
        raise SessionConfigError(f"{what} must not contain ':'")
    return value


@dataclass(frozen=True)
class Credentials:
    """A user name and password for Zenoh's user/password authentication (``usrpwd``).

    The password is never shown by ``repr``. Read it from a file with :meth:`from_file`
    rather than writing it in code or on a command line.

    Raises
    ------
    SessionConfigError
        An empty user or password, one with surrounding whitespace or a line break, or a user
        containing ``:`` (the separator of Zenoh's dictionary file).
    """

    user: str
    password: str = field(repr=False)

    def __post_init__(self) -> None:
        _check_credential("user", self.user, colon=False)
        _check_credential(f"password of user {self.user!r}", self.password, colon=True)

    @classmethod
    def from_file(cls, user: str, password_file: str | Path) -> Credentials:
        """Credentials whose password is the first line of ``password_file`` (one trailing
        line break allowed)."""
        try:
            text = Path(password_file).read_text("utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise SessionConfigError(f"password file {str(password_file)!r}: {exc}") from exc
        return cls(user, text.removesuffix("\n").removesuffix("\r"))

    def to_zenoh(self) -> dict[str, object]:
        """The ``transport/auth/usrpwd`` object of a Zenoh config."""
        return {"user": self.user, "password": self.password}


def zenoh_config(
    *,
    mode: Mode = "client",
    connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    listen: Sequence[str] = (),
    connect_timeout_s: float = 10.0,
    tls: TlsClientSettings | None = None,
    credentials: Credentials | None = None,
) -> zenoh.Config:
    """A Zenoh config with multicast scouting off and only the given endpoints.

    A peer with no ``listen`` endpoint would listen on every interface, and multicast scouting
    is on by default; both are set explicitly here. Opening waits up to ``connect_timeout_s``
    for the first connection (so a client may start before its router or service), and lost
    connections are retried every 0.1..2 s.

    Parameters
    ----------
    mode, connect, listen, connect_timeout_s
        As above.
    tls : TlsClientSettings, optional
        Connect over TLS: every ``connect`` endpoint must then be ``tls/HOST:PORT``, the
        session uses no other protocol, and it cannot listen.
    credentials : Credentials, optional
        Authenticate with this user name and password (Zenoh ``usrpwd``). Without TLS they
        prove who connects but the traffic itself is not encrypted.

    Raises
    ------
    QuadgraspError
        An unknown mode, or a ``connect_timeout_s`` that is no finite number of seconds > 0;
        SessionConfigError for an endpoint Zenoh cannot parse, or ``tls`` that does not fit
        the endpoints.
    """
    if mode not in ("peer", "client"):
        raise QuadgraspError(f"zenoh mode must be 'peer' or 'client', got {mode!r}")
    connect_timeout_s = checked_timeout("connect_timeout_s", connect_timeout_s)
    connect = check_endpoints("connect", connect)
    listen = check_endpoints("listen", listen)
    if tls is not None:
        plain = [e for e in connect if not e.startswith("tls/")]
        if plain or not connect:
            raise SessionConfigError(
                f"with tls set, connect to tls/HOST:PORT endpoints only, got {list(connect)!r}"
            )
        if mode == "peer" and listen:
            raise SessionConfigError("a TLS session of this client cannot listen; use no listen")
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
    if tls is not None:
        cfg.insert_json5("transport/link/tls", json.dumps(tls.to_zenoh()))
        cfg.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    if credentials is not None:
        cfg.insert_json5("transport/auth/usrpwd", json.dumps(credentials.to_zenoh()))
    return cfg


def open_session(
    *,
    mode: Mode = "client",
    connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    listen: Sequence[str] = (),
    connect_timeout_s: float = 10.0,
    tls: TlsClientSettings | None = None,
    credentials: Credentials | None = None,
) -> zenoh.Session:
    """Open a session (see :func:`zenoh_config`); a Zenoh failure becomes QuadgraspError.

    A service or router that refuses the TLS handshake or the credentials looks, to Zenoh,
    like one that cannot be reached: opening fails after ``connect_timeout_s``. The error then
    tells the two apart by a plain TCP connection to each ``tcp/`` and ``tls/`` endpoint: one
    that accepts it refused the session in Zenoh's handshake.
    """
    config = zenoh_config(
        mode=mode,
        connect=connect,
        listen=listen,
        connect_timeout_s=connect_timeout_s,
        tls=tls,
        credentials=credentials,
    )
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        who = "" if credentials is None else f", user {credentials.user!r}"
        hint = reachability(connect)
        raise QuadgraspError(
            f"cannot open a zenoh session ({mode}, connect={list(connect)}, "
            f"listen={list(listen)}{', tls' if tls is not None else ''}{who}): {exc}"
            + (f"; {hint}" if hint else "")
        ) from exc


def reachability(endpoints: Sequence[str], timeout_s: float = 1.0) -> str:
    """Why a session connecting to ``endpoints`` may not have opened, for its error message:
    which ``tcp/`` and ``tls/`` endpoints accept a plain TCP connection (so refused the Zenoh
    session in its handshake: login or certificates) and which do not (nothing listens, or no
    route); "" when none can be probed."""
    answering: list[str] = []
    silent: list[str] = []
    for endpoint in endpoints:
        protocol, _, address = endpoint.partition("/")
        # An endpoint may carry ?metadata and #configuration after the address.
        host, sep, port = address.split("?", 1)[0].split("#", 1)[0].rpartition(":")
        if protocol not in ("tcp", "tls") or not sep or not port.isdigit():
            continue
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
                answering.append(endpoint)
        except (OSError, ValueError):
            silent.append(endpoint)
    found = []
    if answering:
        found.append(
            f"{', '.join(answering)} accepted a TCP connection, so the session was refused in "
            "Zenoh's handshake: check the user and password, the certificates (the CA, and a "
            "client certificate where mutual TLS is on) and tls/ against tcp/"
        )
    if silent:
        found.append(f"nothing accepts TCP connections at {', '.join(silent)}")
    return "; ".join(found)
