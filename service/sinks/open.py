"""The recording sinks a service configuration asks for."""

from __future__ import annotations

from service.config import ServiceConfig
from service.sinks.process import ProcessSinkHub, WriterSpec

# Small MCAP chunks: a crash loses at most the plan or two in the last, unfinished chunk.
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
                },
            )
        )
    return specs


def open_sinks(config: ServiceConfig) -> ProcessSinkHub | None:
    """A recorder process over the configured writers; None if none is configured."""
    specs = writer_specs(config)
    if not specs:
        return None
    return ProcessSinkHub(specs, queue_depth=config.record_queue_depth)
