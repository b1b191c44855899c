"""The planner-process pool under failures: every query gets an answer, none hangs.

Failures are injected into the pool's own code (the block maker, the slot bookkeeping, a job
that does not pickle), never into multiprocessing or the OS. Each call runs in a thread
joined with a generous timeout: a hang check, not a timing assertion.
"""

from __future__ import annotations

import errno
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
from quadgrasp_client.protocol import FrameInfo, PlanRequest

from planner_core.result import strip_timing
from planner_core.scenes import demo_scene
from service import planning
from service.config import ServiceConfig
from service.frames import FrameStore, StoredFrame
from service.handler import PlanJob, PlanOutcome, execute_plan, prepare_plan
from service.planning import PlannerPool

HANG_S = 30.0  # a call still running after this has hung
CONFIG = ServiceConfig(service_id="svc-planning-test")
IMAGE = np.ascontiguousarray(demo_scene("ellipse").image)


def job_for(image: np.ndarray, config: ServiceConfig = CONFIG) -> PlanJob:
    """A prepared plan job on ``image`` (mono8), as the service's worker threads make them."""
    store = FrameStore(2)
    h, w = image.shape
    store.put("cam0", StoredFrame(image.tobytes(), FrameInfo("mono8", 0, 1, width=w, height=h)))
    request = PlanRequest(camera="cam0", request_id="r-1").to_json()
    return prepare_plan(request, None, store=store, config=config)


def call(pool: PlannerPool, job: PlanJob, config: ServiceConfig = CONFIG) -> PlanOutcome:
    """``pool.run(job)`` in a thread; fails the test if it has not returned within HANG_S."""
    box: list[PlanOutcome | BaseException] = []

    def target() -> None:
        try:
            box.append(pool.run(job, config=config, record=False, sequence=0))
        except BaseException as exc:  # reported below, not lost in the thread
            box.append(exc)

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(HANG_S)
    assert not thread.is_alive(), "PlannerPool.run hung"
    (result,) = box
    if isinstance(result, BaseException):
        raise AssertionError(f"PlannerPool.run raised {result!r}") from result
    return result


def assert_answers(pool: PlannerPool, job: PlanJob, times: int = 3) -> None:
    """The pool plans ``job`` as this process does, ``times`` in a row."""
    want = strip_timing(execute_plan(job, config=CONFIG).reply)
    for _ in range(times):
        outcome = call(pool, job)
        assert outcome.error is None, outcome.error
        assert strip_timing(outcome.reply) == want


def assert_slots_intact(pool: PlannerPool) -> None:
    """Every slot free again, and none a closed block."""
    for planner in pool._planners:
        with pool._cond:
            assert sorted(planner.free) == list(range(pool.depth)), planner.free
            assert all(s is None or s.buf is not None for s in planner.slots)


@pytest.fixture
def pool() -> Iterator[PlannerPool]:
    """One planner process, two slots (the reviewer's case)."""
    pool = PlannerPool(1, depth=2)
    yield pool
    pool.close()


def failing_reservations(monkeypatch: pytest.MonkeyPatch, count: int) -> list[str]:
    """The next ``count`` blocks made fail as on a full /dev/shm; their names are returned."""
    failed: list[str] = []
    real = planning._reserve

    def reserve(shm: Any) -> None:
        if len(failed) < count:
            failed.append(shm.name)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(shm)

    monkeypatch.setattr(planning, "_reserve", reserve)
    return failed


def test_the_pool_plans_like_this_process(pool: PlannerPool) -> None:
    assert_answers(pool, job_for(IMAGE))


def test_a_new_block_has_its_memory_reserved() -> None:
    """posix_fallocate backs every page: a full /dev/shm fails here, not as SIGBUS later."""
    size = 3 * 2**20
    shm = planning._new_block(size)
    try:
        blocks = os.fstat(shm._fd).st_blocks  # type: ignore[attr-defined]
        assert blocks * 512 >= size
    finally:
        shm.close()
        shm.unlink()


def test_full_shared_memory_fails_those_queries_and_the_pool_goes_on(
    pool: PlannerPool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """More failures than slots (each used to leak its slot, then run() waited forever)."""
    job = job_for(IMAGE)
    failed = failing_reservations(monkeypatch, count=pool.depth + 1)
    for _ in range(pool.depth + 1):
        outcome = call(pool, job)
        assert outcome.error is not None
        code, message = outcome.error
        assert code == "internal"
        assert "no shared memory for a frame slot" in message, message
        assert "MiB free" in message, message
        assert "shm_size" in message, message
    assert len(failed) == pool.depth + 1
    # The blocks that could not be reserved were removed, not left in /dev/shm.
    assert not any(Path("/dev/shm", name).exists() for name in failed)
    assert_slots_intact(pool)
    assert_answers(pool, job)


def test_a_slot_that_fails_to_grow_is_made_anew(
    pool: PlannerPool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Growing a slot unlinks its block first: a failure then must leave no closed block
    behind (the next query would fail on it), only an empty slot made again on next use."""
    small, large = job_for(IMAGE), job_for(np.ascontiguousarray(np.tile(IMAGE, (2, 2))))
    assert_answers(pool, small, times=1)
    failing_reservations(monkeypatch, count=1)
    outcome = call(pool, large)
    assert outcome.error is not None
    assert outcome.error[0] == "internal", outcome.error
    assert_slots_intact(pool)
    assert None in pool._planners[0].slots  # the old block went, no new one came
    assert_answers(pool, large)
    assert_answers(pool, small)


def test_a_job_that_does_not_pickle_is_answered_internal(pool: PlannerPool) -> None:
    job = job_for(IMAGE)
    bad = replace(job, mapping=cast(Any, threading.Lock()))  # no lock pickles
    outcome = call(pool, bad)
    assert outcome.error is not None
    assert outcome.error[0] == "internal"
    assert "pickle" in outcome.error[1], outcome.error
    assert_slots_intact(pool)
    assert_answers(pool, job)


def test_a_frame_over_the_limit_takes_no_slot(pool: PlannerPool) -> None:
    """Refused before it is copied into shared memory (a query's own image is as large as
    Zenoh allows; decode_frame would only refuse it in the planner, after the copy)."""
    small_limit = replace(CONFIG, max_frame_bytes=IMAGE.size - 1)
    outcome = call(pool, job_for(IMAGE), small_limit)
    assert outcome.error is not None
    assert outcome.error[0] == "too_large", outcome.error
    assert pool._planners[0].slots == [None, None]  # no block was made for it
    assert_answers(pool, job_for(IMAGE))


def test_no_free_slot_is_answered_busy_within_the_wait(
    pool: PlannerPool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Slots held elsewhere (as a leak would hold them): busy after slot_wait_s, not a hang;
    a query still waiting when a slot comes back is planned."""
    planner = pool._planners[0]
    job = job_for(IMAGE)
    monkeypatch.setattr(pool, "slot_wait_s", 0.2)
    with pool._cond:
        held, planner.free = planner.free, []
    outcome = call(pool, job)
    assert outcome.error is not None
    assert outcome.error[0] == "busy", outcome.error
    assert "no planner process was free" in outcome.error[1]

    monkeypatch.setattr(pool, "slot_wait_s", HANG_S)
    box: list[PlanOutcome] = []
    waiter = threading.Thread(
        target=lambda: box.append(pool.run(job, config=CONFIG, record=False, sequence=0)),
        daemon=True,
    )
    waiter.start()
    with pool._cond:
        planner.free = held
        pool._cond.notify_all()
    waiter.join(HANG_S)
    assert not waiter.is_alive(), "a query waiting for a slot was not woken"
    assert box[0].error is None, box[0].error
    assert_slots_intact(pool)


def _wait_until(what: str, cond: Callable[[], bool]) -> None:
    deadline = time.monotonic() + HANG_S
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


def _answers(pool: PlannerPool, job: PlanJob) -> bool:
    return call(pool, job).error is None


def test_a_replacement_planner_finishes_its_jobs_at_close() -> None:
    """A planner killed twice is replaced twice, with one reader thread each time; and
    close() lets a replacement finish the job it is planning (its parent-death signal
    follows the keeper thread, which close() used to end first)."""
    pool = PlannerPool(1, depth=2)
    try:
        job = job_for(IMAGE)
        assert pool.stats() == {"processes": 1, "running": 1, "deaths": 0}
        for _ in range(2):
            planner = pool._planners[0]
            assert planner.proc is not None
            assert planner.proc.pid is not None
            dead = planner.proc.pid
            os.kill(dead, signal.SIGKILL)
            _wait_until(
                "a replacement planner",
                lambda: planner.proc is not None and planner.proc.pid != dead,  # noqa: B023
            )
            _wait_until("answers from the replacement", lambda: _answers(pool, job))
            assert list(pool._readers) == [0]
            assert pool._readers[0].is_alive()
        # The health reply shows what only the log said: the planners died and came back.
        assert pool.stats() == {"processes": 1, "running": 1, "deaths": 2}
        # A large frame: long enough a plan (tens of ms) to be in flight when close() runs.
        slow = job_for(np.ascontiguousarray(np.kron(IMAGE, np.ones((6, 6), np.uint8))))
        box: list[PlanOutcome] = []
        runner = threading.Thread(
            target=lambda: box.append(pool.run(slow, config=CONFIG, record=False, sequence=0)),
            daemon=True,
        )
        runner.start()
        _wait_until("the job in flight", lambda: bool(planner.pending) or bool(box))
    finally:
        pool.close()
    runner.join(HANG_S)
    assert not runner.is_alive()
    assert box[0].error is None, box[0].error
    assert planner.proc is not None
    assert not planner.proc.is_alive()
    assert not any(r.is_alive() for r in pool._readers.values())
