"""Recording in a child process, so that writing never competes with planning for the GIL.

Encoding a plan for Rerun and MCAP is mostly Python work (protobuf messages, JSON, Arrow
batches) of the same order as planning itself. On a thread it would hold the GIL against the
planner; in a child process it runs on the other core.

The service's side pickles each bundle and writes it into a pipe to the recorder from the thread
that planned it, never blocking: what the pipe cannot take at once waits in a bounded backlog,
sent by the next submit or, every 20 ms while there is a backlog, by a drain thread; a full
backlog drops the bundle and counts it. (A ``multiprocessing.Queue`` was used first: its feeder
thread woke for every bundle, and that ping-pong between the planning thread and the feeder,
each moved between the two cores, cost the planning thread ~3 ms of CPU per plan of the demo
tray, more than the bundle's pickling; measured in bench/logging.py.)
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import importlib
import logging
import multiprocessing as mp
import os
import pickle
import select
import signal
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.sinks.base import PlanBundle, Writer, close_all, write_all
from service.sinks.disk import DiskGuard

_log = logging.getLogger("service.sinks.process")


@dataclass(frozen=True)
class WriterSpec:
    """How to build a writer in the child: ``module:Class`` and its keyword arguments."""

    target: str
    kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def file(self) -> Path | None:
        """The file the writer records to (None: it writes no file)."""
        path = self.kwargs.get("path")
        return None if path is None else Path(path)

    def build(self) -> Writer:
        """Import and construct the writer."""
        module, _, name = self.target.partition(":")
        cls = getattr(importlib.import_module(module), name)
        writer: Writer = cls(**self.kwargs)
        return writer


# Each bundle goes down the pipe as an 8-byte length, then its pickle; length 0 ends the stream.
_HEADER = struct.Struct("!Q")
# The pipe's capacity asked for (Linux's default unprivileged maximum): two demo-tray bundles.
_PIPE_BYTES = 1 << 20
# While bundles wait for room in the pipe, how often the drain thread tops it up (s): 1 MiB
# every 20 ms is ~90 demo-tray bundles a second, more than the writers take.
_DRAIN_PERIOD_S = 0.02
# How often the recorder checks that the service is still there while the pipe is quiet.
_PARENT_CHECK_S = 1.0


def _read_exactly(fd: int, n: int) -> bytes | None:
    """``n`` bytes from ``fd``; None if the writer closed (or died) first."""
    chunks, got = [], 0
    while got < n:
        chunk = os.read(fd, min(n - got, _PIPE_BYTES))
        if not chunk:
            return None
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def _child(
    specs: list[WriterSpec],
    pipe: Any,
    written: Any,
    failures: Any,
    skipped: Any,
    min_free_bytes: int,
) -> None:
    """The recorder process: build the writers, write bundles until told to stop (or until
    the service is gone), leaving a file writer out while its disk is nearly full."""
    # Ctrl-C in a terminal, and systemd's SIGTERM on stop (KillMode=control-group), reach the
    # whole process group; the parent drains and stops us (killed by SIGTERM, the recorder
    # left its files without their footers).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # Recording must not slow the answers: on a busy machine the planners get the CPU first,
    # and the recorder catches up when there is time (or its bounded backlog drops, counted).
    # SCHED_IDLE runs it only on a core nothing else wants (nice 10 still took ~10% of the
    # planner's core, measured); nice 10 where that policy is missing. Threads the writers
    # start (rerun's) inherit it.
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        os.nice(10)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s %(message)s")
    writers = []
    guards: list[DiskGuard | None] = []
    for spec in specs:
        try:
            writer = spec.build()
            file = spec.file
            guard = None if file is None else DiskGuard(file, min_free_bytes=min_free_bytes)
            writers.append(writer)
            guards.append(guard)
        except Exception:
            _log.warning("cannot open sink %s; recording without it", spec.target, exc_info=True)
            with failures.get_lock():
                failures.value += 1
    # The service's pid as multiprocessing recorded it: getppid() would already name init if
    # the service died while this process was starting.
    owner = mp.parent_process()
    parent = owner.pid if owner is not None and owner.pid is not None else os.getppid()
    fd = pipe.fileno()
    failing: dict[int, int] = {}
    while True:
        ready, _, _ = select.select([fd], [], [], _PARENT_CHECK_S)
        if not ready:
            if os.getppid() != parent:  # the service died (kill -9): finish the files, leave
                _log.warning("service process gone; closing the recordings")
                break
            continue
        header = _read_exactly(fd, _HEADER.size)
        if header is None:  # the write end closed without the end mark: the service died
            _log.warning("service process gone; closing the recordings")
            break
        (size,) = _HEADER.unpack(header)
        if size == 0:
            break
        payload = _read_exactly(fd, size)
        if payload is None:
            _log.warning("service process gone mid-bundle; closing the recordings")
            break
        try:
            bundle = pickle.loads(payload)
        except Exception:  # e.g. a class the recorder cannot import: this bundle alone
            _log.warning("a recorded plan could not be unpickled; skipped", exc_info=True)
            failed = len(writers)
        else:
            skip = {i for i, g in enumerate(guards) if g is not None and not g.allows()}
            failed = write_all(writers, bundle, failing=failing, skip=skip)
            if skip:
                with skipped.get_lock():
                    skipped.value += len(skip)
        with failures.get_lock():
            failures.value += failed
        with written.get_lock():
            written.value += 1
    close_all(writers)


class ProcessSinkHub:
    """Fans plan bundles out to writers in a child process, behind a bounded backlog.

    Parameters
    ----------
    specs : list of WriterSpec
    queue_depth : int
        Bundles waiting for the recorder (beyond what its pipe holds) before new ones are
        dropped (and counted).
    min_free_bytes : int
        A file writer is left out (counted) while its folder has less free space than this
        (0: never; see :mod:`service.sinks.disk`).
    """

    def __init__(
        self, specs: list[WriterSpec], *, queue_depth: int = 64, min_free_bytes: int = 0
    ) -> None:
        ctx = mp.get_context("spawn")  # never fork a process that runs Zenoh and OpenCV threads
        reader, writer = ctx.Pipe(duplex=False)
        self._conn = writer
        self._fd = writer.fileno()
        # A lower system limit, or not Linux: the default capacity (64 KiB) does too.
        with contextlib.suppress(OSError, AttributeError):
            fcntl.fcntl(self._fd, fcntl.F_SETPIPE_SZ, _PIPE_BYTES)
        os.set_blocking(self._fd, False)
        self._depth = queue_depth
        # Framed bundles not yet (wholly) in the pipe; the first may be partly written.
        self._backlog: collections.deque[memoryview] = collections.deque()
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._closed = False
        self.dropped = 0
        # The recorder was found gone (a write failed); logged once, outside the lock (the
        # log handler that records WARNING lines submits to this hub).
        self._gone = False
        self._gone_logged = False
        self._written = ctx.Value("q", 0)
        self._failures = ctx.Value("q", 0)
        self._skipped = ctx.Value("q", 0)
        self._proc = ctx.Process(
            target=_child,
            name="quadgrasp-recorder",
            args=(specs, reader, self._written, self._failures, self._skipped, min_free_bytes),
            daemon=True,
        )
        self._proc.start()
        reader.close()  # the child has its own copy; ours would keep the pipe open
        self._drain = threading.Thread(target=self._drain_loop, name="recorder-pipe", daemon=True)
        self._drain.start()

    def submit(self, bundle: PlanBundle) -> bool:
        """Queue a bundle for writing; False (and counted as dropped) when the backlog is full
        or the bundle cannot be pickled (logged: a recording never fails a plan)."""
        # Checked before pickling too, so that a full backlog costs no pickle.
        with self._lock:
            if not self._admits_locked():
                return False
        try:
            payload = pickle.dumps(bundle, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:
            _log.warning("a plan could not be pickled for the recorder", exc_info=True)
            with self._lock:
                self.dropped += 1
            return False
        with self._lock:
            if not self._admits_locked():
                return False
            was_idle = not self._backlog
            self._backlog.append(memoryview(_HEADER.pack(len(payload)) + payload))
            self._flush_locked()
            if self._backlog and was_idle:
                self._wake.notify()  # a backlog begins: the drain thread keeps an eye on it
            report = self._gone and not self._gone_logged
            self._gone_logged |= report
        if report:
            _log.error(
                "the recorder process is gone (exit code %s): plans are no longer recorded "
                "(counted in recording.dropped) until the service restarts",
                self._proc.exitcode,
            )
        return True

    def _admits_locked(self) -> bool:
        """Whether one more bundle may wait for the recorder; if not, it is counted dropped
        (the lock is held)."""
        if self._closed or len(self._backlog) >= self._depth:
            self.dropped += 1
            return False
        return True

    def _flush_locked(self) -> None:
        """Write what the pipe takes now, without blocking (the lock is held)."""
        while self._backlog:
            head = self._backlog[0]
            try:
                n = os.write(self._fd, head)
            except BlockingIOError:
                return
            except OSError:  # the recorder is gone: what waits can never be written
                self.dropped += len(self._backlog)
                self._backlog.clear()
                self._gone = True
                return
            if n < len(head):
                self._backlog[0] = head[n:]
                return
            self._backlog.popleft()

    def _drain_loop(self) -> None:
        """While there is a backlog, top the pipe up every ``_DRAIN_PERIOD_S`` (idle otherwise).

        Not each time the pipe has room: a thread woken for every chunk the recorder reads
        would ping-pong with the planning threads as the queue's feeder thread did, and while
        plans keep coming their submits top the pipe up anyway.
        """
        with self._lock:
            while not self._closed:
                if not self._backlog:
                    self._wake.wait()
                    continue
                self._wake.wait(_DRAIN_PERIOD_S)
                self._flush_locked()

    def stats(self) -> dict[str, int]:
        """Written, dropped and failed writes, writes left out for want of disk space, and
        the bundles waiting for the recorder."""
        with self._lock:
            dropped, queued = self.dropped, len(self._backlog)
        return {
            "written": int(self._written.value),
            "dropped": dropped,
            "failures": int(self._failures.value),
            "skipped_low_disk": int(self._skipped.value),
            "queued": queued,
        }

    def close(self, timeout_s: float = 30.0) -> None:
        """Write what is queued, close the writers, end the child."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._wake.notify()
            self._backlog.append(memoryview(_HEADER.pack(0)))  # the end mark
            self._flush_locked()
        deadline = time.monotonic() + timeout_s
        while self._proc.is_alive() and time.monotonic() < deadline:
            with self._lock:
                if not self._backlog:
                    break
            # The recorder reads as it writes: wait for room, then write more.
            select.select([], [self._fd], [], 0.1)
            with self._lock:
                self._flush_locked()
        with self._lock:
            stuck = len(self._backlog)
            self.dropped += max(stuck - 1, 0)  # the end mark is no bundle
            self._backlog.clear()
        if stuck:  # logged outside the lock: a log handler may record through this hub
            _log.warning("recorder backlog stuck; stopping the recorder")
        self._drain.join(timeout=5)
        self._conn.close()
        self._proc.join(timeout=timeout_s)
        if self._proc.is_alive():
            _log.warning("recorder did not finish in %.0f s; terminating it", timeout_s)
            self._proc.terminate()
            self._proc.join(timeout=5)
