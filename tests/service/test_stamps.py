"""StampWatch: frame stamps far from the service's clock are logged, rarely."""

from __future__ import annotations

import logging
import time

import pytest

from service import stamps
from service.stamps import MAX_SKEW_S, StampWatch


def _messages(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if "frame stamps far off" in r.getMessage()]


def test_far_stamps_are_logged_once_per_camera_and_interval(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    caplog.set_level(logging.WARNING, logger="service.server")
    watch = StampWatch()
    now = time.time_ns()
    watch.check("cam0", 1, now)  # on time
    watch.check("cam0", 2, now - int((MAX_SKEW_S - 5) * 1e9))  # within the tolerance
    assert _messages(caplog) == []
    for k in range(5):
        watch.check("cam0", 10 + k, 0)
    watch.check("cam1", 3, now + 3600 * 10**9)
    got = _messages(caplog)
    assert len(got) == 2
    assert got[0].startswith("frame stamps far off camera=cam0 frame_id=10 stamp_ns=0: behind")
    assert "camera=cam1 frame_id=3" in got[1]
    assert "ahead of this machine's clock by 3600 s" in got[1]
    # Once the interval has passed, the camera is called out again.
    monkeypatch.setattr(stamps, "SKEW_LOG_INTERVAL_S", 0.0)
    watch.check("cam0", 20, 0)
    assert len(_messages(caplog)) == 3
