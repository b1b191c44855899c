"""Several replicas for one cell: queries spread over them (least outstanding first, ties in
turn), and a replica killed under load loses no request."""

from __future__ import annotations

import collections
import signal
import threading
import time
from pathlib import Path

import numpy as np
from quadgrasp_client import GraspClient, QuadgraspError

from planner_core.scenes import demo_scene, make_part, render_scene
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


def _heavy_scene() -> np.ndarray:
    """30 parts on a 1280x960 frame: a plan of ~0.1 s with early stopping off."""
    shapes = ["u_shape", "l_shape", "brace", "hexagon", "washer", "square"]
    parts = [
        make_part(s, center_xy=(110 + 210 * i, 110 + 185 * j), size_px=120, angle_rad=0.3 * i)
        for i, s in enumerate(shapes)
        for j in range(5)
    ]
    return np.ascontiguousarray(render_scene(parts, size_hw=(960, 1280)).image)


def test_a_slow_replica_gets_fewer_queries(tmp_path: Path) -> None:
    """One client shared by 4 threads; replica svc-b has one worker kept busy by another
    client's heavy queries (and a queue deep enough never to answer busy), svc-a is idle.
    Least-outstanding choice sends the shared client's queries mostly to svc-a (round robin
    would send exactly half to svc-b); when both are idle, ties alternate."""
    router = start_router()
    a = start_service(service_id="svc-a", router=router.endpoint, log_path=tmp_path / "a.log")
    b = start_service(
        "--workers",
        "1",
        "--queue-depth",
        "1000",
        service_id="svc-b",
        router=router.endpoint,
        log_path=tmp_path / "b.log",
    )
    light = np.ascontiguousarray(demo_scene("ellipse", size_hw=(240, 320)).image)
    heavy = _heavy_scene()
    stop = threading.Event()
    load_errors: list[str] = []

    def load() -> None:  # keeps svc-b's only worker busy
        with GraspClient(connect=[router.endpoint], timeout_s=60) as other:
            while not stop.is_set():
                try:
                    other.plan("h", image=heavy, config={"early_stop": False}, service_id="svc-b")
                except QuadgraspError as exc:
                    load_errors.append(repr(exc))

    loaders = [threading.Thread(target=load) for _ in range(3)]
    served: collections.Counter[str] = collections.Counter()
    lost: list[str] = []
    lock = threading.Lock()
    try:
        with GraspClient(connect=[router.endpoint], timeout_s=60) as client:
            deadline = time.monotonic() + 10
            while client.services() != ["svc-a", "svc-b"]:
                assert time.monotonic() < deadline, client.services()
                time.sleep(0.02)
            # Both idle, one query at a time: every choice is a tie, taken in turn.
            idle = [client.plan("c", image=light).service_id for _ in range(6)]
            assert collections.Counter(idle) == {"svc-a": 3, "svc-b": 3}, idle
            for t in loaders:
                t.start()
            deadline = time.monotonic() + 30
            while client.health("svc-b")["queued"] < 1:  # svc-b has a backlog now
                assert not load_errors
                assert time.monotonic() < deadline
                time.sleep(0.02)

            def worker() -> None:
                for _ in range(15):
                    try:
                        reply = client.plan("c", image=light)
                    except QuadgraspError as exc:
                        with lock:
                            lost.append(repr(exc))
                        continue
                    with lock:
                        served[reply.service_id] += 1

            threads = [threading.Thread(target=worker) for _ in range(4)]
            for t in threads:
                t.start()
            for t in threads:
                t.join(timeout=120)
    finally:
        stop.set()
        for t in loaders:
            if t.is_alive() or t.ident is not None:
                t.join(timeout=60)
        a.stop()
        b.stop()
        router.stop()
    assert lost == []
    assert load_errors == []
    assert sum(served.values()) == 4 * 15
    # Round robin gives svc-b 30 of the 60; least outstanding at most a few.
    assert served["svc-b"] <= 60 // 4, served
