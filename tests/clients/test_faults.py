"""Faults under load: the service, the router or a planner process killed with -9.

Every query in flight when something dies must end with a typed error within its timeout
(the generous margin makes this a hang check, not a timing assertion), and the same client
objects must get answers again once the service or the router is back, without anyone being
restarted by hand.
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from quadgrasp_client import (
    GraspClient,
    GraspTimeout,
    InternalError,
    QuadgraspError,
    ServiceUnavailable,
)

from planner_core.scenes import demo_scene
from service.process import ServiceProcess, free_port, start_router, start_service

TIMEOUT_S = 3.0  # of each query
HANG_MARGIN_S = 5.0  # a call that takes longer than its timeout plus this has hung
RECOVERY_S = 30.0  # how long the clients get to be answered again

IMAGE = np.ascontiguousarray(demo_scene("ellipse").image)


@dataclass
class Outcome:
    """One client's record: each call's result (a service id, or the exception's type name)
    and duration, and the worst overrun past its timeout."""

    results: list[tuple[float, str]] = field(default_factory=list)  # (monotonic end, result)
    unexpected: list[str] = field(default_factory=list)
    worst_overrun_s: float = 0.0

    def ok_after(self, t: float) -> int:
        """Answers received after monotonic time ``t``."""
        return sum(1 for end, r in self.results if end > t and r.startswith("svc-"))


class Load:
    """Client threads, each with its own GraspClient kept for the whole test, planning in a
    loop until stopped; the expected failures are the types in ``expected``."""

    def __init__(
        self,
        endpoint: str,
        threads: int,
        expected: tuple[type[QuadgraspError], ...] = (GraspTimeout, ServiceUnavailable),
    ) -> None:
        self.clients = [
            GraspClient(connect=[endpoint], timeout_s=TIMEOUT_S) for _ in range(threads)
        ]
        self.outcomes = [Outcome() for _ in range(threads)]
        self._expected = expected
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._run, args=(c, o), daemon=True)
            for c, o in zip(self.clients, self.outcomes, strict=True)
        ]

    def _run(self, client: GraspClient, out: Outcome) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                result = client.plan("c", image=IMAGE, timeout_s=TIMEOUT_S).service_id
            except self._expected as exc:
                result = type(exc).__name__
                time.sleep(0.05)  # do not spin on a dead service
            except Exception as exc:
                result = type(exc).__name__
                out.unexpected.append(f"{type(exc).__name__}: {exc}")
                time.sleep(0.05)
            end = time.monotonic()
            out.worst_overrun_s = max(out.worst_overrun_s, end - t0 - TIMEOUT_S)
            out.results.append((end, result))

    def __enter__(self) -> Load:
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=TIMEOUT_S + HANG_MARGIN_S)
        for c in self.clients:
            c.close()

    def wait(self, what: str, cond: Callable[[], bool], timeout_s: float = RECOVERY_S) -> None:
        """Until ``cond()``; fails with the clients' records if it does not come."""
        deadline = time.monotonic() + timeout_s
        while not cond():
            assert time.monotonic() < deadline, f"{what}: {self.report()}"
            time.sleep(0.05)

    def everyone_saw(self, t: float, error: str = "ServiceUnavailable") -> bool:
        """Each client got ``error`` since ``t``."""
        return all(any(e > t and r == error for e, r in o.results) for o in self.outcomes)

    def everyone_answered_after(self, t: float, n: int = 3) -> bool:
        """Each client got ``n`` answers since ``t``."""
        return all(o.ok_after(t) >= n for o in self.outcomes)

    def report(self) -> str:
        """The last results of each client, for a failure message."""
        return "; ".join(
            f"client {i}: last {[r for _, r in o.results[-6:]]}, unexpected {o.unexpected[:3]}"
            for i, o in enumerate(self.outcomes)
        )

    def check(self) -> None:
        """No call hung past its timeout, and nothing but the expected errors was raised."""
        for i, o in enumerate(self.outcomes):
            assert o.worst_overrun_s < HANG_MARGIN_S, (i, o.worst_overrun_s)
            assert o.unexpected == [], (i, o.unexpected)
            assert not any(t.is_alive() for t in self._threads)


def _kill(svc: ServiceProcess) -> None:
    svc.proc.send_signal(signal.SIGKILL)
    svc.proc.wait(timeout=10)


def test_service_killed_under_load_then_restarted(tmp_path: Path) -> None:
    """kill -9 of the service mid-load: typed errors, no hang; a new service on the same
    endpoint (same id) answers the same client objects."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    svc = start_service(service_id="svc-a", listen=endpoint, log_path=tmp_path / "a.log")
    svc2: ServiceProcess | None = None
    try:
        with Load(endpoint, threads=4) as load:
            start = time.monotonic()
            load.wait("answers before the kill", lambda: load.everyone_answered_after(start))
            _kill(svc)
            killed = time.monotonic()
            # The outage: every call fails typed (collected by the threads) and none hangs.
            # Down for longer than a query's timeout: in-flight queries time out, the next
            # ones find no service alive.
            load.wait("every client saw the outage", lambda: load.everyone_saw(killed))
            svc2 = start_service(service_id="svc-a", listen=endpoint, log_path=tmp_path / "b.log")
            back = time.monotonic()
            load.wait("answers after the restart", lambda: load.everyone_answered_after(back))
        load.check()
        failures = {r for o in load.outcomes for e, r in o.results if killed < e < back}
        assert failures - {"svc-a"} <= {"GraspTimeout", "ServiceUnavailable"}
    finally:
        svc.stop()
        if svc2 is not None:
            assert svc2.stop() == 0, svc2.log()


def test_router_killed_and_restarted_under_load(tmp_path: Path) -> None:
    """kill -9 of the router between the clients and the service: typed errors, no hang;
    the same router endpoint comes back and every session reconnects on its own (the
    service's liveliness token is seen again), nobody restarted."""
    router = start_router()
    svc = start_service(service_id="svc-a", router=router.endpoint, log_path=tmp_path / "a.log")
    try:
        with Load(router.endpoint, threads=3) as load:
            start = time.monotonic()
            load.wait("answers before the kill", lambda: load.everyone_answered_after(start))
            router.proc.send_signal(signal.SIGKILL)
            router.proc.wait(timeout=10)
            killed = time.monotonic()
            load.wait(
                "the clients saw the service go",
                lambda: all(c.services() == [] for c in load.clients),
            )
            load.wait("every client saw the outage", lambda: load.everyone_saw(killed))
            router = start_router(router.endpoint)
            back = time.monotonic()
            load.wait(
                "the service's token is seen again",
                lambda: all(c.services() == ["svc-a"] for c in load.clients),
            )
            load.wait("answers after the restart", lambda: load.everyone_answered_after(back))
        load.check()
        with GraspClient(connect=[router.endpoint], timeout_s=TIMEOUT_S) as client:
            health = client.health("svc-a")
        failures = {r for o in load.outcomes for e, r in o.results if killed < e < back}
        assert failures - {"svc-a"} <= {"GraspTimeout", "ServiceUnavailable"}
        assert svc.proc.poll() is None  # the same service process throughout
        answered = sum(1 for o in load.outcomes for _, r in o.results if r == "svc-a")
        assert health["plans_served"] >= answered
    finally:
        code = svc.stop()
        router.stop()
    assert code == 0, svc.log()


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True, check=False)
    return [int(p) for p in out.stdout.split()]


def _planners(pid: int) -> list[int]:
    """The service's planner processes (not multiprocessing's resource tracker)."""
    planners = []
    for child in _children(pid):
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmdline:
            planners.append(child)
    return planners


def _running(pid: int) -> bool:
    status = Path(f"/proc/{pid}/status")
    try:
        return "zombie" not in status.read_text()
    except OSError:
        return False


def test_planner_process_killed_under_load(tmp_path: Path) -> None:
    """kill -9 of a planner process: its queries are answered ``internal``, a new planner
    replaces it and the service goes on; the replacement dies with the service too."""
    svc = start_service("--processes", "2", service_id="svc-p", log_path=tmp_path / "p.log")
    try:
        planners = _planners(svc.proc.pid)
        assert len(planners) == 2, planners
        with Load(svc.endpoint, threads=4, expected=(InternalError,)) as load:
            start = time.monotonic()
            load.wait("answers before the kill", lambda: load.everyone_answered_after(start))
            subprocess.run(["kill", "-9", str(planners[0])], check=True)
            killed = time.monotonic()
            load.wait(
                "a new planner process",
                lambda: (
                    len(set(_planners(svc.proc.pid)) - set(planners)) == 1
                    and len(_planners(svc.proc.pid)) == 2
                ),
            )
            load.wait("answers after the kill", lambda: load.everyone_answered_after(killed, 10))
        load.check()
        results = [r for o in load.outcomes for _, r in o.results]
        assert set(results) <= {"svc-p", "InternalError"}
        # Only the jobs in flight on the dead planner (or sent to it as it died) are lost.
        assert results.count("InternalError") <= 2 * len(load.clients)
        assert "planner process 0 died" in svc.log() or "planner process 1 died" in svc.log()
        now = _planners(svc.proc.pid)
        _kill(svc)
        deadline = time.monotonic() + 10
        while (alive := [p for p in now if _running(p)]) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert alive == []
    finally:
        svc.stop()
