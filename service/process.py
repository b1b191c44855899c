"""Running ``grasp-service`` as a child process: for the demo, the tests and the benchmarks."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from quadgrasp_client import GraspClient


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
            self.proc.kill()
            return self.proc.wait()


def start_service(
    *args: str,
    service_id: str = "svc-test",
    cell: str = "cell0",
    log_path: Path | None = None,
    timeout_s: float = 60.0,
) -> ServiceProcess:
    """Start the service the way a user does, on a free loopback port, and return once its
    liveliness token is visible. Extra ``args`` go to ``grasp-service``."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = None if log_path is None else log_path.open("wb")
    try:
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
        while not _accepts(port):
            if proc.poll() is not None:
                raise RuntimeError(f"service exited with {proc.returncode}:\n{svc.log()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"service did not listen on {endpoint}:\n{svc.log()}")
            time.sleep(0.05)
        with GraspClient(cell, connect=[endpoint], timeout_s=timeout_s) as client:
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
