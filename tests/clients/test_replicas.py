"""Several replicas for one cell: queries spread over them, and a replica killed under load
loses no request."""

from __future__ import annotations

import collections
import signal
import threading
import time
from pathlib import Path

import numpy as np
from quadgrasp_client import GraspClient, QuadgraspError

from planner_core.scenes import demo_scene
from service.process import start_router, start_service


def test_two_replicas_share_the_load_and_survive_a_kill(tmp_path: Path) -> None:
    """Two replicas behind a router; 8 client threads; one replica killed mid-run."""
    router = start_router()
    a = start_service(service_id="svc-a", router=router.endpoint, log_path=tmp_path / "a.log")
    b = start_service(service_id="svc-b", router=router.endpoint, log_path=tmp_path / "b.log")
    endpoints = [router.endpoint]
    img = np.ascontiguousarray(demo_scene("ellipse").image)
    served: collections.Counter[str] = collections.Counter()
    lost: list[str] = []
    lock = threading.Lock()
    killed = threading.Event()
    try:

        def worker() -> None:
            with GraspClient(connect=endpoints, timeout_s=20) as client:
                deadline = time.monotonic() + 10
                while set(client.services()) != {"svc-a", "svc-b"}:
                    if time.monotonic() > deadline:
                        with lock:
                            lost.append(f"saw only {client.services()}")
                        return
                    time.sleep(0.02)
                for _ in range(25):
                    try:
                        reply = client.plan("c", image=img)
                    except QuadgraspError as exc:
                        with lock:
                            lost.append(repr(exc))
                        continue
                    with lock:
                        served[reply.service_id] += 1

        threads = [threading.Thread(target=worker) for _ in range(8)]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 60
        while sum(served.values()) < 40 and time.monotonic() < deadline and not lost:
            time.sleep(0.01)
        a.proc.send_signal(signal.SIGKILL)  # mid-run, with queries in flight
        killed.set()
        for t in threads:
            t.join(timeout=120)
    finally:
        a.stop()
        code = b.stop()
        router.stop()
    assert code == 0, b.log()
    assert killed.is_set()
    assert lost == []
    assert sum(served.values()) == 8 * 25
    assert served["svc-a"] >= 10  # both served before the kill
    assert served["svc-b"] >= 10
