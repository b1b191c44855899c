"""docker/: the compose file, service.toml, zenohd.json5 and the Dockerfile are wired together.

Static checks only; nothing here needs a Docker engine.
"""

from __future__ import annotations

import re
import shlex
import tomllib
from functools import cache
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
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
def compose() -> dict[str, Any]:
    """docker/compose.yaml, parsed (anchors resolved)."""
    loaded: dict[str, Any] = yaml.safe_load((DOCKER / "compose.yaml").read_text("utf-8"))
    return loaded


def service(name: str) -> dict[str, Any]:
    """One service of the compose file."""
    services: dict[str, Any] = compose()["services"]
    return dict(services[name])


def mounts(svc: dict[str, Any]) -> dict[str, Path]:
    """Container path -> host path (resolved against docker/) of a service's bind mounts."""
    out: dict[str, Path] = {}
    for volume in svc.get("volumes", []):
        source, target, *_ = volume.split(":")
        out[target] = (DOCKER / source).resolve()
    return out


@cache
def service_toml() -> dict[str, Any]:
    """docker/service.toml, parsed."""
    return tomllib.loads((DOCKER / "service.toml").read_text("utf-8"))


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


def test_compose_has_the_three_services() -> None:
    """zenohd, grasp-service and camera, nothing else."""
    assert set(compose()["services"]) == {"zenohd", "grasp-service", "camera"}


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


@pytest.mark.parametrize("name", ["grasp-service", "camera"])
def test_project_image_is_built_from_the_dockerfile(name: str) -> None:
    """Both project services build docker/Dockerfile from the repository root."""
    build = service(name)["build"]
    context = (DOCKER / build["context"]).resolve()
    assert context == ROOT
    assert (context / build["dockerfile"]).resolve() == DOCKER / "Dockerfile"
    assert service(name)["image"] == service("grasp-service")["image"]
    assert "zenohd" in service(name)["depends_on"]


def test_grasp_service_runs_with_the_mounted_config() -> None:
    """grasp-service reads /etc/quadgrasp/service.toml, mounted from docker/service.toml."""
    svc = service("grasp-service")
    assert svc["command"] == ["--config", CONTAINER_CONFIG]
    assert "entrypoint" not in svc  # the image's: grasp-service
    host = mounts(svc)[CONTAINER_CONFIG]
    assert host == DOCKER / "service.toml"
    assert host.is_file()
    assert svc["environment"]["QUADGRASP_CELL"] == service_toml()["service"]["cell"]
    check = svc["healthcheck"]["test"]
    assert check[0] == "CMD-SHELL"
    assert shlex.split(check[1])[:4] == ["grasp-client", "health", "--connect", "tcp/zenohd:7447"]


def test_camera_publishes_demo_frames() -> None:
    """The camera is the same image with grasp-client as entrypoint, publishing to the cell."""
    camera = service("camera")
    assert camera["entrypoint"] == ["grasp-client"]
    assert camera["command"] == CAMERA_COMMAND
    assert camera["healthcheck"] == {"disable": True}
    cell = CAMERA_COMMAND[CAMERA_COMMAND.index("--cell") + 1]
    assert cell == service_toml()["service"]["cell"]


def test_service_toml_has_exactly_the_documented_keys() -> None:
    """Two sections, exactly these keys, of these types."""
    config = service_toml()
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


def test_service_toml_loads_with_the_service_config() -> None:
    """The service's own loader accepts docker/service.toml as it is."""
    from service.config import ServiceConfig

    config = ServiceConfig.load(DOCKER / "service.toml")
    assert config.zenoh.mode == "client"
    assert config.zenoh.connect == ("tcp/zenohd:7447",)
    assert config.service_id == service_toml()["service"]["service_id"]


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
