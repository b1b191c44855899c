"""Who may reach the service, and how: TLS, user/password authentication, access control.

These are the ``[zenoh.tls]``, ``[zenoh.auth]`` and ``[zenoh.access_control]`` tables of the
service TOML (read by :meth:`service.config.ServiceConfig.load`); each becomes a part of the
service's Zenoh configuration, so Zenoh itself enforces them (docs/security.md):

```toml
[zenoh]
mode = "peer"
listen = ["tls/0.0.0.0:7447"]

[zenoh.tls]                              # Zenoh transport/link/tls
root_ca_certificate = "certs/ca.pem"     # relative paths: from the TOML file's folder
listen_certificate = "certs/service.pem"
listen_private_key = "certs/service-key.pem"
enable_mtls = false                      # true: clients must present a certificate

[zenoh.auth]                             # Zenoh transport/auth/usrpwd
dictionary_file = "certs/users.txt"      # "user:password" lines: who may connect
# user = "svc-a"                         # this service's own user, when it connects out
# password_file = "certs/svc-a.password"

[zenoh.access_control]                   # Zenoh access_control, default_permission "deny"
[[zenoh.access_control.grants]]
id = "cameras"
usernames = ["cam0"]
allow = ["publish_frames"]
cameras = ["cam0"]                       # only these camera keys (default: any camera)
[[zenoh.access_control.grants]]
id = "controllers"
usernames = ["ctl0"]
allow = ["plan", "health", "results"]
```

A grant names its subjects (``usernames``, ``cert_common_names``, ``interfaces``: within a
list any one matches, across lists all must) and what they may do (:data:`CAPABILITIES`);
:meth:`AccessControl.to_zenoh` expands it to Zenoh's ``rules``/``subjects``/``policies`` on the
cell's own key expressions (the table is :data:`PERMISSIONS`, also in docs/security.md).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal, get_args

from quadgrasp_client.errors import ProtocolError, QuadgraspError
from quadgrasp_client.protocol import Keys, check_name
from quadgrasp_client.session import Credentials, SessionConfigError, pem_file

from service.errors import ConfigError

Capability = Literal["publish_frames", "plan", "health", "results", "serve"]
CAPABILITIES: tuple[Capability, ...] = get_args(Capability)
Flow = Literal["ingress", "egress"]

# What the node enforcing the ACL (the service as a peer, or a router) lets a subject do, as
# (message, flow, key under {prefix}/{cell}/). Ingress: from the subject; egress: to it.
# "{camera}" is each camera of the grant's ``cameras`` (default: "*").
_DISCOVERY: tuple[tuple[str, Flow, str], ...] = (
    ("declare_liveliness_subscriber", "ingress", "service/*"),
    ("liveliness_query", "ingress", "service/*"),
    ("liveliness_token", "egress", "service/*"),
)
PERMISSIONS: Mapping[Capability, tuple[tuple[str, Flow, str], ...]] = {
    # A camera puts frames; it is told of the service's subscription (a declared publisher
    # only sends once it knows of a matching subscriber).
    "publish_frames": (
        ("put", "ingress", "camera/{camera}/image"),
        ("declare_subscriber", "egress", "camera/*/image"),
    ),
    # A controller finds the live services and queries their plan queryables.
    "plan": (("query", "ingress", "plan/*"), ("reply", "egress", "plan/*"), *_DISCOVERY),
    "health": (("query", "ingress", "health/*"), ("reply", "egress", "health/*"), *_DISCOVERY),
    # A monitor subscribes to every reply.
    "results": (("declare_subscriber", "ingress", "result"), ("put", "egress", "result")),
    # A service replica behind a router (for a router's access control).
    "serve": (
        ("declare_subscriber", "ingress", "camera/*/image"),
        ("put", "egress", "camera/*/image"),
        ("declare_queryable", "ingress", "plan/*"),
        ("query", "egress", "plan/*"),
        ("reply", "ingress", "plan/*"),
        ("declare_queryable", "ingress", "health/*"),
        ("query", "egress", "health/*"),
        ("reply", "ingress", "health/*"),
        ("put", "ingress", "result"),
        ("declare_subscriber", "egress", "result"),
        ("liveliness_token", "ingress", "service/*"),
    ),
}

_ID_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,64}")


def _pem(where: str, value: object) -> Path:
    """A readable PEM file, else ConfigError naming ``where``."""
    if not isinstance(value, Path):
        raise ConfigError(where, f"must be a file path, got {value!r}")
    try:
        return pem_file("PEM file", value)
    except SessionConfigError as exc:
        raise ConfigError(where, str(exc)) from exc


def _strings(where: str, value: object) -> tuple[str, ...]:
    """A tuple of non-empty one-line strings."""
    if not isinstance(value, tuple) or not all(
        isinstance(v, str) and v and v == v.strip() and "\n" not in v for v in value
    ):
        raise ConfigError(where, f"must be a list of non-empty one-line strings, got {value!r}")
    if len(set(value)) != len(value):
        raise ConfigError(where, f"lists an entry twice: {list(value)!r}")
    return value


def read_dictionary(where: str, path: Path) -> dict[str, str]:
    """The users of a Zenoh user/password dictionary file, checked the way Zenoh reads it.

    One ``user:password`` a line (split at the first ``:``; Zenoh trims spaces around
    both), blank lines allowed. Zenoh refuses comments and empty passwords and keeps the last
    of two lines for one user; a duplicate is refused here.
    """
    try:
        text = path.read_text("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(where, f"cannot read {str(path)!r}: {exc}") from exc
    users: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        user, sep, password = (part.strip() for part in line.partition(":"))
        if not sep or not user or not password:
            raise ConfigError(
                where, f"{str(path)!r} line {number}: expected user:password (no comments)"
            )
        if user in users:
            raise ConfigError(where, f"{str(path)!r} line {number}: user {user!r} again")
        users[user] = password
    if not users:
        raise ConfigError(where, f"{str(path)!r} lists no user")
    return users


@dataclass(frozen=True)
class TlsSettings:
    """``[zenoh.tls]``: certificates for ``tls/`` endpoints (Zenoh ``transport/link/tls``).

    Every path must be a readable PEM file when the configuration is loaded.

    Parameters
    ----------
    root_ca_certificate : Path, optional
        The CA that signed the certificates this service accepts: the router's when it
        connects, the clients' when ``enable_mtls`` is on and it listens.
    listen_certificate, listen_private_key : Path, optional
        The service's own certificate and key, for ``tls/`` listen endpoints.
    connect_certificate, connect_private_key : Path, optional
        The certificate and key it presents when it connects with ``enable_mtls``.
    enable_mtls : bool
        Mutual TLS: clients must present a certificate signed by ``root_ca_certificate``
        (and access control may name its common name); default False.
    verify_name_on_connect : bool
        Check the router's certificate against the endpoint's host name; default True.
    """

    root_ca_certificate: Path | None = None
    listen_certificate: Path | None = None
    listen_private_key: Path | None = None
    connect_certificate: Path | None = None
    connect_private_key: Path | None = None
    enable_mtls: bool = False
    verify_name_on_connect: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("enable_mtls", "verify_name_on_connect"):
                if not isinstance(value, bool):
                    raise ConfigError(f"zenoh.tls.{f.name}", f"must be true or false: {value!r}")
            elif value is not None:
                _pem(f"zenoh.tls.{f.name}", value)
        for side in ("listen", "connect"):
            cert = getattr(self, f"{side}_certificate")
            key = getattr(self, f"{side}_private_key")
            if (cert is None) != (key is None):
                raise ConfigError(
                    f"zenoh.tls.{side}_certificate",
                    f"{side}_certificate and {side}_private_key go together",
                )

    def to_zenoh(self) -> dict[str, Any]:
        """The ``transport/link/tls`` object."""
        return {
            f.name: str(v) if isinstance(v := getattr(self, f.name), Path) else v
            for f in fields(self)
            if getattr(self, f.name) is not None
        }

    def to_dict(self) -> dict[str, Any]:
        """Every field, paths as strings (nothing here is secret)."""
        return {
            f.name: str(v) if isinstance(v := getattr(self, f.name), Path) else v
            for f in fields(self)
        }


@dataclass(frozen=True)
class AuthSettings:
    """``[zenoh.auth]``: Zenoh's user/password authentication (``transport/auth/usrpwd``).

    Parameters
    ----------
    dictionary_file : Path, optional
        ``user:password`` lines: only these users may open a session with the service (on
        its listen endpoints). Zenoh reads the passwords in clear: keep the file private.
    user, password_file : optional
        The service's own user name, and a file whose first line is its password: what it
        presents when it connects to a router that checks users. Both or neither. (The
        password itself is never in the TOML, in ``--check-config`` or in the health reply.)
    """

    user: str | None = None
    password_file: Path | None = None
    dictionary_file: Path | None = None

    def __post_init__(self) -> None:
        if (self.user is None) != (self.password_file is None):
            raise ConfigError("zenoh.auth.user", "user and password_file go together")
        if self.user is None and self.dictionary_file is None:
            raise ConfigError("zenoh.auth", "set dictionary_file, or user and password_file")
        if self.user is not None:
            self.credentials()
        if self.dictionary_file is not None:
            if not isinstance(self.dictionary_file, Path):
                raise ConfigError("zenoh.auth.dictionary_file", "must be a file path")
            self.users()

    def credentials(self) -> Credentials | None:
        """The service's own user and password (read from ``password_file`` now)."""
        if self.user is None or self.password_file is None:
            return None
        if not isinstance(self.password_file, Path):
            raise ConfigError("zenoh.auth.password_file", "must be a file path")
        try:
            return Credentials.from_file(self.user, self.password_file)
        except QuadgraspError as exc:
            raise ConfigError("zenoh.auth", str(exc)) from exc

    def users(self) -> frozenset[str]:
        """The user names of ``dictionary_file`` (empty without one)."""
        if self.dictionary_file is None:
            return frozenset()
        return frozenset(read_dictionary("zenoh.auth.dictionary_file", self.dictionary_file))

    def to_zenoh(self) -> dict[str, Any]:
        """The ``transport/auth/usrpwd`` object (with the password, read now)."""
        out: dict[str, Any] = {}
        creds = self.credentials()
        if creds is not None:
            out |= creds.to_zenoh()
        if self.dictionary_file is not None:
            out["dictionary_file"] = str(self.dictionary_file)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The settings without the password."""
        return {
            "user": self.user,
            "password_file": None if self.password_file is None else str(self.password_file),
            "dictionary_file": None if self.dictionary_file is None else str(self.dictionary_file),
        }


@dataclass(frozen=True)
class AclGrant:
    """One ``[[zenoh.access_control.grants]]``: these subjects may do these things.

    Parameters
    ----------
    id : str
        Unique among the grants (``[A-Za-z0-9_-]``, at most 64 characters).
    allow : tuple of Capability
        What the subjects may do: ``publish_frames``, ``plan``, ``health`` (both with
        discovery of the live services), ``results``, ``serve`` (a replica, at a router).
    usernames, cert_common_names, interfaces : tuple of str
        Who: Zenoh user names (``[zenoh.auth]``), certificate common names (mutual TLS),
        and local network interfaces they come through. Any one of a list matches; every
        list given must match. At least one list must be given (no grant to everybody).
    cameras : tuple of str
        With ``publish_frames``: the only cameras they may publish as (default: any).
    """

    id: str
    allow: tuple[Capability, ...]
    usernames: tuple[str, ...] = ()
    cert_common_names: tuple[str, ...] = ()
    interfaces: tuple[str, ...] = ()
    cameras: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not _ID_PATTERN.fullmatch(self.id):
            raise ConfigError(
                "zenoh.access_control.grants.id", f"must match [A-Za-z0-9_-]{{1,64}}: {self.id!r}"
            )
        where = f"zenoh.access_control.grants[{self.id}]"
        allow = _strings(f"{where}.allow", self.allow)
        unknown = [a for a in allow if a not in CAPABILITIES]
        if not allow or unknown:
            raise ConfigError(
                f"{where}.allow", f"must list some of {list(CAPABILITIES)}, got {list(allow)!r}"
            )
        for name in ("usernames", "cert_common_names", "interfaces"):
            _strings(f"{where}.{name}", getattr(self, name))
        if not (self.usernames or self.cert_common_names or self.interfaces):
            raise ConfigError(
                where, "name its subjects: usernames, cert_common_names and/or interfaces"
            )
        for camera in _strings(f"{where}.cameras", self.cameras):
            try:
                check_name("camera", camera)
            except ProtocolError as exc:
                raise ConfigError(f"{where}.cameras", str(exc)) from exc
        if self.cameras and "publish_frames" not in allow:
            raise ConfigError(f"{where}.cameras", "only restricts publish_frames")

    def permissions(self) -> list[tuple[str, Flow, str]]:
        """(message, flow, key suffix) allowed, sorted, without duplicates."""
        cameras = self.cameras or ("*",)
        out: set[tuple[str, Flow, str]] = set()
        for capability in self.allow:
            for message, flow, key in PERMISSIONS[capability]:
                for camera in cameras if "{camera}" in key else ("",):
                    out.add((message, flow, key.format(camera=camera)))
        return sorted(out)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict."""
        lists = {f.name: list(getattr(self, f.name)) for f in fields(self) if f.name != "id"}
        return {"id": self.id, **lists}


@dataclass(frozen=True)
class AccessControl:
    """``[zenoh.access_control]``: Zenoh access control with ``default_permission = "deny"``:
    a message passes only if a grant allows it to a subject that matches.

    Parameters
    ----------
    grants : tuple of AclGrant
        At least one.
    enabled : bool
        False keeps the grants (still checked) but enforces nothing; default True.
    """

    grants: tuple[AclGrant, ...] = ()
    enabled: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ConfigError("zenoh.access_control.enabled", "must be true or false")
        if not self.grants or not all(isinstance(g, AclGrant) for g in self.grants):
            raise ConfigError(
                "zenoh.access_control.grants", "needs at least one [[zenoh.access_control.grants]]"
            )
        ids = [g.id for g in self.grants]
        if len(set(ids)) != len(ids):
            raise ConfigError("zenoh.access_control.grants", f"ids must be unique: {ids!r}")

    def to_zenoh(self, keys: Keys) -> dict[str, Any]:
        """Zenoh's ``access_control`` object for the cell of ``keys``."""
        rules: list[dict[str, Any]] = []
        subjects: list[dict[str, Any]] = []
        policies: list[dict[str, Any]] = []
        for grant in self.grants:
            by_key: dict[tuple[Flow, str], list[str]] = {}
            for message, flow, key in grant.permissions():
                by_key.setdefault((flow, key), []).append(message)
            ids = []
            for (flow, key), messages in sorted(by_key.items()):
                ids.append(f"{grant.id} {flow} {key}")
                rules.append(
                    {
                        "id": ids[-1],
                        "permission": "allow",
                        "flows": [flow],
                        "messages": messages,
                        "key_exprs": [f"{keys.base}/{key}"],
                    }
                )
            subject: dict[str, Any] = {"id": grant.id}
            for name in ("usernames", "cert_common_names", "interfaces"):
                if getattr(grant, name):
                    subject[name] = list(getattr(grant, name))
            subjects.append(subject)
            policies.append({"id": grant.id, "rules": ids, "subjects": [grant.id]})
        return {
            "enabled": self.enabled,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        }

    def to_dict(self) -> dict[str, Any]:
        """Plain dict."""
        return {"enabled": self.enabled, "grants": [g.to_dict() for g in self.grants]}


def _table(where: str, value: object, cls: type[Any]) -> dict[str, Any]:
    """A TOML table whose keys are all fields of ``cls``."""
    if not isinstance(value, dict):
        raise ConfigError(where, "must be a table")
    unknown = set(value) - {f.name for f in fields(cls)}
    if unknown:
        raise ConfigError(where, f"unknown keys {sorted(unknown)}")
    return dict(value)


def _path(where: str, value: object, base: Path) -> Path:
    """A path string of the TOML, relative ones taken from the file's folder."""
    if not isinstance(value, str) or not value:
        raise ConfigError(where, f"must be a non-empty path string, got {value!r}")
    p = Path(value).expanduser()
    return p if p.is_absolute() else base / p


def _list(where: str, value: object) -> tuple[Any, ...]:
    """A TOML array as a tuple."""
    if not isinstance(value, list):
        raise ConfigError(where, f"must be a list, got {value!r}")
    return tuple(value)


def tls_from_toml(value: object, base: Path) -> TlsSettings:
    """``[zenoh.tls]`` as read by tomllib; relative paths are taken from ``base``."""
    t = _table("zenoh.tls", value, TlsSettings)
    for name in list(t):
        if name not in ("enable_mtls", "verify_name_on_connect"):
            t[name] = _path(f"zenoh.tls.{name}", t[name], base)
    return TlsSettings(**t)


def auth_from_toml(value: object, base: Path) -> AuthSettings:
    """``[zenoh.auth]`` as read by tomllib; relative paths are taken from ``base``."""
    t = _table("zenoh.auth", value, AuthSettings)
    for name in ("password_file", "dictionary_file"):
        if name in t:
            t[name] = _path(f"zenoh.auth.{name}", t[name], base)
    return AuthSettings(**t)


def access_control_from_toml(value: object) -> AccessControl:
    """``[zenoh.access_control]`` as read by tomllib."""
    t = _table("zenoh.access_control", value, AccessControl)
    grants = []
    for i, g in enumerate(_list("zenoh.access_control.grants", t.get("grants", []))):
        where = f"zenoh.access_control.grants[{i}]"
        g = _table(where, g, AclGrant)
        if "id" not in g or "allow" not in g:
            raise ConfigError(where, "needs an id and an allow list")
        for name in ("allow", "usernames", "cert_common_names", "interfaces", "cameras"):
            if name in g:
                g[name] = _list(f"{where}.{name}", g[name])
        grants.append(AclGrant(**g))
    t["grants"] = tuple(grants)
    return AccessControl(**t)


def check_security(
    *,
    mode: str,
    listen: tuple[str, ...],
    connect: tuple[str, ...],
    tls: TlsSettings | None,
    auth: AuthSettings | None,
    access_control: AccessControl | None,
) -> None:
    """The checks across ``[zenoh]``, ``[zenoh.tls]``, ``[zenoh.auth]`` and
    ``[zenoh.access_control]``; ConfigError naming the field at fault."""
    for name, endpoints in (("listen", listen), ("connect", connect)):
        for e in endpoints:
            if e.startswith("tls/") and tls is None:
                raise ConfigError(f"zenoh.{name}", f"{e} needs a [zenoh.tls] table")
            if tls is not None and not e.startswith("tls/"):
                raise ConfigError(
                    f"zenoh.{name}",
                    f"{e} is not encrypted while [zenoh.tls] is set: use tls/ endpoints only",
                )
    if tls is not None:
        if listen and tls.listen_certificate is None:
            raise ConfigError("zenoh.tls.listen_certificate", "needed to listen on tls/")
        if connect and tls.root_ca_certificate is None:
            raise ConfigError(
                "zenoh.tls.root_ca_certificate", "needed to check the certificate of tls/ connect"
            )
        if tls.enable_mtls and listen and tls.root_ca_certificate is None:
            raise ConfigError("zenoh.tls.root_ca_certificate", "enable_mtls checks clients by it")
        if tls.enable_mtls and connect and tls.connect_certificate is None:
            raise ConfigError("zenoh.tls.connect_certificate", "enable_mtls presents it")
        if not listen and not connect:
            raise ConfigError("zenoh.tls", "no endpoint uses it")
    if auth is not None and auth.dictionary_file is not None and not listen:
        raise ConfigError("zenoh.auth.dictionary_file", "only checks sessions on listen endpoints")
    if auth is not None and auth.user is not None and not connect:
        raise ConfigError("zenoh.auth.user", "only presented when connecting; nothing to connect")
    if access_control is None:
        return
    if mode != "peer" or not listen:
        raise ConfigError(
            "zenoh.access_control",
            "only a peer that clients connect to (listen endpoints) enforces it; behind a "
            "router, configure the router's access_control (docs/security.md)",
        )
    users = set() if auth is None else auth.users()
    for grant in access_control.grants:
        where = f"zenoh.access_control.grants[{grant.id}]"
        missing = [u for u in grant.usernames if u not in users]
        if missing:
            raise ConfigError(
                f"{where}.usernames", f"{missing!r} not in zenoh.auth.dictionary_file"
            )
        if grant.cert_common_names and (tls is None or not tls.enable_mtls):
            raise ConfigError(
                f"{where}.cert_common_names", "clients only show certificates with enable_mtls"
            )
