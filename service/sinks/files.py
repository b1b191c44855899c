"""The files of a rotated recording: their names, and how many of them are kept."""

from __future__ import annotations

import logging
from pathlib import Path

_log = logging.getLogger("service.sinks")

# The MCAP writer's suffix for the rotated files of a path that has none.
MCAP_SUFFIX = ".mcap"


def rotated_path(path: Path, index: int, *, default_suffix: str = "") -> Path:
    """The index-th file of a rotated recording: ``path`` itself, then ``name-0001.ext``,
    ``name-0002.ext``, ... (``default_suffix`` when ``path`` has none)."""
    if index == 0:
        return path
    return path.with_name(f"{path.stem}-{index:04d}{path.suffix or default_suffix}")


def drop_oldest(files: list[Path], *, keep: int) -> Path | None:
    """Called as each file of a recording opens (``files``: every one so far, oldest first,
    the new one last): delete the one that leaves ``keep`` finished files beside the new one
    (0: keep every file); the file deleted, if any. The finished files kept are the recent
    history, never less than ``keep`` whole files of it, however recently the current file
    was started.

    A file that cannot be deleted is logged and left: recording goes on.
    """
    if keep <= 0 or len(files) < keep + 2:
        return None
    old = files[-(keep + 2)]
    try:
        old.unlink()
    except FileNotFoundError:
        return None  # someone else deleted it
    except OSError as exc:
        _log.warning("cannot delete the old recording file %s: %s", old, exc)
        return None
    _log.info("deleted the old recording file %s (keeping the newest %d finished)", old, keep)
    return old
