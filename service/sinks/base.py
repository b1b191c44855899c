"""Collecting a plan's trace for the writers.

Planning must never wait for, or break because of, recording. A :class:`PlanRecorder` (the
planner's trace observer) only keeps references to the events of one plan; when the plan ends,
the whole :class:`PlanBundle` goes to a :class:`BundleSink` (the service's is a
:class:`~service.sinks.process.ProcessSinkHub`: the writers run in a child process behind a
bounded backlog). A full backlog drops the bundle and counts it; a writer that raises is logged
and counted, and planning goes on.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from planner_core import (
    CandidateBatch,
    ChoiceEvent,
    Gripper,
    LevelEvent,
    PartEvent,
    PlannerConfig,
    PlanResult,
    TraceRecorder,
)

_log = logging.getLogger("service.sinks")


@dataclass(frozen=True)
class PlanContext:
    """Where a plan came from: the camera frame and the request."""

    camera: str
    frame_id: int
    stamp_ns: int
    image: NDArray[np.uint8] | None
    gripper: Gripper
    request_id: str | None = None
    service_id: str | None = None
    sequence: int = 0
    config: PlannerConfig = field(default_factory=PlannerConfig)
    # request.part in its wire form (an index, or {kind: [numbers]}).
    part: int | dict[str, list[float]] | None = None
    # ("png" | "jpeg", bytes) when the frame arrived compressed: recorded as it came.
    compressed: tuple[str, bytes] | None = None
    # Gripper sizes the request gave in mm (they replace gripper's px sizes per part).
    gripper_mm: dict[str, float] = field(default_factory=dict)
    # The camera's table mapping (TableMapping.to_dict()), None when uncalibrated.
    calibration: dict[str, Any] | None = None
    # The query carried this frame itself (request.image), not a camera's stored frame.
    query_image: bool = False

    @staticmethod
    def without_frame(
        *,
        stamp_ns: int,
        service_id: str | None,
        request_id: str | None = None,
        sequence: int = 0,
        camera: str = "-",
        frame_id: int = 0,
    ) -> PlanContext:
        """The context of a record with no frame: a refused request (with the camera and
        frame it asked for, when it could be read) or a log line (camera ``-``)."""
        return PlanContext(
            camera=camera,
            frame_id=frame_id,
            stamp_ns=stamp_ns,
            image=None,
            gripper=Gripper(),
            request_id=request_id,
            service_id=service_id,
            sequence=sequence,
        )


@dataclass
class PlanBundle:
    """Everything recorded about one plan (or one refused request, or one service log line:
    ``log_line`` = (level name, logger name, message), with nothing else set)."""

    context: PlanContext
    parts: list[PartEvent] = field(default_factory=list)
    levels: list[LevelEvent] = field(default_factory=list)
    candidates: list[CandidateBatch] = field(default_factory=list)
    choices: list[ChoiceEvent] = field(default_factory=list)
    result: PlanResult | None = None
    reply: dict[str, Any] | None = None
    error: tuple[str, str] | None = None
    log_line: tuple[str, str, str] | None = None
    # The pixel gripper of each part when it differs from context.gripper (a gripper in mm,
    # converted at each part's centroid).
    part_grippers: dict[int, Gripper] = field(default_factory=dict)

    def gripper_of(self, part_index: int) -> Gripper:
        """The pixel gripper part ``part_index`` was planned with."""
        return self.part_grippers.get(part_index, self.context.gripper)


class Writer(Protocol):
    """A recording destination (Rerun, MCAP, ...). Called from one thread only (the recorder
    process's)."""

    def write(self, bundle: PlanBundle) -> None:
        """Record one plan."""

    def close(self) -> None:
        """Flush and close."""


class PlanRecorder(TraceRecorder):
    """The trace observer of one plan: keeps its events (as a TraceRecorder does, so the same
    recorder can draw an overlay) in a bundle for the hub."""

    def __init__(self, context: PlanContext) -> None:
        super().__init__()
        # The bundle shares the recorder's lists: events land in both at once.
        self.bundle = PlanBundle(
            context,
            parts=self.parts,
            levels=self.levels,
            candidates=self.candidates,
            choices=self.choices,
        )

    def on_result(self, result: PlanResult) -> None:
        """Keep it."""
        super().on_result(result)
        self.bundle.result = result


class BundleSink(Protocol):
    """Where the service hands finished plans (a :class:`~service.sinks.process.ProcessSinkHub`:
    the writers in a child process)."""

    def submit(self, bundle: PlanBundle) -> bool:
        """Queue a bundle; False (and counted) when the backlog is full."""

    def stats(self) -> dict[str, int]:
        """Written, dropped and failed writes, and the queue length."""

    def close(self, timeout_s: float = 30.0) -> None:
        """Write what is queued and close the writers."""


def write_all(
    writers: list[Writer],
    bundle: PlanBundle,
    *,
    failing: dict[int, int] | None = None,
    skip: set[int] | frozenset[int] = frozenset(),
) -> int:
    """Give a bundle to every writer but those at the indices ``skip``; the number that
    failed (logged, never raised).

    ``failing`` (writer index -> plans failed in a row), kept by the caller across calls,
    logs a run of failures once, with its traceback, and says when the writer writes again:
    a full disk used to log two tracebacks for every plan.
    """
    failed = 0
    streaks = {} if failing is None else failing
    for i, writer in enumerate(writers):
        if i in skip:
            continue
        name = type(writer).__name__
        try:
            writer.write(bundle)
        except Exception:
            failed += 1
            streaks[i] = streaks.get(i, 0) + 1
            if streaks[i] == 1:
                _log.warning(
                    "sink %s failed; planning goes on (further failures in a row are counted, "
                    "not logged)",
                    name,
                    exc_info=True,
                )
            continue
        if streaks.pop(i, 0):
            _log.warning("sink %s writes again", name)
    return failed


def close_all(writers: list[Writer]) -> None:
    """Close every writer (a failure is logged)."""
    for writer in writers:
        try:
            writer.close()
        except Exception:
            _log.warning("closing sink %s failed", type(writer).__name__, exc_info=True)


class RecordingLogHandler(logging.Handler):
    """Sends the service's log records (WARNING and up by default) to the recordings."""

    def __init__(self, sinks: BundleSink, service_id: str, level: int = logging.WARNING) -> None:
        super().__init__(level)
        self._sinks = sinks
        self._service_id = service_id

    def emit(self, record: logging.LogRecord) -> None:
        """Queue the record as a log-line bundle (dropped, like plans, when the queue is full)."""
        try:
            context = PlanContext.without_frame(
                stamp_ns=int(record.created * 1e9), service_id=self._service_id
            )
            self._sinks.submit(
                PlanBundle(context, log_line=(record.levelname, record.name, self.format(record)))
            )
        except Exception:
            self.handleError(record)
