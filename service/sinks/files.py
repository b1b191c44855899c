"""The files of a rotated recording: their names, and how many of them are kept."""

from __future__ import annotations

import logging
from pathlib import Path

_log = logging.getLogger("service.sinks")


def rotated_path(path: Path, index: int, *, default_suffix: str = "") -> Path:
    """The index-th file of a rotated recording: ``path`` itself, then ``name-0001.ext``,
    ``name-0002.ext``, ... (``default_suffix`` when ``path`` has none)."""
    if index == 0:
        return path
    return path.with_name(f"{path.stem}-{index:04d}{path.suffix or default_suffix}")


def drop_oldest(files: list[Path], *, keep: int) -> list[Path]:
    """Delete the files of ``files`` (oldest first, the one being written last) but that one
    and the ``keep`` before it (0: keep every file), those not deleted already; the ones
    deleted now. (The finished files kept are the recent history, never less than ``keep``
    whole files of it, however recently the current file was started.)

    A file that cannot be deleted is logged and left: recording goes on.
    """
    if keep <= 0:
        return []
    deleted = []
    for old in files[: -(keep + 1)]:
        try:
            old.unlink()
        except FileNotFoundError:
            continue  # deleted at an earlier rotation (or by someone else)
        except OSError as exc:
            _log.warning("cannot delete the old recording file %s: %s", old, exc)
            continue
        _log.info("deleted the old recording file %s (keeping the newest %d finished)", old, keep)
        deleted.append(old)
    return deleted
