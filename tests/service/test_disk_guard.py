"""DiskGuard: a recording pauses below its free-space floor and resumes above it, saying so
once each time."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from service.sinks.disk import MIB, DiskGuard, free_bytes


def test_pauses_below_the_floor_and_resumes_once_space_is_freed(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    free = [100 * MIB]
    rec = tmp_path / "cell.mcap"
    guard = DiskGuard(rec, min_free_bytes=64 * MIB, free=lambda _: free[0])
    caplog.set_level(logging.WARNING, logger="service.sinks.disk")
    assert guard.allows()
    free[0] = 10 * MIB
    assert [guard.allows() for _ in range(5)] == [False] * 5
    free[0] = 64 * MIB
    assert guard.allows()
    assert guard.allows()
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 2
    assert messages[0].startswith(f"recording to {rec} paused: 10 MiB free there, ")
    assert "record_min_free_mib=64" in messages[0]
    assert messages[1] == f"recording to {rec} resumes: 64 MiB free there"


def test_a_floor_of_zero_never_checks(tmp_path: Path) -> None:
    def boom(_: Path) -> int:
        raise AssertionError("checked")

    assert DiskGuard(tmp_path / "a.rrd", min_free_bytes=0, free=boom).allows()


def test_a_folder_that_cannot_be_checked_is_left_to_the_writer(tmp_path: Path) -> None:
    guard = DiskGuard(tmp_path / "gone" / "a.rrd", min_free_bytes=1)
    assert guard.allows()
    assert not guard.paused


def test_free_bytes_reads_this_file_system(tmp_path: Path) -> None:
    assert free_bytes(tmp_path) > 0
