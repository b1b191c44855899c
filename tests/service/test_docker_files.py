"""docker/: the compose files, the service TOMLs, the zenohd configs and the Dockerfile are
wired together.

Static checks only; nothing here needs a Docker engine. The secured cell (docker/secure/) is
checked with the files its make-certs.sh makes (which needs the openssl command): every
service TOML must pass the service's own config check, and that check reads the certificate
and password files, so the test runs the script and lays its output out where the compose
file mounts it, under a temporary folder (relative paths in a TOML are taken from its own
folder, so nothing is rewritten).
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
from functools import cache
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh
from quadgrasp_client.cli import build_parser
from quadgrasp_client.protocol import Keys
from quadgrasp_client.session import Credentials, TlsClientSettings

from service.config import ServiceConfig
from service.security import AccessControl, AclGrant, read_dictionary

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
SECURE = DOCKER / "secure"
REPLICAS = {"grasp-service": "svc-a", "grasp-service-b": "svc-b"}
SERVICE_TOMLS = {"grasp-service": "service.toml", "grasp-service-b": "service-b.toml"}
SECURE_REPLICAS = {"grasp-service-a": "svc-a", "grasp-service-b": "svc-b"}
# The grants whose expansion docker/secure/zenohd.json5's access_control is (docker/README.md).
SECURE_GRANTS = AccessControl(
    grants=(
        AclGrant("services", ("serve", "health"), usernames=("svc-a", "svc-b")),
        AclGrant("cameras", ("publish_frames",), usernames=("cam0",), cameras=("cam0",)),
        AclGrant("controllers", ("plan", "health", "results"), usernames=("ctl0",)),
    )
)
CONTAINER_CONFIG = "/etc/quadgrasp/service.toml"
CAMERA_COMMAND = [
    "publish", "/data/demo", "--camera", "cam0", "--fps", "10",
    "--connect", "tcp/zenohd:7447", "--cell", "cell0", "--loop",
]  # fmt: skip
SERVICE_TOML_KEYS: dict[str, dict[str, type]] = {
    "zenoh": {"mode": str, "connect": list, "listen": list},
    "service": {
        "cell": str,
        "prefix": str,
        "service_id": str,
        "workers": int,
        "queue_depth": int,
        "frames_per_camera": int,
    },
}


@cache
def compose(folder: Path = DOCKER) -> dict[str, Any]:
    """``folder``/compose.yaml, parsed (anchors resolved)."""
    loaded: dict[str, Any] = yaml.safe_load((folder / "compose.yaml").read_text("utf-8"))
    return loaded


def service(name: str, folder: Path = DOCKER) -> dict[str, Any]:
    """One service of a compose file."""
    services: dict[str, Any] = compose(folder)["services"]
    return dict(services[name])


def mounts(svc: dict[str, Any], folder: Path = DOCKER) -> dict[str, Path]:
    """Container path -> host path (resolved against ``folder``) of a service's bind mounts."""
    out: dict[str, Path] = {}
    for volume in svc.get("volumes", []):
        source, target, *_ = volume.split(":")
        out[target] = (folder / source).resolve()
    return out


@cache
def service_toml(name: str = "service.toml") -> dict[str, Any]:
    """docker/service.toml (or another TOML of docker/), parsed."""
    return tomllib.loads((DOCKER / name).read_text("utf-8"))


@cache
def dockerfile() -> list[tuple[str, str]]:
    """The Dockerfile's instructions as (KEYWORD, arguments), continuation lines joined."""
    text = (DOCKER / "Dockerfile").read_text("utf-8")
    text = re.sub(r"<<'PY'\n.*?\nPY\n", "<<'PY'\n", text, flags=re.DOTALL)  # heredoc bodies
    text = re.sub(r"\\\n", " ", text)
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            keyword, _, args = line.partition(" ")
            out.append((keyword.upper(), " ".join(args.split())))
    return out


def instructions(keyword: str) -> list[str]:
    """The arguments of every ``keyword`` instruction of the Dockerfile."""
    return [args for kw, args in dockerfile() if kw == keyword]


def test_compose_has_the_four_services() -> None:
    """zenohd, two grasp-service replicas and camera, nothing else."""
    assert set(compose()["services"]) == {"zenohd", "camera", *REPLICAS}


def test_zenohd_service() -> None:
    """The pinned router image, its config file mounted where its command reads it."""
    zenohd = service("zenohd")
    assert zenohd["image"] == "eclipse/zenoh:1.10.0"
    assert "build" not in zenohd
    command = zenohd["command"]
    assert command[0] in ("-c", "--config")
    assert mounts(zenohd)[command[1]] == DOCKER / "zenohd.json5"
    assert any(str(p).split(":")[-1].split("/")[0] == "7447" for p in zenohd["ports"])


def test_zenohd_config_is_valid_router_config() -> None:
    """zenohd.json5 is accepted by Zenoh itself: a router on tcp/0.0.0.0:7447, no multicast."""
    config = zenoh.Config.from_file(str(DOCKER / "zenohd.json5"))
    assert config.get_json("mode") == '"router"'
    assert config.get_json("listen/endpoints") == '["tcp/0.0.0.0:7447"]'
    assert config.get_json("scouting/multicast/enabled") == "false"


@pytest.mark.parametrize("name", [*REPLICAS, "camera"])
def test_project_image_is_built_from_the_dockerfile(name: str) -> None:
    """Both project services build docker/Dockerfile from the repository root."""
    build = service(name)["build"]
    context = (DOCKER / build["context"]).resolve()
    assert context == ROOT
    assert (context / build["dockerfile"]).resolve() == DOCKER / "Dockerfile"
    assert service(name)["image"] == service("grasp-service")["image"]
    assert "zenohd" in service(name)["depends_on"]


@pytest.mark.parametrize("name", REPLICAS)
def test_grasp_service_runs_with_the_mounted_config(name: str) -> None:
    """Each replica reads /etc/quadgrasp/service.toml, mounted from its own TOML, and its
    health check asks that replica (its service_id) through the router."""
    svc = service(name)
    assert svc["command"] == ["--config", CONTAINER_CONFIG]
    assert "entrypoint" not in svc  # the image's: grasp-service
    host = mounts(svc)[CONTAINER_CONFIG]
    assert host == DOCKER / SERVICE_TOMLS[name]
    assert host.is_file()
    toml = service_toml(SERVICE_TOMLS[name])
    assert toml["service"]["service_id"] == REPLICAS[name]
    assert svc["environment"]["QUADGRASP_CELL"] == toml["service"]["cell"]
    check = svc["healthcheck"]["test"]
    assert check[0] == "CMD-SHELL"
    argv = shlex.split(check[1])
    assert argv[:4] == ["grasp-client", "health", "--connect", "tcp/zenohd:7447"]
    assert argv[argv.index("--service-id") + 1] == REPLICAS[name]


def test_replicas_differ_only_in_their_service_id() -> None:
    """service-b.toml is service.toml with another service_id (same cell, same router)."""
    a, b = service_toml("service.toml"), service_toml("service-b.toml")
    assert a["zenoh"] == b["zenoh"]
    assert {**a["service"], "service_id": None} == {**b["service"], "service_id": None}
    assert a["service"]["service_id"] != b["service"]["service_id"]


def test_camera_publishes_demo_frames() -> None:
    """The camera is the same image with grasp-client as entrypoint, publishing to the cell."""
    camera = service("camera")
    assert camera["entrypoint"] == ["grasp-client"]
    assert camera["command"] == CAMERA_COMMAND
    assert camera["healthcheck"] == {"disable": True}
    cell = CAMERA_COMMAND[CAMERA_COMMAND.index("--cell") + 1]
    assert cell == service_toml()["service"]["cell"]


@pytest.mark.parametrize("name", SERVICE_TOMLS.values())
def test_service_toml_has_exactly_the_documented_keys(name: str) -> None:
    """Two sections, exactly these keys, of these types."""
    config = service_toml(name)
    assert set(config) == set(SERVICE_TOML_KEYS)
    for section, keys in SERVICE_TOML_KEYS.items():
        assert set(config[section]) == set(keys), section
        for key, kind in keys.items():
            assert isinstance(config[section][key], kind), f"{section}.{key}"


def test_service_toml_values_fit_the_compose_cell() -> None:
    """A client of the zenohd service, listening nowhere, with valid names and counts."""
    zenoh_cfg, svc = service_toml()["zenoh"], service_toml()["service"]
    assert zenoh_cfg == {"mode": "client", "connect": ["tcp/zenohd:7447"], "listen": []}
    assert svc["prefix"] == "quadgrasp"
    for key in ("cell", "service_id"):
        assert re.fullmatch(r"[A-Za-z0-9_-]{1,64}", svc[key]), key
    for key in ("workers", "queue_depth", "frames_per_camera"):
        assert svc[key] >= 1, key


@pytest.mark.parametrize("name", SERVICE_TOMLS.values())
def test_service_toml_loads_with_the_service_config(name: str) -> None:
    """The service's own loader accepts each mounted TOML as it is."""
    config = ServiceConfig.load(DOCKER / name)
    assert config.zenoh.mode == "client"
    assert config.zenoh.connect == ("tcp/zenohd:7447",)
    assert config.service_id == service_toml(name)["service"]["service_id"]


def _check_config(path: Path) -> dict[str, Any]:
    """``grasp-service --check-config PATH`` (the service's own command, as a user runs it):
    exit 0, and the configuration in force it prints."""
    done = subprocess.run(
        [sys.executable, "-m", "service", "--check-config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr
    printed: dict[str, Any] = json.loads(done.stdout)
    return printed


def test_the_config_module_s_example_passes_check_config(tmp_path: Path) -> None:
    """service/config.py documents every key with a TOML example: it must be one the
    service takes (its ``service_id = "svc-<hostname>-<pid>"`` line was refused)."""
    import service.config

    doc = service.config.__doc__ or ""
    match = re.search(r"```toml\n(.*?)```", doc, re.S)
    assert match is not None
    example = tmp_path / "example.toml"
    example.write_text(match.group(1))
    printed = _check_config(example)
    names = set(re.findall(r"^(\w+) = ", match.group(1), re.M))
    # Every [service] setting is in the example.
    assert set(printed) - {"zenoh", "cameras", "service_id"} <= names


@pytest.mark.parametrize("name", SERVICE_TOMLS)
def test_mounted_tomls_pass_check_config(name: str) -> None:
    """What each replica mounts at /etc/quadgrasp/service.toml passes --check-config."""
    printed = _check_config(mounts(service(name))[CONTAINER_CONFIG])
    assert printed["service_id"] == REPLICAS[name]
    assert printed["zenoh"] == {"mode": "client", "listen": [], "connect": ["tcp/zenohd:7447"]}


def test_readme_peer_toml_passes_check_config(tmp_path: Path) -> None:
    """docker/README.md's standalone peer.toml passes --check-config, as a peer listening on
    the port the image exposes, in the cell the image's health check asks about."""
    text = (DOCKER / "README.md").read_text("utf-8")
    (toml,) = re.findall(r"```toml\n(# peer\.toml\n.*?)```", text, flags=re.DOTALL)
    path = tmp_path / "peer.toml"
    path.write_text(toml)
    printed = _check_config(path)
    assert printed["zenoh"]["mode"] == "peer"
    assert printed["zenoh"]["listen"] == [f"tcp/0.0.0.0:{instructions('EXPOSE')[0]}"]
    env = " ".join(instructions("ENV"))
    assert f"QUADGRASP_CELL={printed['cell']}" in env
    assert f'-v "$PWD/peer.toml:{CONTAINER_CONFIG}:ro"' in text


def test_readme_calibration_snippet_appends_to_the_service_toml(tmp_path: Path) -> None:
    """docker/README.md's grasp-calibrate run in the image, on a real board photo: its stdout
    alone is the [cameras.cam0] table, and service.toml with it appended passes
    --check-config."""
    skimage_data = pytest.importorskip("skimage.data")
    board = Path(skimage_data.__file__).parent / "chessboard_GRAY.png"
    text = (DOCKER / "README.md").read_text("utf-8")
    (run,) = re.findall(r"^docker run [^\n]*grasp-calibrate[^\n]*\\\n[^\n]*$", text, re.M)
    argv = shlex.split(run.replace("\\\n", " "))
    mount = argv[argv.index("-v") + 1]
    inside = mount.split(":")[1]
    args = argv[argv.index("quadgrasp:dev") + 1 : argv.index(">")]
    assert argv[argv.index("--entrypoint") + 1] == "grasp-calibrate"
    assert service("grasp-service")["image"] == "quadgrasp:dev"
    assert args[0] == inside
    done = subprocess.run(
        [sys.executable, "-m", "service.calibrate_cli", str(board), *args[1:]],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr
    assert "reprojection error" in done.stderr
    path = tmp_path / "service.toml"
    path.write_text((DOCKER / "service.toml").read_text("utf-8") + "\n" + done.stdout)
    printed = _check_config(path)
    assert set(printed["cameras"]) == {"cam0"}
    assert printed["service_id"] == "svc-a"


def test_dockerfile() -> None:
    """Slim Python 3.11, client then project installed, non-root, port, probe, entrypoint."""
    assert instructions("FROM") == ["python:3.11-slim"]
    runs = instructions("RUN")
    client = runs.index("pip install ./clients/python")
    assert runs.index("pip install .") > client
    for args in instructions("COPY"):
        source = args.split()[0]
        assert (ROOT / source).exists(), f"COPY source {source} missing"
    user = instructions("USER")
    assert user
    assert user[-1].split(":")[0] not in ("root", "0")
    assert instructions("EXPOSE") == ["7447"]
    (check,) = instructions("HEALTHCHECK")
    assert (
        "CMD grasp-client health --connect tcp/127.0.0.1:7447 --cell $QUADGRASP_CELL --timeout 3"
        in check
    )
    assert any("QUADGRASP_CELL=" in env for env in instructions("ENV"))
    assert instructions("ENTRYPOINT") == ['["grasp-service"]']
    assert instructions("CMD") == [f'["--config", "{CONTAINER_CONFIG}"]']


def test_readme_documents_the_run() -> None:
    """docker/README.md says how to start the compose cell and that it is not run here."""
    text = (DOCKER / "README.md").read_text("utf-8")
    assert "docker compose -f docker/compose.yaml up" in text
    assert "test_docker_files.py" in text


# -- docker/secure: TLS, logins, access control --------------------------------------------


@pytest.fixture(scope="module")
def secure_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A stand-in for the containers' file systems: make-certs.sh's output and the secure
    cell's files copied to where compose.yaml mounts them, one folder per service."""
    if shutil.which("openssl") is None:
        pytest.skip("make-certs.sh needs the openssl command; not installed")
    tmp = tmp_path_factory.mktemp("secure")
    certs = tmp / "certs"
    subprocess.run(
        ["sh", str(SECURE / "make-certs.sh"), str(certs)],
        check=True,
        capture_output=True,
        timeout=60,
    )
    for name, svc in compose(SECURE)["services"].items():
        for volume in svc.get("volumes", []):
            source, target, *_ = volume.split(":")
            rel = Path(source)
            host = certs / rel.relative_to("certs") if rel.parts[0] == "certs" else SECURE / rel
            dest = tmp / name / target.lstrip("/")
            dest.parent.mkdir(parents=True, exist_ok=True)
            if host.is_dir():
                shutil.copytree(host, dest)
            else:
                shutil.copy(host, dest)
    return tmp


@pytest.mark.parametrize("folder", [DOCKER, SECURE], ids=["compose", "secure"])
def test_every_container_keeps_a_bounded_log(folder: Path) -> None:
    """Docker's default json-file log never rotates; a service logging a line per plan, left
    running for months, would fill the disk."""
    for name, svc in compose(folder)["services"].items():
        logging = svc.get("logging")
        assert logging is not None, name
        assert logging["driver"] == "json-file", name
        options = logging["options"]
        assert options["max-size"].endswith("m"), name
        assert 1 <= int(options["max-file"]) <= 10, name


def test_secure_compose_services() -> None:
    """The router, two replicas and a camera; certificates only from ./certs, read-only."""
    services = compose(SECURE)["services"]
    assert set(services) == {"zenohd", "camera", *SECURE_REPLICAS}
    assert services["zenohd"]["image"] == service("zenohd")["image"]
    for name, svc in services.items():
        for volume in svc.get("volumes", []):
            source, _target, mode = volume.split(":")
            assert mode == "ro", volume
            assert source.startswith("./"), volume
            assert (SECURE / source).exists() or source.startswith("./certs/"), volume
        if name != "zenohd":
            build = svc["build"]
            assert (SECURE / build["context"]).resolve() == ROOT
            assert (ROOT / build["dockerfile"]).resolve() == DOCKER / "Dockerfile"
    assert "certs/" in (SECURE / ".gitignore").read_text().splitlines()


def test_secure_zenohd_config_is_valid_and_tls_only() -> None:
    """zenohd.json5 parses as a Zenoh config: a router on tls/ only, logins required."""
    config = zenoh.Config.from_file(str(SECURE / "zenohd.json5"))
    assert config.get_json("mode") == '"router"'
    assert json.loads(config.get_json("listen/endpoints")) == ["tls/0.0.0.0:7447"]
    assert json.loads(config.get_json("transport/link/protocols")) == ["tls"]
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert json.loads(config.get_json("transport/auth/usrpwd/dictionary_file")).startswith(
        "/etc/zenoh/certs/"
    )


def test_secure_zenohd_acl_is_the_expansion_of_the_documented_grants() -> None:
    """access_control is exactly service/security.py's expansion of SECURE_GRANTS for cell0
    (so docs/security.md's table says what the router allows), and docker/README.md names
    the grants."""
    config = zenoh.Config.from_file(str(SECURE / "zenohd.json5"))
    acl = json.loads(config.get_json("access_control"))
    for part in ("rules", "subjects", "policies"):  # Zenoh fills in the fields left out
        acl[part] = [{k: v for k, v in item.items() if v is not None} for item in acl[part]]
    expected = SECURE_GRANTS.to_zenoh(Keys("cell0"))
    assert acl["enabled"] is True
    assert acl["default_permission"] == "deny"
    assert acl["subjects"] == expected["subjects"]
    assert acl["policies"] == expected["policies"]
    by_id = {r["id"]: r for r in expected["rules"]}
    assert {r["id"] for r in acl["rules"]} == set(by_id)
    for rule in acl["rules"]:
        assert rule == by_id[rule["id"]]
    readme = (DOCKER / "README.md").read_text("utf-8")
    for grant in SECURE_GRANTS.grants:
        assert f"`{grant.id}`" in readme, grant.id


@pytest.mark.parametrize("name", SECURE_REPLICAS)
def test_secure_service_tomls_pass_the_config_check(name: str, secure_root: Path) -> None:
    """Each replica's TOML, where the container sees it, with the files make-certs.sh made,
    passes ServiceConfig.load (which reads the CA and the password file), and its login is
    in the router's dictionary."""
    svc = service(name, SECURE)
    assert svc["command"] == ["--config", CONTAINER_CONFIG]
    config = ServiceConfig.load(secure_root / name / CONTAINER_CONFIG.lstrip("/"))
    assert config.service_id == SECURE_REPLICAS[name]
    assert config.zenoh.connect == ("tls/zenohd:7447",)
    assert config.zenoh.tls is not None
    assert config.zenoh.auth is not None
    creds = config.zenoh.auth.credentials()
    assert creds is not None
    assert creds.user == config.service_id
    users = read_dictionary("users", secure_root / "zenohd" / "etc/zenoh/certs/users.txt")
    assert users[creds.user] == creds.password
    config.zenoh.zenoh_config(Keys(config.cell, config.prefix))  # the session's config builds


def _client_argv(svc: dict[str, Any]) -> list[str]:
    """The grasp-client arguments of a service: the camera's command, a replica's probe."""
    if svc.get("entrypoint") == ["grasp-client"]:
        return list(svc["command"])
    argv = shlex.split(svc["healthcheck"]["test"][1].replace("$${QUADGRASP_CELL}", "cell0"))
    assert argv[0] == "grasp-client"
    return argv[1:]


@pytest.mark.parametrize("name", ["camera", *SECURE_REPLICAS])
def test_secure_clients_have_what_they_log_in_with(name: str, secure_root: Path) -> None:
    """The camera's grasp-client and each replica's health probe connect over TLS with a
    CA file and password file that exist in their container, and a login the router knows."""
    args = build_parser().parse_args(_client_argv(service(name, SECURE)))
    assert args.connect == ["tls/zenohd:7447"]
    inside = secure_root / name
    TlsClientSettings(inside / str(args.tls_root_ca).lstrip("/"))
    creds = Credentials.from_file(args.user, inside / str(args.password_file).lstrip("/"))
    users = read_dictionary("users", secure_root / "zenohd" / "etc/zenoh/certs/users.txt")
    assert users[creds.user] == creds.password
    grants = {g.id: g for g in SECURE_GRANTS.grants}
    needed = "publish_frames" if args.command == "publish" else "health"
    assert any(creds.user in g.usernames and needed in g.allow for g in grants.values())


def test_secure_zenohd_files_exist_where_it_reads_them(secure_root: Path) -> None:
    """Every file zenohd.json5 names is in the router's mounted certs folder."""
    config = zenoh.Config.from_file(str(SECURE / "zenohd.json5"))
    inside = secure_root / "zenohd"
    for key in (
        "transport/link/tls/listen_certificate",
        "transport/link/tls/listen_private_key",
        "transport/auth/usrpwd/dictionary_file",
    ):
        path = json.loads(config.get_json(key))
        assert (inside / path.lstrip("/")).is_file(), key


def test_secure_readme_documents_the_certificates() -> None:
    """docker/README.md says how to make the certificates and start the secured cell."""
    text = (DOCKER / "README.md").read_text("utf-8")
    assert "sh docker/secure/make-certs.sh" in text
    assert "docker compose -f docker/secure/compose.yaml up" in text
    assert "openssl req -x509" in text
    assert "docs/security.md" in text


def _docker_ignored(path: str, patterns: list[str]) -> bool:
    """Whether Docker's .dockerignore ``patterns`` keep ``path`` (relative to the context root)
    out of the build context: a pattern matches the path or one of its parent folders, with
    ``*`` and ``?`` within one path element and ``**`` across any number of them (the last
    matching pattern wins; ``!`` re-includes)."""

    def regex(pattern: str) -> re.Pattern[str]:
        out = ""
        for part in re.split(r"(\*\*/?|\*|\?)", pattern.strip("/")):
            if part.startswith("**"):
                out += "(?:.*/)?" if part.endswith("/") else ".*"
            elif part == "*":
                out += "[^/]*"
            elif part == "?":
                out += "[^/]"
            else:
                out += re.escape(part)
        return re.compile(out + r"\Z")

    elements = path.split("/")
    prefixes = ["/".join(elements[: i + 1]) for i in range(len(elements))]
    ignored = False
    for line in patterns:
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        keep, line = line.startswith("!"), line.lstrip("!")
        if any(regex(line).match(p) for p in prefixes):
            ignored = not keep
    return ignored


def test_the_build_context_leaves_out_what_the_readme_says() -> None:
    # docker/README.md: .venv, out, .git, and anywhere in the tree __pycache__, *.egg-info
    # and the tool caches, and the throwaway CA's keys. *.egg-info and the caches matched only
    # at the root: clients/python/quadgrasp_client.egg-info was copied into the image.
    patterns = (ROOT / ".dockerignore").read_text().splitlines()
    for path in [
        ".venv/bin/python",
        "out/session.mcap",
        ".git/HEAD",
        "service/__pycache__/cli.cpython-311.pyc",
        "clients/python/quadgrasp_client.egg-info/PKG-INFO",
        "quadgrasp.egg-info/PKG-INFO",
        "planner_core/.ruff_cache/CACHEDIR.TAG",
        ".pytest_cache/README.md",
        "tests/.hypothesis/examples/x",
        "clients/python/.mypy_cache/3.11/x.json",
        "docker/secure/certs/ca.key",
    ]:
        assert _docker_ignored(path, patterns), path
    for path in [
        "pyproject.toml",
        "README.md",
        "planner_core/planner.py",
        "service/data/demo_tray.png",
        "clients/python/pyproject.toml",
        "clients/python/quadgrasp_client/client.py",
        "docker/secure/service-a.toml",
    ]:
        assert not _docker_ignored(path, patterns), path
