"""Several replicas for one cell: queries spread over them (least outstanding first, ties in
turn), and a replica killed under load loses no request."""

from __future__ import annotations

import asyncio
import collections
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import zenoh
from quadgrasp_client import (
    AsyncGraspClient,
    Busy,
    GraspClient,
    GraspTimeout,
    QuadgraspError,
)
from quadgrasp_client.protocol import Keys
from quadgrasp_client.session import open_session

from planner_core.scenes import demo_scene, make_part, render_scene
from service.process import start_router, start_service


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_two_replicas_share_the_load_and_survive_losing_one(
    tmp_path: Path, sig: signal.Signals
) -> None:
    """Two replicas behind a router; 8 client threads; one replica killed mid-run, or
    stopped cleanly (its queued queries answered, or answered busy and asked of the other)."""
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
        a.proc.send_signal(sig)  # mid-run, with queries in flight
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


class _SilentReplica:
    """A replica as a client sees one whose session is going: its token and its plan and
    health queryables are there, and it holds every query without answering (no reply, no end
    of query) until ``leave()`` withdraws the token. That is what a router that loses the end
    of a query routed to a service being killed looks like."""

    def __init__(self, endpoint: str, service_id: str) -> None:
        keys = Keys("cell0")
        self.session = open_session(mode="client", connect=[endpoint])
        self.held: list[zenoh.Query] = []  # kept: a Query dropped would end the query
        self._queryables = [
            self.session.declare_queryable(key, self.held.append)
            for key in (keys.plan(service_id), keys.health(service_id))
        ]
        self._token = self.session.liveliness().declare_token(keys.service(service_id))

    def wait_for_query(self, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.held:
            assert time.monotonic() < deadline, "no query reached the silent replica"
            time.sleep(0.01)

    def leave(self) -> None:
        self._token.undeclare()

    def close(self) -> None:
        self.held.clear()
        self.session.close()


@contextmanager
def _silent_and_real(tmp_path: Path) -> Iterator[tuple[str, _SilentReplica]]:
    """A router, a real service svc-b and a silent replica svc-a behind it."""
    router = start_router()
    b = start_service(service_id="svc-b", router=router.endpoint, log_path=tmp_path / "b.log")
    silent = _SilentReplica(router.endpoint, "svc-a")
    try:
        yield router.endpoint, silent
    finally:
        silent.close()
        code = b.stop()
        router.stop()
    assert code == 0, b.log()


def _held_then_left(silent: _SilentReplica, ask: Callable[[], object]) -> object:
    """Run ``ask`` in a thread and, once the silent replica holds its query, withdraw that
    replica's token: what ``ask`` returned (or raised), which must come long before the
    client's 60 s timeout."""
    outcome: list[object] = []

    def run() -> None:
        try:
            outcome.append(ask())
        except BaseException as exc:
            outcome.append(exc)

    thread = threading.Thread(target=run)
    thread.start()
    silent.wait_for_query()
    silent.leave()
    thread.join(timeout=30)
    assert not thread.is_alive(), "the held query waited for its timeout"
    return outcome[0]


def test_a_query_held_by_a_replica_that_goes_is_asked_again(tmp_path: Path) -> None:
    """Two queries in turn (one per replica); the one held by svc-a is asked again of svc-b
    GONE_GRACE_S after svc-a's token goes, long before its 60 s timeout."""
    img = np.ascontiguousarray(demo_scene("ellipse").image)
    with (
        _silent_and_real(tmp_path) as (endpoint, silent),
        GraspClient(connect=[endpoint], timeout_s=60) as client,
    ):
        _wait_for(client, {"svc-a", "svc-b"})
        served = _held_then_left(
            silent, lambda: [client.plan("c", image=img).service_id for _ in range(2)]
        )
    assert served == ["svc-b", "svc-b"]


def test_async_query_held_by_a_replica_that_goes_is_asked_again(tmp_path: Path) -> None:
    """The same with the asyncio client."""
    img = np.ascontiguousarray(demo_scene("ellipse").image)

    async def run(endpoint: str, silent: _SilentReplica) -> list[str]:
        async with AsyncGraspClient(connect=[endpoint], timeout_s=60) as client:
            _wait_for(client, {"svc-a", "svc-b"})

            async def two() -> list[str]:
                return [(await client.plan("c", image=img)).service_id for _ in range(2)]

            task = asyncio.ensure_future(two())
            while not silent.held:
                await asyncio.sleep(0.01)
            silent.leave()
            return await asyncio.wait_for(task, 30)

    with _silent_and_real(tmp_path) as (endpoint, silent):
        assert asyncio.run(run(endpoint, silent)) == ["svc-b", "svc-b"]


def test_the_last_replica_going_ends_a_held_query_with_a_typed_timeout(tmp_path: Path) -> None:
    """No replica left to ask: GraspTimeout GONE_GRACE_S after the token goes, saying the
    instance went away."""
    router = start_router()
    silent = _SilentReplica(router.endpoint, "svc-a")
    try:
        with GraspClient(connect=[router.endpoint], timeout_s=60) as client:
            _wait_for(client, {"svc-a"})
            failure = _held_then_left(silent, lambda: client.plan("cam0"))
    finally:
        silent.close()
        router.stop()
    assert isinstance(failure, GraspTimeout)
    assert "went away before answering" in str(failure)


def test_a_health_query_held_by_a_replica_that_goes_ends_with_a_typed_timeout() -> None:
    """A health query the replica asked holds when its token goes: GraspTimeout saying the
    instance went away, GONE_GRACE_S after the token goes, not the 60 s timeout (it waited
    for the timeout before). The sync client asks the replica by id, the asyncio one the
    first alive."""
    router = start_router()
    silent = _SilentReplica(router.endpoint, "svc-a")

    async def ask_async() -> object:
        async with AsyncGraspClient(connect=[router.endpoint], timeout_s=60) as client:
            _wait_for(client, {"svc-a"})
            task = asyncio.ensure_future(client.health())
            while not silent.held:
                await asyncio.sleep(0.01)
            silent.leave()
            try:
                return await asyncio.wait_for(task, 30)
            except GraspTimeout as exc:
                return exc

    try:
        with GraspClient(connect=[router.endpoint], timeout_s=60) as client:
            _wait_for(client, {"svc-a"})
            sync = _held_then_left(silent, lambda: client.health("svc-a"))
        silent.close()
        silent = _SilentReplica(router.endpoint, "svc-a")
        asynchronous = asyncio.run(ask_async())
    finally:
        silent.close()
        router.stop()
    for failure in (sync, asynchronous):
        assert isinstance(failure, GraspTimeout), failure
        assert "health query to svc-a: the service instance went away" in str(failure)


def test_a_service_stopping_gracefully_still_answers_its_queued_queries(tmp_path: Path) -> None:
    """SIGTERM withdraws the token first, then answers the queued queries: the clients waiting
    for those answers get them (the token going does not end their wait at once). Three heavy
    queries and one worker; SIGTERM once two wait in the queue, so all three were received (a
    query still on its way when the service stops is ended without a reply by Zenoh)."""
    svc = start_service("--workers", "1", service_id="svc-stop", log_path=tmp_path / "s.log")
    heavy = _heavy_scene()
    answered: list[str] = []
    failed: list[str] = []
    lock = threading.Lock()
    try:
        with GraspClient(connect=[svc.endpoint], timeout_s=60) as client:
            client.wait_for_service()

            def ask() -> None:
                try:
                    reply = client.plan("c", image=heavy, config={"early_stop": False})
                    with lock:
                        answered.append(reply.status)
                except QuadgraspError as exc:
                    with lock:
                        failed.append(repr(exc))

            threads = [threading.Thread(target=ask) for _ in range(3)]
            for t in threads:
                t.start()
            deadline = time.monotonic() + 30
            while client.health("svc-stop")["queued"] < 2:  # the other one is planning
                assert time.monotonic() < deadline, "the queries never queued up"
                time.sleep(0.01)
            svc.proc.send_signal(signal.SIGTERM)
            for t in threads:
                t.join(timeout=60)
            code = svc.proc.wait(timeout=30)  # no second signal: that one would cut it short
    finally:
        svc.stop()
    assert code == 0, svc.log()
    assert failed == [], svc.log()
    assert answered == ["ok"] * 3


def test_a_stopping_service_answers_a_deep_queue_busy_in_time(tmp_path: Path) -> None:
    """A queue that takes longer to plan than the clients wait after the token goes (2 s,
    GONE_GRACE_S): its queries were planned, counted served and recorded, while their
    clients had already given up on them (GraspTimeout). The service now plans what it has
    queued for DRAIN_S and answers the rest ``busy`` at once: every query gets an answer,
    and a client with another replica would ask that one."""
    svc = start_service(
        "--workers", "1", "--queue-depth", "32", service_id="svc-deep", log_path=tmp_path / "s.log"
    )
    heavy = _heavy_scene(12, 10)  # 120 parts: a plan of ~0.2-0.5 s
    outcomes: list[str] = []
    lock = threading.Lock()
    try:
        with GraspClient(connect=[svc.endpoint], timeout_s=120) as client:
            client.wait_for_service()

            def ask() -> None:
                try:
                    client.plan("c", image=heavy, config={"early_stop": False})
                    outcome = "ok"
                except Busy as exc:
                    outcome = "busy: stopping" if "is stopping" in str(exc) else repr(exc)
                except QuadgraspError as exc:
                    outcome = repr(exc)
                with lock:
                    outcomes.append(outcome)

            threads = [threading.Thread(target=ask) for _ in range(14)]
            for t in threads:
                t.start()
            deadline = time.monotonic() + 60
            # All received (one planning, 13 queued: a query still on its way when the service
            # stops is ended by Zenoh without a reply).
            while client.health("svc-deep")["queued"] < 13:
                assert time.monotonic() < deadline, "the queries never queued up"
                time.sleep(0.01)
            svc.proc.send_signal(signal.SIGTERM)
            for t in threads:
                t.join(timeout=120)
            code = svc.proc.wait(timeout=60)
    finally:
        svc.stop()
    assert code == 0, svc.log()
    counts = collections.Counter(outcomes)
    assert set(counts) == {"ok", "busy: stopping"}, counts
    assert counts["busy: stopping"] >= 8, counts
    assert f"plans_served={counts['ok']} " in svc.log()


def _wait_for(client: GraspClient | AsyncGraspClient, services: set[str]) -> None:
    """Until the client sees exactly these services alive."""
    deadline = time.monotonic() + 10
    while set(client.services()) != services:
        assert time.monotonic() < deadline, f"saw only {client.services()}"
        time.sleep(0.02)


def _heavy_scene(columns: int = 6, rows: int = 5) -> np.ndarray:
    """``columns x rows`` parts, 210 x 185 px apart; the default, 30 parts on a 1280x960
    frame, is a plan of ~0.1 s with early stopping off."""
    shapes = ["u_shape", "l_shape", "brace", "hexagon", "washer", "square"]
    parts = [
        make_part(
            shapes[(i + j) % len(shapes)] if rows > 5 else shapes[i],
            center_xy=(110 + 210 * i, 110 + 185 * j),
            size_px=120,
            angle_rad=0.3 * i,
        )
        for i in range(columns)
        for j in range(rows)
    ]
    size_hw = (960, 1280) if (columns, rows) == (6, 5) else (110 + 185 * rows, 110 + 210 * columns)
    return np.ascontiguousarray(render_scene(parts, size_hw=size_hw).image)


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


def test_waiting_for_a_replica_takes_from_the_query_timeout(tmp_path: Path) -> None:
    """A replica that appears late into a query's timeout and never answers: the query
    gives up when its one timeout is over, not that timeout after the replica came (it
    took 2x the timeout before, in both clients)."""
    timeout_s, late_s = 3.0, 2.0
    router = start_router()
    silents: list[_SilentReplica] = []

    def ask(plan: Callable[[], object]) -> tuple[object, float]:
        t0 = time.monotonic()
        timer = threading.Timer(
            late_s, lambda: silents.append(_SilentReplica(router.endpoint, "svc-late"))
        )
        timer.start()
        try:
            plan()
        except QuadgraspError as exc:
            return exc, time.monotonic() - t0
        finally:
            timer.join()
        raise AssertionError("the silent replica answered")

    async def ask_async() -> tuple[object, float]:
        async with AsyncGraspClient(connect=[router.endpoint], timeout_s=timeout_s) as client:
            t0 = time.monotonic()
            timer = threading.Timer(
                late_s, lambda: silents.append(_SilentReplica(router.endpoint, "svc-late-2"))
            )
            timer.start()
            try:
                await client.plan("cam0")
            except QuadgraspError as exc:
                return exc, time.monotonic() - t0
            finally:
                timer.join()
        raise AssertionError("the silent replica answered")

    try:
        with GraspClient(connect=[router.endpoint], timeout_s=timeout_s) as client:
            sync = ask(lambda: client.plan("cam0"))
        for s in silents:
            s.close()
        silents.clear()
        asynchronous = asyncio.run(ask_async())
    finally:
        for s in silents:
            s.close()
        router.stop()
    for failure, elapsed in (sync, asynchronous):
        assert isinstance(failure, GraspTimeout), failure
        # The whole timeout, with room for a slow machine; 2x would be late_s + timeout_s.
        assert elapsed < timeout_s + 0.8 * late_s, (failure, elapsed)


@pytest.mark.parametrize("bad", [0, -1, float("nan"), float("inf"), True])
def test_a_call_timeout_is_checked_like_the_constructor_s(bad: float) -> None:
    router = start_router()
    message = "timeout_s must be a finite number of seconds > 0"
    try:
        with GraspClient(connect=[router.endpoint], timeout_s=1.0) as client:
            with pytest.raises(QuadgraspError, match=message):
                client.plan("cam0", timeout_s=bad)
            with pytest.raises(QuadgraspError, match=message):
                client.health("svc-a", timeout_s=bad)
            with pytest.raises(QuadgraspError, match=message):
                client.wait_for_service(bad)

        async def run() -> None:
            async with AsyncGraspClient(connect=[router.endpoint], timeout_s=1.0) as client:
                with pytest.raises(QuadgraspError, match=message):
                    await client.plan("cam0", timeout_s=bad)
                with pytest.raises(QuadgraspError, match=message):
                    await client.health("svc-a", timeout_s=bad)
                with pytest.raises(QuadgraspError, match=message):
                    await client.wait_for_service(bad)

        asyncio.run(run())
    finally:
        router.stop()
