"""Writers for the recorder-process tests: imported by module path in the recorder process."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from service.sinks.base import PlanBundle


def digest(bundle: PlanBundle) -> dict[str, object]:
    """What a test compares between the bundle it sent and the one the recorder got."""
    image = bundle.context.image
    return {
        "sequence": bundle.context.sequence,
        "log_line": None if bundle.log_line is None else list(bundle.log_line),
        "image_sum": None if image is None else int(image.astype(np.int64).sum()),
        "windows": [lv.windows_xyxy.round(6).tolist() for lv in bundle.levels],
        "p1": [np.nan_to_num(b.p1, nan=-1.0).round(6).tolist() for b in bundle.candidates],
        "cost": [np.nan_to_num(b.cost, nan=-1.0).round(9).tolist() for b in bundle.candidates],
        "reason": [b.reason.tolist() for b in bundle.candidates],
    }


class DigestWriter:
    """One JSON line per bundle: its :func:`digest`."""

    def __init__(self, path: str, delay_s: float = 0.0) -> None:
        self.path = Path(path)
        self.delay_s = delay_s
        self.path.write_text("")

    def write(self, bundle: PlanBundle) -> None:
        """Append the bundle's digest (after ``delay_s``)."""
        time.sleep(self.delay_s)
        with self.path.open("a") as f:
            f.write(json.dumps(digest(bundle)) + "\n")

    def close(self) -> None:
        """Mark the end."""
        with self.path.open("a") as f:
            f.write('"closed"\n')


class BrokenWriter:
    """Fails on every bundle."""

    def write(self, bundle: PlanBundle) -> None:
        """Fail."""
        raise OSError("disk full")

    def close(self) -> None:
        """Nothing to close."""


class StreamWriter(DigestWriter):
    """A writer with no recording file (as Rerun streaming to a viewer): its spec has no
    ``path``; the digests, for the test to read, go to ``out``."""

    def __init__(self, out: str) -> None:
        super().__init__(out)
