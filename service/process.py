"""Running ``grasp-service`` as a child process: for the demo, the tests and the benchmarks."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from quadgrasp_client import GraspClient
from quadgrasp_client.session import Credentials, TlsClientSettings


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _accepts(port: int) -> bool:
    """True once something listens on 127.0.0.1:port."""
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


@dataclass
class ServiceProcess:
    """A running ``python -m service`` and how to reach it."""

    proc: subprocess.Popen[bytes]
    endpoint: str
    service_id: str
    cell: str
    log_path: Path | None

    def log(self) -> str:
        """Everything it has logged so far ("" when it logs to the parent's stderr)."""
        if self.log_path is None:
            return ""
        return self.log_path.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 20.0) -> int:
        """Signal it and wait (kill it if it hangs); its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            # Every thread's stack into its log first (service/cli.py registers SIGUSR1), so
            # that a hang can be diagnosed from the log.
            self.proc.send_signal(signal.SIGUSR1)
            time.sleep(1.0)
            self.proc.kill()
            return self.proc.wait()


def wait_for_frames(client: GraspClient, count: int, *, timeout_s: float = 10.0) -> bool:
    """Until the service has received ``count`` camera frames (its health count), without
    querying: a plan asked before its frame arrived would be refused, and recorded so. False
    if that takes longer than ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while client.health()["frames_received"] < count:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def start_service(
    *args: str,
    service_id: str = "svc-test",
    cell: str = "cell0",
    log_path: Path | None = None,
    timeout_s: float = 60.0,
    router: str | None = None,
    listen: str | None = None,
    tls: TlsClientSettings | None = None,
    credentials: Credentials | None = None,
) -> ServiceProcess:
    """Start the service the way a user does, and return once its liveliness token is
    visible. By default it is a peer listening on a free loopback port (or on ``listen``, to
    restart a service where its clients look for it); with ``router`` (an endpoint) it is a
    client of that router, and ``endpoint`` is the router's. Extra ``args`` go to
    ``grasp-service``. ``tls`` and ``credentials`` are those of the client that watches for
    the token (for a service or router that requires them)."""
    if router is None:
        endpoint = listen or f"tcp/127.0.0.1:{free_port()}"
        where = ["--listen", endpoint]
    else:
        endpoint = router
        where = ["--mode", "client", "--connect", router]
    log = None if log_path is None else log_path.open("wb")
    try:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "service",
                *where,
                "--service-id",
                service_id,
                "--cell",
                cell,
                *args,
            ],
            stdout=log,
            stderr=None if log is None else subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    finally:
        if log is not None:
            log.close()
    svc = ServiceProcess(proc, endpoint, service_id, cell, log_path)
    deadline = time.monotonic() + timeout_s
    try:
        # Wait for the port first, so that a service that exits at once is reported at once
        # rather than after the client's connection timeout.
        port = int(endpoint.rsplit(":", 1)[1])
        while router is None and not _accepts(port):
            if proc.poll() is not None:
                raise RuntimeError(f"service exited with {proc.returncode}:\n{svc.log()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"service did not listen on {endpoint}:\n{svc.log()}")
            time.sleep(0.05)
        with GraspClient(
            cell, connect=[endpoint], timeout_s=timeout_s, tls=tls, credentials=credentials
        ) as client:
            while service_id not in client.services():
                if proc.poll() is not None:
                    raise RuntimeError(f"service exited with {proc.returncode}:\n{svc.log()}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"service did not come up:\n{svc.log()}")
                time.sleep(0.05)
    except BaseException:
        svc.stop()
        raise
    return svc


_ROUTER_SCRIPT = """
import json, sys
import zenoh
c = zenoh.Config.from_file(sys.argv[2]) if sys.argv[2] else zenoh.Config()
for key, value in json.loads(sys.argv[3]).items():
    c.insert_json5(key, json.dumps(value))
c.insert_json5("mode", '"router"')
c.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
c.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(c)
print("ready", flush=True)
sys.stdin.read()  # until the parent closes our stdin (or kills us)
session.close()
"""


@dataclass
class RouterProcess:
    """A Zenoh router (a Python session in router mode) on a free loopback port."""

    proc: subprocess.Popen[bytes]
    endpoint: str

    def stop(self, timeout_s: float = 10.0) -> int:
        """Close its stdin and wait (kill it if it hangs); its exit code."""
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


def start_router(
    endpoint: str | None = None,
    *,
    config_file: Path | None = None,
    overrides: Mapping[str, object] | None = None,
) -> RouterProcess:
    """Start a router and return once it listens: on ``endpoint``, by default on a free
    loopback port (give the old one to restart a router where its clients look for it).

    ``config_file`` (a zenohd JSON5 file) is read first, then ``overrides`` (Zenoh config key
    -> JSON value, e.g. ``{"transport/link/tls/root_ca_certificate": "/tmp/ca.pem"}``) are
    applied; mode, listen endpoint and multicast scouting are always set as above."""
    if endpoint is None:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = "" if config_file is None else str(config_file)
    proc = subprocess.Popen(
        [sys.executable, "-c", _ROUTER_SCRIPT, endpoint, config, json.dumps(dict(overrides or {}))],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
    )
    assert proc.stdout is not None
    if proc.stdout.readline().strip() != b"ready":
        proc.kill()
        raise RuntimeError("zenoh router did not start")
    return RouterProcess(proc, endpoint)
