"""Helpers the benchmark scripts share: percentiles, the machine description, process memory,
and the clients' tally of plan queries (busy replies retried after a back-off).

The scripts run as ``python bench/NAME.py``; each puts the repository root in place of its
own folder on ``sys.path`` (the folder would shadow the ``service`` package and the standard
library's ``logging``) and imports this module as ``bench._common``.
"""

from __future__ import annotations

import importlib.metadata
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from quadgrasp_client import (
    Busy,
    GraspTimeout,
    PlanReply,
    ProtocolError,
    QuadgraspError,
    ServiceError,
)


def pct(values: list[float], q: float) -> float:
    """The q-th percentile (0..100) by linear interpolation; NaN for no values."""
    if not values:
        return math.nan
    return float(np.percentile(np.asarray(values), q))


def summary(values: list[float]) -> dict[str, float | int]:
    """p50, p99, mean, min, max (ms) and the count."""
    if not values:
        return {
            "n": 0,
            "p50_ms": math.nan,
            "p99_ms": math.nan,
            "mean_ms": math.nan,
            "min_ms": math.nan,
            "max_ms": math.nan,
        }
    return {
        "n": len(values),
        "p50_ms": pct(values, 50),
        "p99_ms": pct(values, 99),
        "mean_ms": statistics.fmean(values),
        "min_ms": min(values),
        "max_ms": max(values),
    }


def median_ms(fn: Callable[[], object], repeats: int, *, warm_up: bool = True) -> float:
    """Median wall time of ``fn`` over ``repeats`` calls, ms (after one untimed call when
    ``warm_up``)."""
    if warm_up:
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def paired_median_ms(
    fns: Sequence[Callable[[], object]], repeats: int, *, block: int = 10
) -> list[float]:
    """Median wall time of each of ``fns`` over ``repeats`` calls, ms, timed in turns of
    ``block`` calls each (after one untimed call of each): the machine's speed drifts over
    seconds, and taking turns exposes every function to the same drift, so their ratio holds
    from run to run. Within a turn the calls are back to back, as for :func:`median_ms`."""
    for fn in fns:
        fn()
    times: list[list[float]] = [[] for _ in fns]
    while len(times[0]) < repeats:
        n = min(block, repeats - len(times[0]))
        for fn, out in zip(fns, times, strict=True):
            for _ in range(n):
                t0 = time.perf_counter()
                fn()
                out.append((time.perf_counter() - t0) * 1e3)
    return [statistics.median(t) for t in times]


def machine() -> dict[str, Any]:
    """Where this ran."""
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "eclipse_zenoh": importlib.metadata.version("eclipse-zenoh"),
    }


def load_average() -> list[float]:
    """The 1, 5 and 15 minute load averages (how busy the machine was around a run)."""
    return [round(x, 2) for x in os.getloadavg()]


# -- process memory ----------------------------------------------------------------------------


def rss_kib(pid: int) -> int | None:
    """A process's resident set (``VmRSS`` of ``/proc/PID/status``, KiB); None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return None  # a zombie has no VmRSS line


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (children, their children, ...), from ``/proc/*/stat``."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # The command name (field 2) is in parentheses and may hold spaces; ppid follows it.
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(entry.name))
    out: list[int] = []
    todo = [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return sorted(out)


def tree_rss(pid: int) -> dict[str, Any]:
    """The RSS (KiB) of a process alone and with all its descendants."""
    own = rss_kib(pid) or 0
    kids = {c: rss_kib(c) for c in descendants(pid)}
    kids_kib = {c: r for c, r in kids.items() if r is not None}
    return {
        "service_kib": own,
        "children_kib": {str(c): r for c, r in kids_kib.items()},
        "total_kib": own + sum(kids_kib.values()),
    }


def cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system) a process has used so far; None if it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    # utime and stime are fields 14 and 15 of stat(5); fields[0] here is field 3.
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def tree_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds of a process and of each of its descendants, by pid (as strings)."""
    out = {str(pid): cpu_s(pid) or 0.0}
    for child in descendants(pid):
        used = cpu_s(child)
        if used is not None:
            out[str(child)] = used
    return out


# -- client tallies ----------------------------------------------------------------------------

BUSY_BACKOFF_S = (0.002, 0.02)  # first and longest back-off after a busy reply (doubling)


_COUNTS = ("ok", "error", "busy", "lost", "mismatched", "other")


@dataclass
class Tally:
    """What one client thread's plan queries gave; each script reports the fields it uses."""

    ok: int = 0
    error: int = 0
    busy: int = 0
    lost: int = 0
    mismatched: int = 0
    other: int = 0
    mismatch_kinds: dict[str, int] = field(default_factory=dict)
    errors_by_code: dict[str, int] = field(default_factory=dict)
    by_service: dict[str, int] = field(default_factory=dict)
    latencies_ms: list[float] = field(default_factory=list)
    plan_ms: list[float] = field(default_factory=list)  # the service's timing_ms["plan"]
    samples: list[str] = field(default_factory=list)

    def note(self, text: str) -> None:
        """Keep a few failure texts for the report."""
        if len(self.samples) < 3:
            self.samples.append(text[:300])

    def mismatch(self, kind: str, text: str) -> None:
        """One reply for another request (``request_id``), frame or plan than asked."""
        self.mismatched += 1
        self.mismatch_kinds[kind] = self.mismatch_kinds.get(kind, 0) + 1
        self.note(f"mismatched ({kind}): {text}")

    def answered(self, reply: PlanReply, latency_ms: float) -> None:
        """One good reply, ``latency_ms`` after the query was first sent."""
        self.ok += 1
        self.by_service[reply.service_id] = self.by_service.get(reply.service_id, 0) + 1
        self.latencies_ms.append(latency_ms)
        self.plan_ms.append(reply.timing_ms.get("plan", math.nan))

    def counts(self) -> dict[str, int]:
        """The reply counts by outcome (ok, error, busy, lost, mismatched, other)."""
        return {name: getattr(self, name) for name in _COUNTS}

    @staticmethod
    def combined(tallies: Iterable[Tally]) -> Tally:
        """Every client's tally in one: counts summed, lists joined in client order."""
        out = Tally()
        for t in tallies:
            for name in _COUNTS:
                setattr(out, name, getattr(out, name) + getattr(t, name))
            for name in ("mismatch_kinds", "errors_by_code", "by_service"):
                merged: dict[str, int] = getattr(out, name)
                for k, v in getattr(t, name).items():
                    merged[k] = merged.get(k, 0) + v
            out.latencies_ms += t.latencies_ms
            out.plan_ms += t.plan_ms
            out.samples += t.samples
        return out


def ask(t: Tally, plan: Callable[[], PlanReply], *, retry_busy: bool = True) -> PlanReply | None:
    """Send one plan query (``plan()``) and count how it failed, if it did.

    Parameters
    ----------
    t : Tally
        Where a failure is counted (``lost``, ``mismatched``, ``error``, ``other``) and, with
        ``retry_busy``, each busy reply (``busy``).
    plan : callable
        Sends the query (e.g. ``lambda: client.plan("cam0")``); called again after a busy
        reply.
    retry_busy : bool
        Retry a busy reply after a back-off (``BUSY_BACKOFF_S``, doubling) rather than count
        it as an error with code ``busy``.

    Returns
    -------
    PlanReply or None
        The reply, not yet counted (the caller checks it, then calls ``t.answered``); None
        for a failure, already counted.
    """
    retried: tuple[type[Exception], ...] = (Busy,) if retry_busy else ()
    backoff = BUSY_BACKOFF_S[0]
    while True:
        try:
            return plan()
        except retried:
            t.busy += 1
            time.sleep(backoff)
            backoff = min(2 * backoff, BUSY_BACKOFF_S[1])
        except GraspTimeout as exc:
            t.lost += 1
            t.note(f"lost: {exc}")
            return None
        except ProtocolError as exc:  # raised by the client for a reply to another request
            t.mismatch("request_id", str(exc))
            return None
        except ServiceError as exc:
            t.error += 1
            t.errors_by_code[exc.code] = t.errors_by_code.get(exc.code, 0) + 1
            t.note(f"error: {exc}")
            return None
        except QuadgraspError as exc:
            t.other += 1
            t.note(f"other: {type(exc).__name__}: {exc}")
            return None
