"""Camera clocks far from the service's: said in the log, at most every few minutes a camera.

Recordings place each frame at its capture stamp (``stamp_ns``) and the plans at the service's
clock. A camera that stamps 0, or a clock years off, stretches the recording's timeline over
decades, with its frames squeezed at one end, far from the plans made on them, and nothing
said why. Frames are still taken and planned on: the stamp is the camera's to give.
"""

from __future__ import annotations

import logging
import threading
import time

_log = logging.getLogger("service.server")

MAX_SKEW_S = 300.0
"""A frame stamped farther than this from the service's clock is called out: far beyond what
unsynchronised clocks and transport delays give (seconds), short of the hours a wrong time
zone gives."""
SKEW_LOG_INTERVAL_S = 600.0
"""Per camera, one such line at most this often (a camera sends 30 frames a second)."""


class StampWatch:
    """Logs cameras whose frame stamps are more than :data:`MAX_SKEW_S` from this clock."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._logged_at: dict[str, float] = {}

    def check(self, camera: str, frame_id: int, stamp_ns: int) -> None:
        """Look at one received frame's stamp (called for every frame: a subtraction)."""
        skew_s = (stamp_ns - time.time_ns()) / 1e9
        if abs(skew_s) <= MAX_SKEW_S:
            return
        now = time.monotonic()
        with self._lock:
            if now - self._logged_at.get(camera, -SKEW_LOG_INTERVAL_S) < SKEW_LOG_INTERVAL_S:
                return
            self._logged_at[camera] = now
            if len(self._logged_at) > 1024:  # cameras come and go: keep the recent ones
                oldest = min(self._logged_at, key=self._logged_at.__getitem__)
                del self._logged_at[oldest]
        _log.warning(
            "frame stamps far off camera=%s frame_id=%d stamp_ns=%d: %s this machine's clock by "
            "%.0f s; recordings place frames at their stamps, far from the plans made on them "
            "(set the camera's clock, or its stamp_ns); logged at most every %.0f s a camera",
            camera,
            frame_id,
            stamp_ns,
            "ahead of" if skew_s > 0 else "behind",
            abs(skew_s),
            SKEW_LOG_INTERVAL_S,
        )
