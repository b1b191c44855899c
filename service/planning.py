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

Failures stay with the query that met them. A frame that cannot be handed over (no room in
``/dev/shm``, no file descriptor left, a job that does not pickle) is answered ``internal``
and its slot goes back to the pool; a query that finds no free slot within ``slot_wait_s``
(every planner busy or restarting) is answered ``busy``; a frame larger than
``max_frame_bytes`` is refused ``too_large`` before it takes a slot. Each slot's memory is
reserved when the block is made (``posix_fallocate``): a full ``/dev/shm`` (Docker gives a
container 64 MB unless told otherwise, docker/README.md) then fails that query instead of
killing the service with SIGBUS at the first write of an unbacked page.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import errno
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
from pathlib import Path
from typing import cast

import cv2

from service.config import ServiceConfig
from service.frames import StoredFrame
from service.handler import PlanJob, PlanOutcome, execute_plan
from service.sinks.disk import free_bytes

_log = logging.getLogger("service.planning")

DEPTH = 2
"""Jobs in flight per planner process: one planning, one waiting in its slot."""

SLOT_WAIT_S = 2.0
"""How long a query waits for a free slot before it is answered ``busy``: far longer than a
plan (a few ms), shorter than a client's default timeout (5 s), so that the client still has
time to ask another replica."""

_RAW = ("mono8", "bgr8", "rgb8")
_READY = b"ready"
_START_TIMEOUT_S = 120.0
_SHM_DIR = "/dev/shm"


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
    and SIGTERM are for the service, which stops the planners itself (after their jobs in
    flight); and no outliving the service."""
    cv2.setNumThreads(1)
    # A terminal's Ctrl-C, and systemd's SIGTERM on stop (KillMode=control-group), reach the
    # whole process group: a planner that died of it failed its jobs, and was restarted.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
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
    (None) or the pipe closes. Every job gets an answer, in order: the service pairs them."""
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
        reply = _answer(message, attached)
        try:
            conn.send_bytes(reply)
        except OSError:
            break


def _answer(message: _Message, attached: dict[int, SharedMemory]) -> bytes:
    """One job's outcome, pickled; a failure (even to reach the frame) is answered
    ``internal`` rather than ending the process. No view of the slot outlives this call."""
    try:
        outcome = _plan_in_slot(message, attached)
    except Exception as exc:  # a bug, or the slot could not be attached: answered as internal
        _log.exception("planner failed")
        outcome = PlanOutcome(None, ("internal", f"{type(exc).__name__}: {exc}"))
    try:
        return pickle.dumps(outcome, pickle.HIGHEST_PROTOCOL)
    except Exception as exc:  # e.g. a recording bundle that does not pickle
        _log.exception("planner outcome could not be pickled")
        failed = PlanOutcome(None, ("internal", f"the outcome could not be sent back: {exc}"))
        return pickle.dumps(failed, pickle.HIGHEST_PROTOCOL)


def _plan_in_slot(message: _Message, attached: dict[int, SharedMemory]) -> PlanOutcome:
    """Plan a job on the frame bytes in its slot (attached on first use, or again when the
    service replaced the slot's block by a larger one)."""
    shm = attached.get(message.slot)
    if shm is None or shm.name != message.slot_name:
        if shm is not None:  # the slot grew: a new block replaced this one
            del attached[message.slot]
            _detach(shm)
        shm = attached[message.slot] = SharedMemory(message.slot_name)
    view = _buffer(shm)[: message.size].toreadonly()
    info = message.job.frame.info
    # A raw frame is planned in place; PNG/JPEG bytes may be kept by the recording.
    data = view if info.encoding in _RAW else bytes(view)
    job = replace(message.job, frame=StoredFrame(cast(bytes, data), info))
    return execute_plan(
        job, config=message.config, record=message.record, sequence=message.sequence
    )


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


def _discard(shm: SharedMemory) -> None:
    """Unmap and remove a block of the service's; never raises (it is cleanup)."""
    _detach(shm)
    with contextlib.suppress(OSError):
        shm.unlink()


def _shm_free_bytes() -> int | None:
    """Free space of ``/dev/shm`` (None where there is none), for error messages."""
    try:
        return free_bytes(Path(_SHM_DIR))
    except OSError:
        return None


def _reserve(shm: SharedMemory) -> None:
    """Back every page of a new block now (``posix_fallocate`` on its descriptor).

    ``ftruncate`` alone only sets the size of a tmpfs file: its pages are taken at the first
    write, and a write that finds ``/dev/shm`` full is a SIGBUS, which kills the service.
    Reserving up front turns that into an ENOSPC here. Where there is no descriptor or no
    ``posix_fallocate`` (not Linux), nothing is reserved.
    """
    fd = getattr(shm, "_fd", -1)  # SharedMemory's own descriptor of the block (POSIX)
    if not isinstance(fd, int) or fd < 0 or not hasattr(os, "posix_fallocate"):
        return
    try:
        os.posix_fallocate(fd, 0, shm.size)
    except OSError as exc:
        if exc.errno in (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
            return  # a file system that cannot reserve: as before, nothing reserved
        raise


def _new_block(size: int) -> SharedMemory:
    """A new shared-memory block of ``size`` bytes, its memory reserved (see ``_reserve``).

    Raises
    ------
    OSError
        The block could not be made or reserved (ENOSPC: ``/dev/shm`` is full; EMFILE: no
        descriptor left); nothing is left behind. The message says how much room is left.
    """
    try:
        shm = SharedMemory(create=True, size=size)
    except OSError as exc:
        raise _shm_error(exc, size) from exc
    try:
        _reserve(shm)
    except OSError as exc:
        _discard(shm)
        raise _shm_error(exc, size) from exc
    except BaseException:
        _discard(shm)
        raise
    return shm


def _shm_error(exc: OSError, size: int) -> OSError:
    """``exc`` with what the operator needs to know: the size asked for and the room left."""
    free = _shm_free_bytes()
    hint = "" if free is None else f"; {_SHM_DIR} has {free / 2**20:.1f} MiB free"
    if exc.errno in (errno.ENOSPC, errno.ENOMEM):
        hint += " (a container's /dev/shm is 64 MB unless shm_size says otherwise)"
    return OSError(
        exc.errno, f"no shared memory for a frame slot of {size} bytes: {exc.strerror or exc}{hint}"
    )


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
    first; the process answers them in order).

    ``free`` and ``pending`` change under the pool's lock only, and every slot is in exactly
    one of them (or held by a ``run()`` between the two, under that lock).
    """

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
        """The slot's block, (re)made large enough for ``size`` bytes.

        Raises OSError when a new block cannot be made; the slot is then empty (made anew on
        its next use), never a closed block.
        """
        shm = self.slots[slot]
        if shm is not None and shm.buf is not None and shm.size >= size:
            return shm
        if shm is not None:
            # Out of the list first: if anything below fails, no closed block stays behind.
            self.slots[slot] = None
            _discard(shm)
        # Room to spare, so that slightly larger frames (a PNG) do not remake it.
        shm = _new_block(max(size + size // 4, 4096))
        self.slots[slot] = shm
        return shm

    def release(self) -> None:
        """Free the frame slots (the process is stopped)."""
        for i, shm in enumerate(self.slots):
            if shm is not None:
                self.slots[i] = None
                _discard(shm)


class PlannerPool:
    """``processes`` planner processes with ``depth`` jobs in flight each.

    A planner process that dies (a crash in native code) is replaced, and its jobs in flight
    are answered ``internal``. ``run()`` never waits more than ``slot_wait_s`` for a slot.

    Parameters
    ----------
    processes : int
        Planner processes (at least 1).
    depth : int
        Jobs in flight per process, each with its own frame slot.
    slot_wait_s : float
        How long a query may wait for a free slot before it is answered ``busy``.
    """

    def __init__(
        self, processes: int, *, depth: int = DEPTH, slot_wait_s: float = SLOT_WAIT_S
    ) -> None:
        if processes < 1 or depth < 1:
            raise ValueError(f"need processes >= 1 and depth >= 1, got {processes}, {depth}")
        if not slot_wait_s > 0:
            raise ValueError(f"need slot_wait_s > 0, got {slot_wait_s!r}")
        self.processes = processes
        self.depth = depth
        self.slot_wait_s = slot_wait_s
        self._cond = threading.Condition()
        self._closed = False
        self._planners = [_Planner(i, depth) for i in range(processes)]
        self.deaths = 0  # planner processes that died while the pool was open
        # One reader per planner: a replacement's reader takes the place of the dead one's.
        self._readers: dict[int, threading.Thread] = {}
        # Started by this (the service's main) thread: the parent-death signal follows the
        # thread that started a process, and the main thread lives longest. Replacements are
        # started by the keeper thread, which close() stops only after the planners.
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

    def stats(self) -> dict[str, int]:
        """For the health reply: processes configured, running now, and deaths so far (each
        replaced by a new process)."""
        with self._cond:
            running = sum(p.alive for p in self._planners)
            return {"processes": self.processes, "running": running, "deaths": self.deaths}

    @property
    def capacity(self) -> int:
        """How many jobs can be in flight at once (worker threads beyond it would wait)."""
        return self.processes * self.depth

    def run(
        self, job: PlanJob, *, config: ServiceConfig, record: bool, sequence: int
    ) -> PlanOutcome:
        """Plan a job in a planner process (blocking the calling worker thread until then).

        Parameters
        ----------
        job : PlanJob
            The prepared query and its frame.
        config : ServiceConfig
            The service's configuration (limits, service id), for ``execute_plan``.
        record : bool
            Whether to build the recording bundle.
        sequence : int
            The query's number, for the recording.

        Returns
        -------
        PlanOutcome
            The planner's outcome, or an error outcome: ``too_large`` (a frame over
            ``max_frame_bytes``), ``busy`` (no free slot within ``slot_wait_s``),
            ``internal`` (the frame could not be handed over, the planner died, the pool
            is closing). Never raises for those, and never waits for a slot unbounded.
        """
        data = job.frame.data
        if len(data) > config.max_frame_bytes:
            # decode_frame would refuse it too, but only after it had been copied into (and
            # grown) a slot: a query's own image can be as large as Zenoh lets it be.
            return PlanOutcome(
                None,
                ("too_large", f"frame is {len(data)} bytes; the limit is {config.max_frame_bytes}"),
            )
        deadline = time.monotonic() + self.slot_wait_s
        with self._cond:
            while True:
                if self._closed:
                    return PlanOutcome(None, ("internal", "the service is stopping; retry"))
                ready = [p for p in self._planners if p.alive and p.free]
                if ready:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    return self._no_slot()
                self._cond.wait(left)
            planner = min(ready, key=lambda p: len(p.pending))
            slot = planner.free.pop()
            try:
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
                payload = pickle.dumps(message, pickle.HIGHEST_PROTOCOL)
            except Exception as exc:
                # Nothing is in flight yet: the slot goes back (a slot lost per failure would
                # shrink the pool until every query waited for one that never comes back).
                planner.free.append(slot)
                self._cond.notify()
                if isinstance(exc, OSError):
                    _log.error("frame not handed to planner %d: %s", planner.index, exc)
                else:
                    _log.exception("frame not handed to planner %d", planner.index)
                return PlanOutcome(
                    None, ("internal", f"the frame could not be handed to a planner: {exc}")
                )
            pending = _Pending(slot)
            # Sent under the lock, so that the order of ``pending`` is the order of the pipe.
            assert planner.conn is not None
            try:
                planner.conn.send_bytes(payload)
            except OSError:
                planner.free.append(slot)  # it died: its reader will replace it
                self._cond.notify()
                return PlanOutcome(None, ("internal", "the planner process died; retry"))
            planner.pending.append(pending)
        pending.done.wait()
        assert pending.outcome is not None
        return pending.outcome

    def _no_slot(self) -> PlanOutcome:
        """The answer to a query that found no free slot in time (the lock is held)."""
        running = sum(p.alive for p in self._planners)
        in_flight = sum(len(p.pending) for p in self._planners)
        _log.warning(
            "no free planner slot for %.1f s: %d of %d planners running, %d jobs in flight",
            self.slot_wait_s,
            running,
            self.processes,
            in_flight,
        )
        return PlanOutcome(
            None,
            (
                "busy",
                f"no planner process was free for {self.slot_wait_s:g} s ({running} of "
                f"{self.processes} running, {in_flight} jobs in flight); retry later or on "
                "another replica",
            ),
        )

    def _watch(self, planner: _Planner) -> None:
        """Start the thread that reads a planner's outcomes (in place of its last one)."""
        old = self._readers.get(planner.index)
        if old is not None:
            old.join(timeout=5.0)  # it handed the planner over for restart: its last step
        reader = threading.Thread(
            target=self._read, args=(planner,), name=f"planner-reader-{planner.index}", daemon=True
        )
        self._readers[planner.index] = reader
        reader.start()

    def _read(self, planner: _Planner) -> None:
        """Hand each outcome to its job; when the process dies, fail its jobs, replace it."""
        conn, proc = planner.conn, planner.proc
        assert conn is not None
        try:
            while True:
                try:
                    raw = conn.recv_bytes()
                except (EOFError, OSError):
                    break
                outcome = _load_outcome(raw)
                with self._cond:
                    pending = planner.pending.popleft()
                    planner.free.append(pending.slot)
                    self._cond.notify()
                pending.settle(outcome)
        except Exception:  # e.g. an answer with no job: the pairing is lost, start afresh
            _log.exception("reading planner %d failed; stopping it", planner.index)
            if proc is not None:
                proc.kill()
        with self._cond:
            planner.alive = False
            lost = list(planner.pending)
            planner.pending.clear()
            planner.free = list(range(self.depth))
            closed = self._closed
            if not closed:
                self.deaths += 1
        for pending in lost:
            pending.settle(PlanOutcome(None, ("internal", "the planner process died; retry")))
        if not closed:
            _log.error("planner process %d died; starting a new one", planner.index)
            self._restarts.put(planner)

    def _keep(self) -> None:
        """Restart planner processes that died, until the pool closes.

        This thread starts every replacement, so a replacement's parent-death signal fires
        when this thread ends: close() ends it only after the planners have stopped.
        """
        while (planner := self._restarts.get()) is not None:
            if planner.proc is not None:
                planner.proc.join(timeout=5.0)
            if planner.conn is not None:
                planner.conn.close()
            while True:
                with self._cond:
                    if self._closed:
                        break
                try:
                    planner.start()
                except Exception:
                    _log.exception("planner process %d did not restart; retrying", planner.index)
                    time.sleep(1.0)
                    continue
                self._watch(planner)
                with self._cond:
                    closed = self._closed
                    self._cond.notify_all()
                if closed and planner.conn is not None:
                    # It came up while the pool was closing, maybe after close() asked the
                    # others to stop: ask it too (a second None is never read).
                    with contextlib.suppress(OSError):
                        planner.conn.send_bytes(pickle.dumps(None))
                break

    def close(self) -> None:
        """Stop the planner processes (after the jobs in flight) and free the frame slots."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        for planner in self._planners:
            if planner.conn is not None and planner.alive:
                with contextlib.suppress(OSError):
                    planner.conn.send_bytes(pickle.dumps(None))
        self._join_planners()
        # The keeper only now: the replacements it started die with it (parent-death signal),
        # and must first finish their jobs in flight like the others.
        restarts = getattr(self, "_restarts", None)
        if restarts is not None:
            restarts.put(None)
            self._keeper.join(timeout=10.0)
        self._join_planners()  # one the keeper finished starting meanwhile
        for reader in list(self._readers.values()):
            reader.join(timeout=5.0)
        for planner in self._planners:
            if planner.conn is not None:
                planner.conn.close()
            planner.release()

    def _join_planners(self) -> None:
        """Wait for each planner process to stop (killed if it does not within 10 s)."""
        for planner in self._planners:
            proc = planner.proc
            if proc is not None:
                proc.join(timeout=10.0)
                if proc.is_alive():
                    proc.kill()
                    proc.join(timeout=5.0)


def _load_outcome(raw: bytes) -> PlanOutcome:
    """An outcome from a planner's pipe; one that does not unpickle fails its job alone."""
    try:
        outcome = pickle.loads(raw)
    except Exception as exc:
        _log.exception("planner outcome could not be read")
        return PlanOutcome(None, ("internal", f"the planner's answer could not be read: {exc}"))
    if not isinstance(outcome, PlanOutcome):
        return PlanOutcome(None, ("internal", f"the planner answered {type(outcome).__name__}"))
    return outcome
