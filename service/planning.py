"""Planning in planner processes, so that both cores plan (threads would share one GIL).

The worker threads prepare each query (parse, find the frame: no pixel touched) and hand the
job to the planner process with the fewest jobs in flight. Each planner process has its own
pipe and ``depth`` shared-memory frame slots (``multiprocessing.shared_memory``): the frame's
bytes are copied once, into a free slot of that process, and the planner decodes them where
they are (a raw frame is planned as a read-only view of the slot); only the job's small
description goes down the pipe, and the outcome comes back up it. Two jobs in flight per
process keep a planner from idling between jobs (a plan that follows an idle pause took
~1 ms longer, measured), so the service runs at least ``processes * depth`` worker threads.

This replaced a ``concurrent.futures.ProcessPoolExecutor`` (one job in flight per worker
thread; the frame pickled through its pipe, its manager and feeder threads: ~0.9 ms of the
service's CPU a plan, against ~0.5 ms now). Measured with bench/soak.py (16 clients, a 30 Hz
camera, 2 cores, a plan of ~3.8 ms): 304 plans/s against 159 for one planning thread (1.9x),
where the executor gave 179 against 177. With a faster planner (~2.3 ms a plan) the gain is
1.2-1.3x: the machine is saturated, and what is left per query (Zenoh, the replies, the
clients on the same cores) is no longer small beside the plan.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import logging
import multiprocessing as mp
import multiprocessing.connection
import os
import pickle
import queue
import signal
import threading
import time
from dataclasses import dataclass, field, replace
from multiprocessing.process import BaseProcess
from multiprocessing.shared_memory import SharedMemory
from typing import cast

import cv2

from service.config import ServiceConfig
from service.frames import StoredFrame
from service.handler import PlanJob, PlanOutcome, execute_plan

_log = logging.getLogger("service.planning")

DEPTH = 2
"""Jobs in flight per planner process: one planning, one waiting in its slot."""

_RAW = ("mono8", "bgr8", "rgb8")
_READY = b"ready"
_START_TIMEOUT_S = 120.0


def _exit_with_parent(parent: int) -> None:
    """Leave when the service is gone (killed with -9, it cannot stop the planners itself)."""
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(0)


def _die_with_parent() -> None:
    """Ask Linux to kill this process when the thread that started it goes (prctl
    PR_SET_PDEATHSIG); a no-op elsewhere, where the parent polling still applies."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass


def _init_planner() -> None:
    """In each planner process: one OpenCV thread (the processes are the parallelism); Ctrl-C
    is for the service, which stops the planners itself; and no outliving the service."""
    cv2.setNumThreads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The service's pid as multiprocessing knows it (not getppid(): a planner that finishes
    # starting after the service died would already see its new parent there).
    owner = mp.parent_process()
    parent = owner.pid if owner is not None and owner.pid is not None else os.getppid()
    _die_with_parent()
    if os.getppid() != parent:  # the service is already gone
        os._exit(0)
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()


def warm_up() -> None:
    """Pay the planner's first-call costs before the first query does."""
    import numpy as np

    from planner_core import plan_grasp

    image = np.full((120, 160), 40, np.uint8)
    image[40:80, 50:110] = 200
    try:
        plan_grasp(image)
    except Exception:  # a warm-up that fails changes nothing: the queries will tell
        _log.debug("planner warm-up failed", exc_info=True)


@dataclass(frozen=True)
class _Message:
    """A job for a planner process: the job without its frame bytes (they are in ``slot``,
    ``size`` bytes long) and execute_plan's options."""

    job: PlanJob
    slot: int
    slot_name: str
    size: int
    config: ServiceConfig
    record: bool
    sequence: int


def _planner_main(conn: multiprocessing.connection.Connection) -> None:
    """A planner process: plan the jobs that come down the pipe, in order, until told to stop
    (None) or the pipe closes."""
    _init_planner()
    warm_up()
    attached: dict[int, SharedMemory] = {}
    conn.send_bytes(_READY)
    while True:
        try:
            message: _Message | None = pickle.loads(conn.recv_bytes())
        except (EOFError, OSError):
            break
        if message is None:
            break
        shm = attached.get(message.slot)
        if shm is None or shm.name != message.slot_name:
            if shm is not None:  # the slot grew: a new block replaced this one
                _detach(shm)
            shm = attached[message.slot] = SharedMemory(message.slot_name)
        view = _buffer(shm)[: message.size].toreadonly()
        info = message.job.frame.info
        # A raw frame is planned in place; PNG/JPEG bytes may be kept by the recording.
        data = view if info.encoding in _RAW else bytes(view)
        job = replace(message.job, frame=StoredFrame(cast(bytes, data), info))
        try:
            outcome = execute_plan(
                job, config=message.config, record=message.record, sequence=message.sequence
            )
        except Exception as exc:  # a bug: answered as internal by the service
            _log.exception("planner failed")
            outcome = PlanOutcome(None, ("internal", f"{type(exc).__name__}: {exc}"))
        reply = pickle.dumps(outcome, pickle.HIGHEST_PROTOCOL)
        del job, data, view, outcome  # no view of the slot outlives its job
        try:
            conn.send_bytes(reply)
        except OSError:
            break


def _buffer(shm: SharedMemory) -> memoryview:
    """A block's memory (typeshed allows None: a closed block)."""
    buf = shm.buf
    if buf is None:
        raise RuntimeError(f"shared memory block {shm.name} is closed")
    return buf


def _detach(shm: SharedMemory) -> None:
    """Unmap a block (still referenced views keep it mapped until they go)."""
    with contextlib.suppress(BufferError):
        shm.close()


@dataclass
class _Pending:
    """A job in flight: its slot, and its outcome once the planner answers."""

    slot: int
    done: threading.Event = field(default_factory=threading.Event)
    outcome: PlanOutcome | None = None

    def settle(self, outcome: PlanOutcome) -> None:
        self.outcome = outcome
        self.done.set()


class _Planner:
    """One planner process: its pipe, its frame slots, and its jobs in flight (oldest
    first; the process answers them in order)."""

    def __init__(self, index: int, depth: int) -> None:
        self.index = index
        self.slots: list[SharedMemory | None] = [None] * depth
        self.free = list(range(depth))
        self.pending: collections.deque[_Pending] = collections.deque()
        self.alive = False
        self.proc: BaseProcess | None = None
        self.conn: multiprocessing.connection.Connection | None = None

    def start(self) -> None:
        """Spawn the process (never fork a process running Zenoh) and wait until it is ready."""
        ctx = mp.get_context("spawn")
        ours, theirs = ctx.Pipe(duplex=True)
        proc = ctx.Process(
            target=_planner_main, args=(theirs,), name=f"planner-{self.index}", daemon=True
        )
        proc.start()
        theirs.close()
        try:
            ready = ours.poll(_START_TIMEOUT_S) and ours.recv_bytes() == _READY
        except (EOFError, OSError):  # it died while starting
            ready = False
        if not ready:
            proc.kill()
            proc.join(timeout=5.0)
            ours.close()
            raise RuntimeError(f"planner process {self.index} did not start")
        self.proc, self.conn, self.alive = proc, ours, True

    def slot_for(self, slot: int, size: int) -> SharedMemory:
        """The slot's block, (re)made large enough for ``size`` bytes."""
        shm = self.slots[slot]
        if shm is None or shm.size < size:
            if shm is not None:
                shm.close()
                shm.unlink()
            # Room to spare, so that slightly larger frames (a PNG) do not remake it.
            shm = SharedMemory(create=True, size=max(size + size // 4, 4096))
            self.slots[slot] = shm
        return shm

    def release(self) -> None:
        """Free the frame slots (the process is stopped)."""
        for i, shm in enumerate(self.slots):
            if shm is not None:
                shm.close()
                shm.unlink()
                self.slots[i] = None


class PlannerPool:
    """``processes`` planner processes with ``depth`` jobs in flight each.

    A planner process that dies (a crash in native code) is replaced, and its jobs in flight
    are answered ``internal``.
    """

    def __init__(self, processes: int, *, depth: int = DEPTH) -> None:
        if processes < 1 or depth < 1:
            raise ValueError(f"need processes >= 1 and depth >= 1, got {processes}, {depth}")
        self.processes = processes
        self.depth = depth
        self._cond = threading.Condition()
        self._closed = False
        self._planners = [_Planner(i, depth) for i in range(processes)]
        self._readers: list[threading.Thread] = []
        # Started by this (the service's main) thread: the parent-death signal follows the
        # thread that started a process, and the main thread lives longest. Replacements are
        # started by the keeper thread, which lives as long as the pool.
        try:
            for planner in self._planners:
                planner.start()
                self._watch(planner)
        except BaseException:
            self.close()
            raise
        self._restarts: queue.Queue[_Planner | None] = queue.Queue()
        self._keeper = threading.Thread(target=self._keep, name="planner-keeper", daemon=True)
        self._keeper.start()

    @property
    def capacity(self) -> int:
        """How many jobs can be in flight at once (worker threads beyond it would wait)."""
        return self.processes * self.depth

    def run(
        self, job: PlanJob, *, config: ServiceConfig, record: bool, sequence: int
    ) -> PlanOutcome:
        """Plan a job in a planner process (blocking the calling worker thread until then)."""
        data = job.frame.data
        with self._cond:
            while True:
                if self._closed:
                    return PlanOutcome(None, ("internal", "the service is stopping; retry"))
                ready = [p for p in self._planners if p.alive and p.free]
                if ready:
                    break
                self._cond.wait()
            planner = min(ready, key=lambda p: len(p.pending))
            slot = planner.free.pop()
            shm = planner.slot_for(slot, len(data))
            _buffer(shm)[: len(data)] = data
            message = _Message(
                job=replace(job, frame=StoredFrame(b"", job.frame.info)),
                slot=slot,
                slot_name=shm.name,
                size=len(data),
                config=config,
                record=record,
                sequence=sequence,
            )
            pending = _Pending(slot)
            # Sent under the lock, so that the order of ``pending`` is the order of the pipe.
            assert planner.conn is not None
            try:
                planner.conn.send_bytes(pickle.dumps(message, pickle.HIGHEST_PROTOCOL))
            except OSError:
                planner.free.append(slot)  # it died: its reader will replace it
                return PlanOutcome(None, ("internal", "the planner process died; retry"))
            planner.pending.append(pending)
        pending.done.wait()
        assert pending.outcome is not None
        return pending.outcome

    def _watch(self, planner: _Planner) -> None:
        """Start the thread that reads a planner's outcomes."""
        reader = threading.Thread(
            target=self._read, args=(planner,), name=f"planner-reader-{planner.index}", daemon=True
        )
        self._readers.append(reader)
        reader.start()

    def _read(self, planner: _Planner) -> None:
        """Hand each outcome to its job; when the process dies, fail its jobs, replace it."""
        conn = planner.conn
        assert conn is not None
        while True:
            try:
                outcome: PlanOutcome = pickle.loads(conn.recv_bytes())
            except (EOFError, OSError):
                break
            with self._cond:
                pending = planner.pending.popleft()
                planner.free.append(pending.slot)
                self._cond.notify()
            pending.settle(outcome)
        with self._cond:
            planner.alive = False
            lost = list(planner.pending)
            planner.pending.clear()
            planner.free = list(range(self.depth))
            closed = self._closed
        for pending in lost:
            pending.settle(PlanOutcome(None, ("internal", "the planner process died; retry")))
        if not closed:
            _log.error("planner process %d died; starting a new one", planner.index)
            self._restarts.put(planner)

    def _keep(self) -> None:
        """Restart planner processes that died, until the pool closes."""
        while (planner := self._restarts.get()) is not None:
            if planner.proc is not None:
                planner.proc.join(timeout=5.0)
            if planner.conn is not None:
                planner.conn.close()
            while True:
                with self._cond:
                    if self._closed:
                        return
                try:
                    planner.start()
                    break
                except (RuntimeError, OSError):
                    _log.exception("planner process %d did not restart; retrying", planner.index)
                    time.sleep(1.0)
            with self._cond:
                self._cond.notify_all()
            self._watch(planner)

    def close(self) -> None:
        """Stop the planner processes (after the jobs in flight) and free the frame slots."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        restarts = getattr(self, "_restarts", None)
        if restarts is not None:
            restarts.put(None)
            self._keeper.join(timeout=10.0)
        for planner in self._planners:
            if planner.conn is not None and planner.alive:
                with contextlib.suppress(OSError):
                    planner.conn.send_bytes(pickle.dumps(None))
        for planner in self._planners:
            if planner.proc is not None:
                planner.proc.join(timeout=10.0)
                if planner.proc.is_alive():
                    planner.proc.kill()
                    planner.proc.join(timeout=5.0)
        for reader in self._readers:
            reader.join(timeout=5.0)
        for planner in self._planners:
            if planner.conn is not None:
                planner.conn.close()
            planner.release()
