"""TLS, user/password authentication and access control, enforced by Zenoh itself: real
service (and router) processes on loopback, real sessions, certificates made at test time.

The certificates come from the ``openssl`` command (as in docker/README.md), so the tests need
no Python dependency beyond the project's; without ``openssl`` they are skipped.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from quadgrasp_client import (
    CameraPublisher,
    FrameNotFound,
    GraspClient,
    QuadgraspError,
    ServiceUnavailable,
    UnknownCamera,
)
from quadgrasp_client.protocol import Keys, PlanRequest
from quadgrasp_client.session import (
    Credentials,
    SessionConfigError,
    TlsClientSettings,
    open_session,
)

from planner_core import plan_grasp
from planner_core.result import strip_timing
from planner_core.scenes import demo_scene
from service.config import ServiceConfig
from service.errors import ConfigError
from service.process import ServiceProcess, free_port, start_router, start_service

ROOT = Path(__file__).resolve().parents[2]
OPENSSL = shutil.which("openssl")
needs_openssl = pytest.mark.skipif(
    OPENSSL is None, reason="the openssl command makes the test certificates; not installed"
)
REFUSED_TIMEOUT_S = 1.0  # how long a refused session keeps trying before open fails


def _openssl(folder: Path, *args: str) -> None:
    assert OPENSSL is not None
    subprocess.run([OPENSSL, *args], cwd=folder, check=True, capture_output=True, timeout=30)


def _make_ca(folder: Path, name: str) -> None:
    _openssl(
        folder, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
        "-nodes", "-days", "2", "-subj", f"/CN={name}", "-keyout", f"{name}-key.pem",
        "-out", f"{name}.pem", "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
    )  # fmt: skip


def _make_leaf(folder: Path, ca: str, name: str, *, san: str) -> None:
    """A certificate with common name ``name`` signed by ``ca``."""
    _openssl(
        folder, "req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
        "-nodes", "-subj", f"/CN={name}", "-keyout", f"{name}-key.pem", "-out", f"{name}.csr",
    )  # fmt: skip
    (folder / f"{name}.ext").write_text(
        "basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
        f"extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName={san}\n"
    )
    _openssl(
        folder, "x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey",
        f"{ca}-key.pem", "-CAcreateserial", "-days", "2", "-out", f"{name}.pem",
        "-extfile", f"{name}.ext",
    )  # fmt: skip


PASSWORDS = {
    "cam0": "cam0-pw",
    "ctl0": "ctl0-pw",
    "svc-a": "svc-a-pw",
    "svc-b": "svc-b-pw",
    "rep0": "rep0-pw",
}


@dataclass(frozen=True)
class Pki:
    """A CA, certificates, a user dictionary and password files in one folder."""

    folder: Path

    def path(self, name: str) -> Path:
        return self.folder / name

    def tls(self, client_cert: str | None = None, *, ca: str = "ca") -> TlsClientSettings:
        """Client TLS settings trusting ``ca``, with ``client_cert``'s certificate (mTLS)."""
        if client_cert is None:
            return TlsClientSettings(self.path(f"{ca}.pem"))
        return TlsClientSettings(
            self.path(f"{ca}.pem"),
            self.path(f"{client_cert}.pem"),
            self.path(f"{client_cert}-key.pem"),
        )


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    """ca signs the service/router certificate and the cam0/ctl0 client certificates;
    rogue is another CA, signing a ctl0 certificate of its own."""
    if OPENSSL is None:
        pytest.skip("the openssl command makes the test certificates; not installed")
    folder = tmp_path_factory.mktemp("pki")
    _make_ca(folder, "ca")
    _make_ca(folder, "rogue")
    _make_leaf(folder, "ca", "server", san="IP:127.0.0.1,DNS:localhost")
    for name in ("cam0", "ctl0"):
        _make_leaf(folder, "ca", name, san=f"DNS:{name}")
    rogue = folder / "rogue-ctl0"
    rogue.mkdir()
    for name in ("rogue.pem", "rogue-key.pem"):
        shutil.copy(folder / name, rogue / name)
    _make_leaf(rogue, "rogue", "ctl0", san="DNS:ctl0")
    (folder / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in PASSWORDS.items()))
    for user, password in PASSWORDS.items():
        (folder / f"{user}.password").write_text(password + "\n")
    return Pki(folder)


def _creds(user: str, password: str | None = None) -> Credentials:
    return Credentials(user, PASSWORDS[user] if password is None else password)


CELL_GRANTS = """
[zenoh.access_control]
[[zenoh.access_control.grants]]
id = "cameras"
usernames = ["cam0"]
allow = ["publish_frames"]
cameras = ["cam0"]

[[zenoh.access_control.grants]]
id = "controllers"
usernames = ["ctl0"]
allow = ["plan", "health", "results"]
"""


def _secure_toml(pki: Pki, folder: Path) -> Path:
    """TLS (server certificate only), users from the dictionary, the cell's grants."""
    toml = folder / "secure.toml"
    toml.write_text(
        f"""
[zenoh]
mode = "peer"
listen = ["tls/127.0.0.1:7447"]   # replaced by start_service's --listen

[zenoh.tls]
root_ca_certificate = "{pki.path("ca.pem")}"
listen_certificate = "{pki.path("server.pem")}"
listen_private_key = "{pki.path("server-key.pem")}"

[zenoh.auth]
dictionary_file = "{pki.path("users.txt")}"
{CELL_GRANTS}"""
    )
    return toml


@pytest.fixture(scope="module")
def secure_service(pki: Pki, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServiceProcess]:
    """One service with TLS + user/password + access control, for the tests that only read
    or that count relative to what they did."""
    folder = tmp_path_factory.mktemp("secure")
    svc = start_service(
        "--config",
        str(_secure_toml(pki, folder)),
        listen=f"tls/127.0.0.1:{free_port()}",
        tls=pki.tls(),
        credentials=_creds("ctl0"),
        log_path=folder / "svc.log",
    )
    yield svc
    assert svc.stop() == 0, svc.log()


def _image() -> np.ndarray:
    return np.ascontiguousarray(demo_scene("ellipse").image)  # type: ignore[arg-type]


def _wait_frame(client: GraspClient, camera: str, frame_id: int, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            client.plan(camera, frame_id=frame_id)
            return
        except (UnknownCamera, FrameNotFound):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.02)


@needs_openssl
def test_right_credentials_over_tls_get_a_plan(secure_service: ServiceProcess, pki: Pki) -> None:
    """(a) The camera's frame and the controller's plan query both pass over TLS; a monitor
    with the results grant sees the reply on the result key."""
    ep = secure_service.endpoint
    assert ep.startswith("tls/")
    img = _image()
    results: list[bytes] = []
    monitor = open_session(connect=[ep], tls=pki.tls(), credentials=_creds("ctl0"))
    with (
        GraspClient(connect=[ep], tls=pki.tls(), credentials=_creds("ctl0")) as client,
        CameraPublisher("cam0", connect=[ep], tls=pki.tls(), credentials=_creds("cam0")) as cam,
    ):
        subscriber = monitor.declare_subscriber(
            Keys("cell0").result, lambda s: results.append(s.payload.to_bytes())
        )
        assert client.wait_for_service() == "svc-test"
        cam.publish(img, frame_id=101)
        _wait_frame(client, "cam0", 101)
        reply = client.plan("cam0", frame_id=101)
        health = client.health()
        deadline = time.monotonic() + 5
        while not any(json.loads(r).get("request_id") == reply.request_id for r in results):
            assert time.monotonic() < deadline, "no result sample"
            time.sleep(0.02)
        subscriber.undeclare()
    monitor.close()
    assert reply.status == "ok"
    assert reply.frame_id == 101
    assert strip_timing(reply.raw["parts"]) == strip_timing(plan_grasp(img).to_dict()["parts"])
    # The health reply shows the security settings in force, never a password.
    zenoh_cfg = health["config"]["zenoh"]
    assert zenoh_cfg["listen"] == [ep]
    assert zenoh_cfg["access_control"]["enabled"] is True
    assert not any(p in json.dumps(health) for p in PASSWORDS.values())


REFUSED = {
    "wrong password": lambda pki: {"tls": pki.tls(), "credentials": _creds("ctl0", "guess")},
    "unknown user": lambda pki: {"tls": pki.tls(), "credentials": Credentials("eve", "x")},
    "no credentials": lambda pki: {"tls": pki.tls(), "credentials": None},
    "untrusted server CA": lambda pki: {"tls": pki.tls(ca="rogue"), "credentials": _creds("ctl0")},
    "plain tcp": lambda pki: {"tls": None, "credentials": _creds("ctl0")},
}


@needs_openssl
@pytest.mark.parametrize("case", sorted(REFUSED))
def test_wrong_or_missing_credentials_are_refused(
    case: str, secure_service: ServiceProcess, pki: Pki
) -> None:
    """(b) Zenoh refuses the session during its handshake: opening it fails once the connect
    timeout is over, as for an unreachable service; no session, so no data."""
    ep = secure_service.endpoint
    kwargs = REFUSED[case](pki)
    if kwargs["tls"] is None:
        ep = "tcp/" + ep.removeprefix("tls/")  # the same port, without TLS
    start = time.monotonic()
    with pytest.raises(QuadgraspError, match="cannot open a zenoh session") as info:
        open_session(connect=[ep], connect_timeout_s=REFUSED_TIMEOUT_S, **kwargs)
    assert not isinstance(info.value, SessionConfigError)
    assert time.monotonic() - start >= REFUSED_TIMEOUT_S * 0.9
    # Told apart from an endpoint nobody listens on.
    assert "refused in Zenoh's handshake" in str(info.value)
    # The clients above were refused, not the service down: the right one still gets in.
    with GraspClient(
        connect=[secure_service.endpoint], tls=pki.tls(), credentials=_creds("ctl0")
    ) as client:
        assert client.wait_for_service() == "svc-test"


@needs_openssl
def test_acl_drops_frames_from_subjects_not_allowed_to_publish(
    secure_service: ServiceProcess, pki: Pki
) -> None:
    """(c) ctl0 may plan but not publish; cam0 may publish, but only as camera cam0. Their
    other frames never reach the service: not stored, not even counted as bad."""
    ep = secure_service.endpoint
    img = _image()
    with (
        GraspClient(connect=[ep], tls=pki.tls(), credentials=_creds("ctl0")) as client,
        CameraPublisher("cam0", connect=[ep], tls=pki.tls(), credentials=_creds("ctl0")) as rogue,
        CameraPublisher("cam0", connect=[ep], tls=pki.tls(), credentials=_creds("cam0")) as cam,
        CameraPublisher("cam1", connect=[ep], tls=pki.tls(), credentials=_creds("cam0")) as cam1,
    ):
        before = client.health()
        rogue.publish(img, frame_id=207)  # a controller posing as cam0
        cam1.publish(img, frame_id=208)  # cam0's user posing as cam1
        cam.publish(img, frame_id=203)  # allowed
        _wait_frame(client, "cam0", 203)
        time.sleep(0.3)  # the refused frames were sent first: they had every chance
        with pytest.raises(FrameNotFound, match="no frame 207"):
            client.plan("cam0", frame_id=207)
        with pytest.raises(UnknownCamera):
            client.plan("cam1")
        after = client.health()
    assert after["frames_received"] - before["frames_received"] == 1
    assert after["bad_frames"] == before["bad_frames"]


@needs_openssl
def test_a_camera_cannot_query_or_see_the_service(secure_service: ServiceProcess, pki: Pki) -> None:
    """cam0 has no plan/health/results grant: the liveliness token never reaches it, a query
    addressed to the service directly gets no reply at all, and its subscription to the
    results gets nothing while a controller's plan is put there."""
    ep = secure_service.endpoint
    with (
        GraspClient(connect=[ep], tls=pki.tls(), credentials=_creds("cam0"), timeout_s=1) as cam,
        pytest.raises(ServiceUnavailable),
    ):
        cam.wait_for_service(timeout_s=1.0)
    keys = Keys("cell0")
    seen: list[bytes] = []
    session = open_session(connect=[ep], tls=pki.tls(), credentials=_creds("cam0"))
    try:
        subscriber = session.declare_subscriber(
            keys.result, lambda s: seen.append(s.payload.to_bytes())
        )
        req = PlanRequest(camera="cam0", request_id="cam-asks")
        replies = list(session.get(keys.plan("svc-test"), payload=req.to_json(), timeout=1.0))
        health = list(session.get(keys.health("svc-test"), timeout=1.0))
        with GraspClient(connect=[ep], tls=pki.tls(), credentials=_creds("ctl0")) as client:
            client.wait_for_service()
            planned = client.plan("any", image=_image())
        time.sleep(0.3)
        subscriber.undeclare()
    finally:
        session.close()
    assert replies == []
    assert health == []
    assert planned.status == "ok"
    assert seen == []


MTLS_TOML = """
[zenoh]
mode = "peer"
listen = ["tls/127.0.0.1:7447"]

[zenoh.tls]
root_ca_certificate = "ca.pem"           # relative: from this file's folder
listen_certificate = "server.pem"
listen_private_key = "server-key.pem"
enable_mtls = true

[zenoh.access_control]
[[zenoh.access_control.grants]]
id = "cameras"
cert_common_names = ["cam0"]
allow = ["publish_frames"]

[[zenoh.access_control.grants]]
id = "controllers"
cert_common_names = ["ctl0"]
allow = ["plan", "health"]
"""


@needs_openssl
def test_mutual_tls_identifies_clients_by_certificate(pki: Pki, tmp_path: Path) -> None:
    """enable_mtls: a client needs a certificate from the CA, and the grants go by its
    common name. No certificate, or one from another CA, is refused at the handshake."""
    toml = pki.folder / "mtls.toml"
    toml.write_text(MTLS_TOML)
    ep = f"tls/127.0.0.1:{free_port()}"
    svc = start_service(
        "--config", str(toml), listen=ep, tls=pki.tls("ctl0"), log_path=tmp_path / "svc.log"
    )
    try:
        img = _image()
        with (
            GraspClient(connect=[ep], tls=pki.tls("ctl0")) as client,
            CameraPublisher("cam0", connect=[ep], tls=pki.tls("cam0")) as cam,
            CameraPublisher("cam0", connect=[ep], tls=pki.tls("ctl0")) as rogue,
        ):
            rogue.publish(img, frame_id=307)
            cam.publish(img, frame_id=303)
            _wait_frame(client, "cam0", 303)
            assert client.plan("cam0", frame_id=303).status == "ok"
            time.sleep(0.3)
            with pytest.raises(FrameNotFound, match="no frame 307"):
                client.plan("cam0", frame_id=307)
        for tls in (pki.tls(), TlsClientSettings(*_rogue_ctl0(pki))):
            with pytest.raises(QuadgraspError, match="cannot open a zenoh session"):
                open_session(connect=[ep], connect_timeout_s=REFUSED_TIMEOUT_S, tls=tls)
    finally:
        assert svc.stop() == 0, svc.log()


def _rogue_ctl0(pki: Pki) -> tuple[Path, Path, Path]:
    """Trusts the right CA, but presents a ctl0 certificate signed by the rogue one."""
    rogue = pki.path("rogue-ctl0")
    return pki.path("ca.pem"), rogue / "ctl0.pem", rogue / "ctl0-key.pem"


@needs_openssl
def test_docker_secure_router_config_behind_two_replicas(pki: Pki, tmp_path: Path) -> None:
    """docker/secure/zenohd.json5 as it is (only its listen endpoint and file paths moved to
    this test's): two replicas log in as svc-a and svc-b and serve; cam0 publishes; ctl0
    plans on both replicas; a controller cannot publish through the router either."""
    router = start_router(
        f"tls/127.0.0.1:{free_port()}",
        config_file=ROOT / "docker" / "secure" / "zenohd.json5",
        overrides={
            "transport/link/tls/listen_certificate": str(pki.path("server.pem")),
            "transport/link/tls/listen_private_key": str(pki.path("server-key.pem")),
            "transport/auth/usrpwd/dictionary_file": str(pki.path("users.txt")),
        },
    )
    replicas: list[ServiceProcess] = []
    try:
        for sid in ("svc-a", "svc-b"):
            toml = tmp_path / f"{sid}.toml"
            toml.write_text(
                f'[zenoh]\nmode = "client"\nconnect = ["{router.endpoint}"]\nlisten = []\n'
                f'[zenoh.tls]\nroot_ca_certificate = "{pki.path("ca.pem")}"\n'
                f'[zenoh.auth]\nuser = "{sid}"\npassword_file = "{pki.path(sid + ".password")}"\n'
            )
            replicas.append(
                start_service(
                    "--config",
                    str(toml),
                    service_id=sid,
                    router=router.endpoint,
                    tls=pki.tls(),
                    credentials=_creds("ctl0"),
                    log_path=tmp_path / f"{sid}.log",
                )
            )
        img = _image()
        ep = router.endpoint
        with (
            GraspClient(connect=[ep], tls=pki.tls(), credentials=_creds("ctl0")) as client,
            CameraPublisher("cam0", connect=[ep], tls=pki.tls(), credentials=_creds("cam0")) as cam,
            CameraPublisher(
                "cam0", connect=[ep], tls=pki.tls(), credentials=_creds("ctl0")
            ) as rogue,
        ):
            deadline = time.monotonic() + 5
            while client.services() != ["svc-a", "svc-b"]:
                assert time.monotonic() < deadline, client.services()
                time.sleep(0.02)
            rogue.publish(img, frame_id=407)
            cam.publish(img, frame_id=403)
            for sid in ("svc-a", "svc-b"):
                deadline = time.monotonic() + 5
                while True:
                    try:
                        reply = client.plan("cam0", frame_id=403, service_id=sid)
                        break
                    except (UnknownCamera, FrameNotFound):
                        assert time.monotonic() < deadline
                        time.sleep(0.02)
                assert (reply.service_id, reply.status) == (sid, "ok")
            time.sleep(0.3)
            for sid in ("svc-a", "svc-b"):
                with pytest.raises(FrameNotFound, match="no frame 407"):
                    client.plan("cam0", frame_id=407, service_id=sid)
                assert client.health(sid)["frames_received"] == 1
        with pytest.raises(QuadgraspError, match="cannot open a zenoh session"):
            open_session(
                connect=[ep],
                connect_timeout_s=REFUSED_TIMEOUT_S,
                tls=pki.tls(),
                credentials=_creds("ctl0", "guess"),
            )
    finally:
        codes = [svc.stop() for svc in replicas]
        router.stop()
    assert codes == [0, 0], [svc.log() for svc in replicas]


# -- configuration checks: no network ------------------------------------------------------


def _load(tmp_path: Path, text: str) -> ServiceConfig:
    path = tmp_path / "c.toml"
    path.write_text(text)
    return ServiceConfig.load(path)


@needs_openssl
def test_relative_paths_are_taken_from_the_config_files_folder(pki: Pki) -> None:
    toml = pki.folder / "mtls.toml"
    toml.write_text(MTLS_TOML)
    config = ServiceConfig.load(toml)
    assert config.zenoh.tls is not None
    assert config.zenoh.tls.root_ca_certificate == pki.path("ca.pem")
    acl = config.zenoh.zenoh_config(Keys("cell0")).get_json("access_control")
    assert json.loads(acl)["default_permission"] == "deny"


@needs_openssl
@pytest.mark.parametrize(
    ("text", "field", "problem"),
    [
        ('[zenoh.tls]\nlisten_certificate = "nope.pem"\n', "zenoh.tls.listen_certificate",
         "cannot read"),
        ('[zenoh.tls]\nlisten_certificate = "users.txt"\nlisten_private_key = "server-key.pem"\n',
         "zenoh.tls.listen_certificate", "not a PEM file"),
        ('[zenoh.tls]\nlisten_certificate = "server.pem"\n', "zenoh.tls.listen_certificate",
         "go together"),
        ('[zenoh.tls]\nlisten_certificate = "server.pem"\nlisten_private_key = "server-key.pem"\n',
         "zenoh.listen", "is not encrypted"),
        ('[zenoh]\nlisten = ["tls/127.0.0.1:1"]\n', "zenoh.listen", "needs a [zenoh.tls]"),
        ('[zenoh]\nlisten = ["tls/127.0.0.1:1"]\n[zenoh.tls]\nroot_ca_certificate = "ca.pem"\n',
         "zenoh.tls.listen_certificate", "needed to listen"),
        ('[zenoh]\nmode = "client"\nconnect = ["tls/r:1"]\nlisten = []\n[zenoh.tls]\n'
         'verify_name_on_connect = false\n', "zenoh.tls.root_ca_certificate", "needed to check"),
        ('[zenoh.tls]\ncolour = 1\n', "zenoh.tls", "unknown keys"),
        ('[zenoh.auth]\nuser = "svc"\n', "zenoh.auth.user", "go together"),
        ('[zenoh.auth]\ndictionary_file = "server.pem"\n', "zenoh.auth.dictionary_file",
         "expected user:password"),
        ('[zenoh]\nmode = "client"\nconnect = ["tcp/r:1"]\nlisten = []\n'
         '[zenoh.auth]\nuser = "bad:name"\npassword_file = "ctl0.password"\n', "zenoh.auth",
         "must not contain ':'"),
        ('[zenoh.auth]\ndictionary_file = "users.txt"\n' + CELL_GRANTS.replace("cam0", "cam9"),
         "grants[cameras].usernames", "not in zenoh.auth.dictionary_file"),
        ("[zenoh.access_control]\n", "zenoh.access_control.grants", "at least one"),
        ('[zenoh.access_control]\n[[zenoh.access_control.grants]]\nid = "x"\n'
         'usernames = ["a"]\nallow = ["publish"]\n', "grants[x].allow", "must list some of"),
        ('[zenoh.access_control]\n[[zenoh.access_control.grants]]\nid = "x"\n'
         'allow = ["plan"]\n', "grants[x]", "name its subjects"),
        ('[zenoh.access_control]\n[[zenoh.access_control.grants]]\nid = "x"\n'
         'interfaces = ["lo"]\nallow = ["plan"]\ncameras = ["c"]\n', "grants[x].cameras",
         "only restricts publish_frames"),
        ('[zenoh.access_control]\n[[zenoh.access_control.grants]]\nid = "x"\n'
         'cert_common_names = ["c"]\nallow = ["plan"]\n', "grants[x].cert_common_names",
         "enable_mtls"),
        ('[zenoh]\nmode = "client"\nconnect = ["tcp/r:1"]\nlisten = []\n[zenoh.access_control]\n'
         '[[zenoh.access_control.grants]]\nid = "x"\ninterfaces = ["lo"]\nallow = ["plan"]\n',
         "zenoh.access_control", "configure the router's access_control"),
    ],
)  # fmt: skip
def test_invalid_security_settings_name_the_field(
    pki: Pki, text: str, field: str, problem: str
) -> None:
    path = pki.folder / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="invalid service config") as info:
        ServiceConfig.load(path)
    assert field in info.value.where, info.value
    assert problem in info.value.problem, info.value


@needs_openssl
def test_check_config_checks_the_files_and_never_prints_a_password(pki: Pki) -> None:
    good = pki.folder / "client.toml"
    good.write_text(
        '[zenoh]\nmode = "client"\nconnect = ["tls/router:7447"]\nlisten = []\n'
        '[zenoh.tls]\nroot_ca_certificate = "ca.pem"\n'
        '[zenoh.auth]\nuser = "svc-a"\npassword_file = "svc-a.password"\n'
    )
    out = subprocess.run(
        [sys.executable, "-m", "service", "--config", str(good), "--check-config"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    printed = json.loads(out.stdout)["zenoh"]
    assert printed["auth"] == {
        "user": "svc-a",
        "password_file": str(pki.path("svc-a.password")),
        "dictionary_file": None,
    }
    assert PASSWORDS["svc-a"] not in out.stdout
    (pki.folder / "empty.password").write_text("\n")
    bad = pki.folder / "bad-client.toml"
    bad.write_text(good.read_text().replace("svc-a.password", "empty.password"))
    out = subprocess.run(
        [sys.executable, "-m", "service", "--config", str(bad), "--check-config"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert out.returncode == 2
    assert "zenoh.auth" in out.stderr
    assert "non-empty" in out.stderr


SECURITY_DOC = ROOT / "docs" / "security.md"
DOC_CONFIGS = re.findall(
    r"<!-- check-config -->\n```toml\n(.*?)```", SECURITY_DOC.read_text(), flags=re.DOTALL
)


def test_the_security_doc_has_config_examples() -> None:
    assert len(DOC_CONFIGS) >= 3


@needs_openssl
@pytest.mark.parametrize("index", range(len(DOC_CONFIGS)))
def test_security_doc_examples_pass_check_config(index: int, pki: Pki, tmp_path: Path) -> None:
    """Each complete TOML of docs/security.md, beside a certs/ folder holding the files it
    names, passes ``grasp-service --check-config``."""
    certs = tmp_path / "certs"
    certs.mkdir()
    for name, source in (
        ("ca.pem", "ca.pem"),
        ("service.pem", "server.pem"),
        ("service-key.pem", "server-key.pem"),
        ("password", "svc-a.password"),
    ):
        shutil.copy(pki.path(source), certs / name)
    (certs / "users.txt").write_text("cam0:a\ncam1:b\nctl0:c\n")
    toml = tmp_path / "example.toml"
    toml.write_text(DOC_CONFIGS[index])
    out = subprocess.run(
        [sys.executable, "-m", "service", "--config", str(toml), "--check-config"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["zenoh"]["tls"]["root_ca_certificate"] == str(certs / "ca.pem")


@needs_openssl
def test_client_settings_are_checked_before_connecting(pki: Pki, tmp_path: Path) -> None:
    with pytest.raises(SessionConfigError, match="root_ca_certificate"):
        TlsClientSettings(tmp_path / "missing.pem")
    with pytest.raises(SessionConfigError, match="both"):
        TlsClientSettings(pki.path("ca.pem"), pki.path("ctl0.pem"))
    with pytest.raises(SessionConfigError, match="tls/HOST:PORT"):
        open_session(connect=["tcp/127.0.0.1:1"], tls=pki.tls())
    with pytest.raises(SessionConfigError, match="whitespace"):
        Credentials("ctl0", " pw")
    assert "ctl0-pw" not in repr(_creds("ctl0"))
    assert Credentials.from_file("ctl0", pki.path("ctl0.password")) == _creds("ctl0")


@needs_openssl
def test_grasp_client_cli_passes_tls_and_credentials(
    secure_service: ServiceProcess, pki: Pki
) -> None:
    base = [
        sys.executable, "-m", "quadgrasp_client.cli", "health", "--connect",
        secure_service.endpoint, "--tls-root-ca", str(pki.path("ca.pem")), "--timeout", "2",
    ]  # fmt: skip
    results: dict[str, subprocess.CompletedProcess[str]] = {}

    def run(name: str, *extra: str) -> None:
        results[name] = subprocess.run(
            [*base, *extra], capture_output=True, text=True, timeout=60, check=False
        )

    good = ("--user", "ctl0", "--password-file", str(pki.path("ctl0.password")))
    bad = ("--user", "ctl0", "--password-file", str(pki.path("cam0.password")))
    threads = [
        threading.Thread(target=run, args=("good", *good)),
        threading.Thread(target=run, args=("bad", *bad)),
        threading.Thread(target=run, args=("half", "--user", "ctl0")),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert results["good"].returncode == 0, results["good"].stderr
    assert json.loads(results["good"].stdout)["service_id"] == "svc-test"
    assert results["bad"].returncode == 2
    assert "cannot open a zenoh session" in results["bad"].stderr
    assert results["half"].returncode == 2
    assert "--password-file" in results["half"].stderr


@needs_openssl
def test_grasp_replay_republishes_to_a_secured_cell(pki: Pki, tmp_path: Path) -> None:
    """grasp-replay --republish over TLS as an identity allowed to publish frames and plan;
    without credentials the session is refused: a clear message, exit 2, nothing sent."""
    toml = tmp_path / "replay.toml"
    toml.write_text(
        _secure_toml(pki, tmp_path).read_text()
        + """
[[zenoh.access_control.grants]]
id = "replay"
usernames = ["rep0"]
allow = ["publish_frames", "plan", "health"]
"""
    )
    svc = start_service(
        "--config",
        str(toml),
        listen=f"tls/127.0.0.1:{free_port()}",
        tls=pki.tls(),
        credentials=_creds("ctl0"),
        log_path=tmp_path / "svc.log",
    )
    recordings = ROOT / "recordings"
    session = tmp_path / "shapes.mcap"
    shutil.copy(recordings / "shapes.mcap", session)
    base = [
        sys.executable, "-m", "service.replay", str(session), "--republish", "--connect",
        svc.endpoint, "--tls-root-ca", str(pki.path("ca.pem")), "--speed", "50",
        "--timeout", "3",
    ]  # fmt: skip
    try:
        good = subprocess.run(
            [*base, "--user", "rep0", "--password-file", str(pki.path("rep0.password"))],
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        refused = subprocess.run(base, capture_output=True, text=True, timeout=120, check=False)
        with GraspClient(
            connect=[svc.endpoint], tls=pki.tls(), credentials=_creds("ctl0"), timeout_s=10
        ) as client:
            served = client.health()["plans_served"]
    finally:
        assert svc.stop() == 0, svc.log()
    golden = json.loads((recordings / "shapes.summary.json").read_text())
    assert good.returncode == 0, good.stdout + good.stderr
    assert (
        f"{golden['planned']} queries answered (0 with the error recorded for them)" in good.stdout
    )
    assert refused.returncode == 2, refused.stdout + refused.stderr
    assert "cannot open a zenoh session" in refused.stderr
    assert served == golden["planned"]
