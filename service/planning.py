"""Planning in a pool of processes, so that both cores plan (threads would share one GIL).

The worker threads prepare each query (parse, find the frame: no pixels touched) and hand
the job to a planner process, which decodes, plans and builds the reply; the frame bytes
travel once, in the job. Measured with bench/service.py (640x480 mono8, 2 cores): ~1.25x the
throughput of planner threads at 4 clients, and ~3 ms more per query at one client (the
frame's trip and the executor); so it is opt-in (``processes``), not the default.
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import logging
import multiprocessing as mp
import os
import signal
import threading
import time

import cv2

from service.config import ServiceConfig
from service.handler import PlanJob, PlanOutcome, execute_plan

_log = logging.getLogger("service.planning")


def _exit_with_parent(parent: int) -> None:
    """Leave when the service is gone (killed with -9, it cannot stop the pool itself)."""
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
    """In each planner process: one OpenCV thread (the pool is the parallelism); Ctrl-C is
    for the service, which stops the pool itself; and no outliving the service."""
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


def _ready() -> bool:
    """A warm-up job, long enough that each warm-up submit finds no idle planner and starts
    a new one: all planners are then started by the service's main thread (the parent-death
    signal follows the thread that started a process, and the main thread lives longest)."""
    time.sleep(0.3)
    return True


class PlannerPool:
    """``processes`` planner processes (spawned: never fork a process running Zenoh)."""

    def __init__(self, processes: int) -> None:
        self.processes = processes
        self._lock = threading.Lock()
        self._pool = self._start()
        # Warm up: imports and first-call costs are paid now, not by the first queries.
        for f in [self._pool.submit(_ready) for _ in range(processes)]:
            f.result()

    def _start(self) -> cf.ProcessPoolExecutor:
        """A new pool."""
        return cf.ProcessPoolExecutor(
            max_workers=self.processes,
            mp_context=mp.get_context("spawn"),
            initializer=_init_planner,
        )

    def run(
        self, job: PlanJob, *, config: ServiceConfig, record: bool, sequence: int
    ) -> PlanOutcome:
        """Plan a job in a planner process (blocking the calling worker thread).

        A planner process that dies (a crash in native code) is replaced, and the query
        answered ``internal``.
        """
        with self._lock:
            pool = self._pool
        try:
            return pool.submit(
                execute_plan, job, config=config, record=record, sequence=sequence
            ).result()
        except cf.process.BrokenProcessPool:
            _log.error("a planner process died; starting a new pool")
            with self._lock:
                if self._pool is pool:
                    self._pool = self._start()
            return PlanOutcome(None, ("internal", "the planner process died; retry"))

    def close(self) -> None:
        """Stop the planner processes (after the jobs in flight)."""
        self._pool.shutdown(wait=True, cancel_futures=True)
