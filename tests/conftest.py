"""Shared fixtures: a real grasp service process on a free loopback port."""

from __future__ import annotations

import collections
from collections.abc import Iterator
from pathlib import Path

import pytest

from service.process import ServiceProcess, free_port, start_service

__all__ = [
    "ServiceProcess",
    "free_port",
    "mcap_topic_counts",
    "rrd_rows",
    "service",
    "start_service_in",
]


def rrd_rows(path: Path) -> collections.Counter[str]:
    """Rows per entity path of an .rrd file, from rerun's own reader."""
    from rerun.chunk import RrdReader  # rerun is heavy: only the tests that read .rrd need it

    rows: collections.Counter[str] = collections.Counter()
    for chunk in RrdReader(path).stream():
        rows[str(chunk.entity_path)] += chunk.num_rows
    return rows


def mcap_topic_counts(path: Path) -> dict[str, int]:
    """Messages per topic of a finished .mcap file, from its summary (mcap's own reader)."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None, f"{path} has no summary"
    return {
        c.topic: summary.statistics.channel_message_counts.get(cid, 0)
        for cid, c in summary.channels.items()
    }


def start_service_in(
    tmp_path: Path, *args: str, service_id: str = "svc-test", cell: str = "cell0"
) -> ServiceProcess:
    """A service logging to ``tmp_path``."""
    return start_service(
        *args, service_id=service_id, cell=cell, log_path=tmp_path / f"{service_id}.log"
    )


@pytest.fixture
def service(tmp_path: Path) -> Iterator[ServiceProcess]:
    """A service with default settings."""
    svc = start_service_in(tmp_path)
    yield svc
    code = svc.stop()
    assert code == 0, svc.log()
