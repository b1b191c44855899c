"""Recording pauses before it fills the disk.

A file system that fills up breaks more than the recording: the service's own log, the
cell's other programs. And a writer cannot always tell: Rerun writes from its own thread and
reports nothing to the service when the disk is full. So before each item the recorder
checks the free space of every recording's folder (``os.statvfs``, a couple of microseconds),
and leaves that writer out while less than ``record_min_free_mib`` is free; it writes again
once space is freed. Both changes are logged once, and every item left out is counted (the
health reply's ``recording.skipped_low_disk``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path

_log = logging.getLogger("service.sinks.disk")

MIB = 1 << 20


def free_bytes(folder: Path) -> int:
    """Bytes an unprivileged writer may still use on ``folder``'s file system."""
    st = os.statvfs(folder)
    return st.f_bavail * st.f_frsize


class DiskGuard:
    """Whether the recording at ``path`` may be written to now.

    Parameters
    ----------
    path : Path
        The recording file (its folder's file system is checked).
    min_free_bytes : int
        Below this much free space, writing is paused (0: never).
    free : callable, optional
        Free bytes of a folder; :func:`free_bytes` by default (tests give another).
    """

    def __init__(
        self, path: Path, *, min_free_bytes: int, free: Callable[[Path], int] = free_bytes
    ) -> None:
        self.path = path
        self.min_free_bytes = min_free_bytes
        self._free = free
        self.paused = False

    def allows(self) -> bool:
        """True when there is room (checked now); logs when writing pauses and resumes."""
        if self.min_free_bytes <= 0:
            return True
        try:
            left = self._free(self.path.parent)
        except OSError:
            # The folder went away, say: the writer itself will fail and say why.
            return True
        low = left < self.min_free_bytes
        if low and not self.paused:
            _log.warning(
                "recording to %s paused: %.0f MiB free there, below record_min_free_mib=%d; "
                "plans are not recorded to it (counted in recording.skipped_low_disk) until "
                "space is freed",
                self.path,
                left / MIB,
                self.min_free_bytes // MIB,
            )
        elif not low and self.paused:
            _log.warning("recording to %s resumes: %.0f MiB free there", self.path, left / MIB)
        self.paused = low
        return not low
