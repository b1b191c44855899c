"""The recording sinks a service configuration asks for."""

from __future__ import annotations

import glob
import logging
import re
import tempfile
import time
from pathlib import Path

from service.config import ServiceConfig
from service.sinks.disk import MIB
from service.sinks.files import MCAP_SUFFIX
from service.sinks.process import ProcessSinkHub, WriterSpec

_log = logging.getLogger("service.sinks")

# MCAP chunks at most this large (each plan's chunk is also finished as the plan is written,
# so a crash loses at most that plan): a reader needs no more memory than one chunk.
MCAP_CHUNK_BYTES = 256 * 1024


def writer_specs(config: ServiceConfig) -> list[WriterSpec]:
    """The writers the configuration asks for (Rerun file and/or viewer, MCAP)."""
    specs = []
    if config.rrd is not None or config.rerun_connect is not None:
        specs.append(
            WriterSpec(
                "service.sinks.rerun_writer:RerunWriter",
                {
                    "path": None if config.rrd is None else config.rrd,
                    "connect_url": config.rerun_connect,
                    "keep_files": config.record_keep_files,
                },
            )
        )
    if config.mcap is not None:
        specs.append(
            WriterSpec(
                "service.sinks.mcap_writer:McapWriter",
                {
                    "path": config.mcap,
                    "chunk_size": MCAP_CHUNK_BYTES,
                    "keep_files": config.record_keep_files,
                },
            )
        )
    return specs


def session_files(path: Path, *, default_suffix: str = "") -> list[Path]:
    """The files of the recording at ``path``: itself, then its rotated ``name-0001.ext``,
    ``name-0002.ext``, ... ``name-10000.ext`` ... in order (those that exist;
    ``default_suffix`` is the writer's for a path without one, see
    :func:`~service.sinks.files.rotated_path`)."""
    stem, suffix = glob.escape(path.stem), path.suffix or default_suffix
    pattern = re.compile(rf"{re.escape(path.stem)}-(\d{{4,}}){re.escape(suffix)}")
    rotated = [
        (int(m.group(1)), p)
        for p in path.parent.glob(f"{stem}-[0-9]*{glob.escape(suffix)}")
        if (m := pattern.fullmatch(p.name))
    ]
    return [p for p in [path, *(p for _, p in sorted(rotated))] if p.exists()]


def keep_previous(path: Path, *, default_suffix: str = "") -> list[Path]:
    """Move the recording a previous run left at ``path`` (with its rotated files) aside, to
    ``name.<its time>.ext`` (``name.<its time>-0001.ext``, ...): a restarted service must not
    overwrite the session before it, often the one that shows why it stopped. The new names.
    """
    files = session_files(path, default_suffix=default_suffix)
    if not files:
        return []
    stamp = time.strftime("%Y%m%dT%H%M%S", time.localtime(files[0].stat().st_mtime))
    base, n = f"{path.stem}.{stamp}", 1
    while any(f.with_name(f.name.replace(path.stem, base, 1)).exists() for f in files):
        n += 1
        base = f"{path.stem}.{stamp}.{n}"
    moved = []
    for f in files:
        target = f.with_name(f.name.replace(path.stem, base, 1))
        f.rename(target)
        moved.append(target)
    _log.warning("the previous recording at %s was kept as %s", path, moved[0].name)
    return moved


def check_writable(path: Path) -> None:
    """Make a recording's folder if need be, and check that a file can be made in it.

    The writers open their files in the recorder process, once the service is up, where a
    failure only logs a warning: a service told to record to a folder it cannot write to
    served for months without recording anything.

    Raises
    ------
    OSError
        Naming ``path`` and why (read-only file system, permission denied, ...).
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"):
            pass
    except OSError as exc:
        # The message alone (the cause keeps the errno): the service prints it on one line.
        why = exc.strerror or str(exc)
        if isinstance(exc, (FileExistsError, NotADirectoryError)):
            why = "a file in its path is not a folder"
        raise OSError(f"cannot record to {path}: {why}") from exc


def open_sinks(config: ServiceConfig) -> ProcessSinkHub | None:
    """A recorder process over the configured writers; None if none is configured. A
    recording a previous run left at a configured path is kept (:func:`keep_previous`).

    Raises OSError when a recording file's folder cannot be written to (:func:`check_writable`).
    """
    specs = writer_specs(config)
    if not specs:
        return None
    if config.rrd is not None:
        check_writable(Path(config.rrd))
        keep_previous(Path(config.rrd))
    if config.mcap is not None:
        check_writable(Path(config.mcap))
        keep_previous(Path(config.mcap), default_suffix=MCAP_SUFFIX)
    return ProcessSinkHub(
        specs,
        queue_depth=config.record_queue_depth,
        min_free_bytes=config.record_min_free_mib * MIB,
    )
