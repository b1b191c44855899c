"""The recording sinks a service configuration asks for."""

from __future__ import annotations

from pathlib import Path

from service.config import ServiceConfig
from service.sinks.base import SinkHub, Writer

MCAP_CHUNK_BYTES = 256 * 1024


def open_sinks(config: ServiceConfig) -> SinkHub | None:
    """A hub over the configured writers (Rerun file and/or viewer, MCAP); None if none."""
    writers: list[Writer] = []
    if config.rrd is not None or config.rerun_connect is not None:
        from service.sinks.rerun_writer import RerunWriter  # rerun is heavy: import on demand

        writers.append(
            RerunWriter(
                None if config.rrd is None else Path(config.rrd), connect_url=config.rerun_connect
            )
        )
    if config.mcap is not None:
        from service.sinks.mcap_writer import McapWriter

        # Small chunks: a crash loses at most the plan or two in the last, unfinished chunk.
        writers.append(McapWriter(Path(config.mcap), chunk_size=MCAP_CHUNK_BYTES))
    if not writers:
        return None
    return SinkHub(writers, queue_depth=config.record_queue_depth)
