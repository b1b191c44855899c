"""Shared fixtures: a real grasp service process on a free loopback port."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class ServiceProcess:
    """A running ``python -m service`` and how to reach it."""

    proc: subprocess.Popen[str]
    endpoint: str
    service_id: str
    cell: str
    log_path: Path

    def log(self) -> str:
        """Everything the service has logged so far."""
        return self.log_path.read_text()

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 20.0) -> int:
        """Signal it and wait; its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout=timeout_s)


def start_service(
    tmp_path: Path, *args: str, service_id: str = "svc-test", cell: str = "cell0"
) -> ServiceProcess:
    """Start the service the way a user does, and wait until its token is visible."""
    from quadgrasp_client import GraspClient

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log_path = tmp_path / f"{service_id}.log"
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "service",
                "--listen",
                endpoint,
                "--service-id",
                service_id,
                "--cell",
                cell,
                *args,
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    svc = ServiceProcess(proc, endpoint, service_id, cell, log_path)
    deadline = time.monotonic() + 60
    with GraspClient(cell, connect=[endpoint], timeout_s=30) as client:
        while service_id not in client.services():
            if proc.poll() is not None:
                raise RuntimeError(f"service exited with {proc.returncode}:\n{svc.log()}")
            if time.monotonic() > deadline:
                proc.kill()
                raise RuntimeError(f"service did not come up:\n{svc.log()}")
            time.sleep(0.05)
    return svc


@pytest.fixture
def service(tmp_path: Path) -> Iterator[ServiceProcess]:
    """A service with default settings."""
    svc = start_service(tmp_path)
    yield svc
    code = svc.stop()
    assert code == 0, svc.log()
