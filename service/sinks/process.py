"""Recording in a child process, so that writing never competes with planning for the GIL.

Encoding a plan for Rerun and MCAP is mostly Python work (protobuf messages, JSON, Arrow
batches) of the same order as planning itself. On a thread it would hold the GIL against the
planner; in a child process it runs on the other core. The service's side only pickles the
bundle into a bounded queue (a full queue drops the bundle and counts it).
"""

from __future__ import annotations

import importlib
import logging
import multiprocessing as mp
import os
import queue
import signal
import threading
from dataclasses import dataclass, field
from typing import Any

from service.sinks.base import BoundedQueueMixin, Writer, close_all, write_all

_log = logging.getLogger("service.sinks.process")


@dataclass(frozen=True)
class WriterSpec:
    """How to build a writer in the child: ``module:Class`` and its keyword arguments."""

    target: str
    kwargs: dict[str, Any] = field(default_factory=dict)

    def build(self) -> Writer:
        """Import and construct the writer."""
        module, _, name = self.target.partition(":")
        cls = getattr(importlib.import_module(module), name)
        writer: Writer = cls(**self.kwargs)
        return writer


def _child(specs: list[WriterSpec], jobs: Any, written: Any, failures: Any) -> None:
    """The recorder process: build the writers, write bundles until told to stop."""
    # Ctrl-C in a terminal reaches the whole process group; the parent drains and stops us.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Recording must not slow the answers: on a busy machine the planners get the CPU first,
    # and the recorder catches up when there is time (or its bounded queue drops, counted).
    os.nice(10)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s %(message)s")
    writers = []
    for spec in specs:
        try:
            writers.append(spec.build())
        except Exception:
            _log.warning("cannot open sink %s; recording without it", spec.target, exc_info=True)
            with failures.get_lock():
                failures.value += 1
    # The service's pid as multiprocessing recorded it: getppid() would already name init if
    # the service died while this process was starting.
    owner = mp.parent_process()
    parent = owner.pid if owner is not None and owner.pid is not None else os.getppid()
    while True:
        try:
            bundle = jobs.get(timeout=1.0)
        except queue.Empty:
            if os.getppid() != parent:  # the service died (kill -9): finish the files, leave
                _log.warning("service process gone; closing the recordings")
                break
            continue
        if bundle is None:
            break
        failed = write_all(writers, bundle)
        with failures.get_lock():
            failures.value += failed
        with written.get_lock():
            written.value += 1
    close_all(writers)


class ProcessSinkHub(BoundedQueueMixin):
    """Like :class:`~service.sinks.base.SinkHub`, with the writers in a child process.

    Parameters
    ----------
    specs : list of WriterSpec
    queue_depth : int
        Bundles waiting to be written before new ones are dropped (and counted).
    """

    def __init__(self, specs: list[WriterSpec], *, queue_depth: int = 64) -> None:
        ctx = mp.get_context("spawn")  # never fork a process that runs Zenoh and OpenCV threads
        self._queue = ctx.Queue(maxsize=queue_depth)
        self._written = ctx.Value("q", 0)
        self._failures = ctx.Value("q", 0)
        self._lock = threading.Lock()
        self.dropped = 0
        self._proc = ctx.Process(
            target=_child,
            name="quadgrasp-recorder",
            args=(specs, self._queue, self._written, self._failures),
            daemon=True,
        )
        self._proc.start()

    def stats(self) -> dict[str, int]:
        """Written, dropped and failed writes, and the queue length."""
        try:
            queued = self._queue.qsize()
        except NotImplementedError:  # some platforms lack sem_getvalue
            queued = -1
        with self._lock:
            dropped = self.dropped
        return {
            "written": int(self._written.value),
            "dropped": dropped,
            "failures": int(self._failures.value),
            "queued": queued,
        }

    def close(self, timeout_s: float = 30.0) -> None:
        """Write what is queued, close the writers, end the child."""
        try:
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            _log.warning("recorder queue stuck; stopping the recorder")
        self._proc.join(timeout=timeout_s)
        if self._proc.is_alive():
            _log.warning("recorder did not finish in %.0f s; terminating it", timeout_s)
            self._proc.terminate()
            self._proc.join(timeout=5)
        self._queue.close()
