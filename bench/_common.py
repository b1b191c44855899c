"""Helpers the benchmark scripts share: percentiles, the machine description, process memory.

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
from pathlib import Path
from typing import Any

import cv2
import numpy as np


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
