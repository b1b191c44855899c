"""``grasp-replay FILE.mcap``: verify, convert or re-send a recorded session.

    grasp-replay FILE.mcap --verify [--exact]   plan every recorded frame and request again;
                                                exit 1 on any difference from the recorded reply
                                                (floats: beyond rounding, 1e-9 relative, as
                                                another CPU may round them; --exact: any bit)
    grasp-replay FILE.mcap --rrd OUT.rrd        the session as a Rerun recording (its plans
                                                traced again, and the service's log lines)
    grasp-replay FILE.mcap --republish [--connect ENDPOINT] [--speed 1.0]
                 [--tls-root-ca PEM [--tls-cert PEM --tls-key PEM]]
                 [--user NAME --password-file FILE]
                                                publish the frames and re-send the queries to a
                                                live service, at the recorded pace (on a
                                                secured cell, as one identity allowed both to
                                                publish frames and to plan: docs/security.md)
    grasp-replay FILE.mcap --summary            the session's golden summary (JSON)

Files cut short by a crash (or with a corrupt tail) are read up to their last complete chunk.
One file at a time: a rotated session (name.mcap, name-0001.mcap, ...) is replayed file by
file, in order.

Exit codes: 0 done (--verify: every plan the same; --republish: every query answered, with a
plan or with the error recorded for it, the plans not compared); 1 --verify found a
difference, or --republish had a query fail (no answer, or an error the recording does not
have for it); 2 bad usage, a file that is no MCAP file or holds no recorded request, an
OUT.rrd that cannot be written, a service that cannot be reached.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import logging
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, Any

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.message import DecodeError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from numpy.typing import NDArray
from quadgrasp_client import CameraPublisher, GraspClient, QuadgraspError, ServiceError
from quadgrasp_client.cli import add_security_arguments, security_from_args
from quadgrasp_client.console import quiet_when_stdout_closes
from quadgrasp_client.protocol import FrameInfo, PartSelector
from quadgrasp_client.session import DEFAULT_ENDPOINT, Credentials, TlsClientSettings

from planner_core import Gripper, PlannerConfig, PlannerError, Timing
from planner_core.result import strip_timing
from service.calibration import TableMapping
from service.decode import decode_frame
from service.errors import GraspServiceError, RecordingError, RequestError
from service.handler import plan_reply
from service.sinks.base import PlanBundle, PlanContext, PlanRecorder
from service.sinks.mcap_writer import TOPIC_LOG, TOPIC_REPLY, TOPIC_REQUEST, TOPIC_SERVICE_LOG
from service.table import GripperSpec

_log = logging.getLogger("service.replay")
# What a replayed reply must reproduce (the rest is context: ids, times, service).
COMPARED_KEYS = ("status", "grasp", "grasp_in_table", "parts", "levels")


@dataclass
class RecordedPlan:
    """One recorded request with its frame and what was answered."""

    request: dict[str, Any]
    log_time_ns: int
    image: NDArray[np.uint8] | None = None
    reply: dict[str, Any] | None = None
    error: str | None = None


# Python's level name of each foxglove.Log level the MCAP writer records a log line at (it
# records CRITICAL as FATAL, and a level it has no name for as INFO).
_LEVEL_NAMES = {
    Log.DEBUG: "DEBUG",
    Log.INFO: "INFO",
    Log.WARNING: "WARNING",
    Log.ERROR: "ERROR",
    Log.FATAL: "CRITICAL",
}


@dataclass(frozen=True)
class RecordedLogLine:
    """One of the service's own log lines (WARNING and up), as recorded on
    ``/quadgrasp/service_log``.

    Attributes
    ----------
    level : str
        Python's level name (``WARNING``, ``ERROR``, ``CRITICAL``).
    name : str
        The logger's name.
    message : str
        The formatted record (a traceback on the lines after it, if it had one).
    stamp_ns : int
        When it was recorded, ns since the epoch.
    """

    level: str
    name: str
    message: str
    stamp_ns: int

    def bundle(self) -> PlanBundle:
        """The log-line bundle the service's recorder had it as (with no service id: the
        MCAP file does not keep it)."""
        context = PlanContext.without_frame(stamp_ns=self.stamp_ns, service_id=None)
        return PlanBundle(context, log_line=(self.level, self.name, self.message))


def _image(msg: RawImage) -> NDArray[np.uint8]:
    """A RawImage's pixels (mono8, bgr8 or bgra8)."""
    channels = {"mono8": 1, "bgr8": 3, "bgra8": 4}[msg.encoding]
    a = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)[:, : msg.width * channels]
    return np.ascontiguousarray(a.reshape(msg.height, msg.width, channels) if channels > 1 else a)


def _decode_compressed(msg: CompressedImage) -> NDArray[np.uint8]:
    """A CompressedImage's pixels, decoded exactly as the service decodes frames."""
    info = FrameInfo(
        encoding="jpeg" if msg.format in ("jpeg", "jpg") else "png", frame_id=0, stamp_ns=0
    )
    return decode_frame(msg.data, info, max_bytes=1 << 40, max_pixels=1 << 40)


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def read_plans(path: Path, *, stopped: list[int] | None = None) -> Iterator[RecordedPlan]:
    """The recorded plans of an MCAP file, in order (a cut file: up to its last chunk; see
    :func:`read_session` for ``stopped``).

    Raises RecordingError: not an MCAP file, or a message on one of quadgrasp's topics that
    does not decode as what the service writes there.
    """
    for item in read_session(path, stopped=stopped):
        if isinstance(item, RecordedPlan):
            yield item


def read_session(
    path: Path, *, stopped: list[int] | None = None
) -> Iterator[RecordedPlan | RecordedLogLine]:
    """The recorded plans and service log lines of an MCAP file, in recorded order (a cut
    file: up to its last chunk). The recorder writes one plan or log line at a time, so a
    plan is whole when the next request or log line comes.

    A file whose records cannot be read beyond some byte (cut short by a crash, a corrupt
    tail or chunk) is read up to there, with a warning; that byte is appended to
    ``stopped`` when given.

    Raises RecordingError as :func:`read_plans` does.
    """
    channels: dict[int, Channel] = {}
    current: RecordedPlan | None = None
    cut: list[int] = [] if stopped is None else stopped
    with path.open("rb") as f:
        if f.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
            raise RecordingError(path, "is not an MCAP file (it does not start with MCAP's magic)")
        f.seek(0)
        for record in _records(path, f, cut):
            if isinstance(record, Channel):
                channels[record.id] = record
                continue
            if not isinstance(record, Message) or record.channel_id not in channels:
                continue
            topic = channels[record.channel_id].topic
            if topic == TOPIC_REQUEST:
                if current is not None:
                    yield current
                current = RecordedPlan(_request(path, record.data), record.log_time)
            elif topic == TOPIC_SERVICE_LOG:
                if current is not None:
                    yield current
                    current = None
                yield _log_line(path, record)
            elif current is not None:
                _add(path, current, topic, record.data)
    if current is None:
        return
    if cut and current.image is not None and current.reply is None and current.error is None:
        # Planned (its frame is there) but cut off before its reply or error was written:
        # its request, frame and overlays went into one chunk, the rest into the next.
        _log.warning(
            "%s: the last plan (request %s) was cut off before its reply: left out",
            path,
            current.request.get("request_id"),
        )
        return
    yield current


def _records(path: Path, f: IO[bytes], stopped: list[int] | None) -> Iterator[object]:
    """The file's records, up to where they cannot be read (see :func:`read_session`). Only
    reading the file's bytes ends here; what is done with a record is the caller's."""
    good = 0  # the file is read whole up to here (the end of the last chunk read)
    records = iter(StreamReader(f, skip_magic=False).records)
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except Exception as exc:
            # A crash leaves a partial last chunk (or summary), a power loss perhaps a tail of
            # zeros: the records before it are good. (mcap raises McapError, EOFError or
            # struct.error on a cut file; a corrupt chunk fails in its decompressor, a
            # corrupt string in UTF-8 decoding, a corrupt length perhaps in allocating.)
            _log.warning(
                "%s cannot be read beyond byte %d of %d (%s: %s); read up to there",
                path,
                good,
                path.stat().st_size,
                type(exc).__name__,
                exc,
            )
            if stopped is not None:
                stopped.append(good)
            return
        good = f.tell()
        yield record


def _log_line(path: Path, record: Message) -> RecordedLogLine:
    """A ``/quadgrasp/service_log`` message; RecordingError if it is no foxglove.Log."""
    log = Log()
    try:
        log.ParseFromString(record.data)
    except DecodeError as exc:
        raise RecordingError(
            path, f"a message on {TOPIC_SERVICE_LOG} is not what quadgrasp records there ({exc})"
        ) from exc
    stamp_ns = (
        log.timestamp.seconds * 1_000_000_000 + log.timestamp.nanos
        if log.HasField("timestamp")
        else record.log_time
    )
    return RecordedLogLine(_LEVEL_NAMES.get(log.level, "INFO"), log.name, log.message, stamp_ns)


def _request(path: Path, data: bytes) -> dict[str, Any]:
    """A recorded request (what the service records on ``/quadgrasp/request``: the query
    with the gripper and planner config it planned with); RecordingError if it is none."""
    req = _json(path, TOPIC_REQUEST, data)
    missing = [k for k in ("camera", "gripper", "config") if k not in req]
    if missing or not isinstance(req["gripper"], dict) or not isinstance(req["config"], dict):
        raise RecordingError(
            path,
            f"a message on {TOPIC_REQUEST} is not a request quadgrasp records "
            f"({'no ' + ', '.join(missing) if missing else 'gripper or config not an object'})",
        )
    return req


def _json(path: Path, topic: str, data: bytes) -> dict[str, Any]:
    """A JSON object message of ``topic``; RecordingError if it is none."""
    try:
        value = json.loads(data)
    except ValueError as exc:
        raise RecordingError(path, f"a message on {topic} is not JSON ({exc})") from exc
    if not isinstance(value, dict):
        raise RecordingError(path, f"a message on {topic} is not a JSON object")
    return value


def _add(path: Path, plan: RecordedPlan, topic: str, data: bytes) -> None:
    """Add one message of the plan's bundle (its frame, reply or error) to ``plan``."""
    try:
        if topic.endswith("/image"):
            msg = RawImage()
            msg.ParseFromString(data)
            plan.image = _image(msg)
        elif topic.endswith("/image/compressed"):
            compressed = CompressedImage()
            compressed.ParseFromString(data)
            plan.image = _decode_compressed(compressed)
        elif topic == TOPIC_REPLY:
            plan.reply = _json(path, topic, data)
        elif topic == TOPIC_LOG:
            log = Log()
            log.ParseFromString(data)
            plan.error = log.message
    except (DecodeError, ValueError, KeyError, RequestError) as exc:
        raise RecordingError(
            path, f"a message on {topic} is not what quadgrasp records there ({exc})"
        ) from exc


def _settings(req: dict[str, Any]) -> tuple[GripperSpec, PlannerConfig, TableMapping | None]:
    """The recorded request's gripper, planner config and table mapping."""
    gripper = GripperSpec(Gripper.from_dict(req["gripper"]), dict(req.get("gripper_mm") or {}))
    calibration = req.get("calibration")
    mapping = None if calibration is None else TableMapping.from_dict(calibration)
    return gripper, PlannerConfig.from_dict(req["config"]), mapping


def replan(plan: RecordedPlan, *, trace: PlanRecorder | None = None) -> dict[str, Any]:
    """Plan the recorded frame and request again; the reply's planner part.

    Raises PlannerError or RequestError as the service would have.
    """
    assert plan.image is not None
    gripper, config, mapping = _settings(plan.request)
    return plan_reply(
        plan.image,
        gripper=gripper,
        config=config,
        mapping=mapping,
        part=PartSelector.from_obj(plan.request.get("part")),
        trace=trace,
    )


# Differences listed per request at most (the rest are counted).
_MAX_DIFFERENCES = 12

# Another CPU, or another numpy/OpenCV build, may round the last bits of a float differently
# (their SIMD paths differ between AVX2 and AVX-512 machines, and so do LAPACK's): a recording
# made on the cell's PC then replays on a laptop with values ~1e-14 apart. Floats this close
# count as the same plan unless ``--exact`` is asked for; any other change (a level, a count,
# a status, a value farther apart) is a difference.
FLOAT_REL_TOL = 1e-9
FLOAT_ABS_TOL = 1e-9


@dataclass(frozen=True)
class Comparison:
    """How a replayed reply compares with the recorded one (timing aside).

    Attributes
    ----------
    differences : list of str
        One readable line per differing value, by its path
        (``parts[3].grasp.level: recorded 3, replayed 4``), at most ``_MAX_DIFFERENCES`` and a
        count of the rest.
    rounded : int
        Float values that differ only within ``FLOAT_REL_TOL`` (or ``FLOAT_ABS_TOL``).
    largest_rel : float
        The largest relative difference among those (0 when none).
    """

    differences: list[str]
    rounded: int
    largest_rel: float


def compare(recorded: dict[str, Any], new: dict[str, Any], *, exact: bool = False) -> Comparison:
    """Compare two replies' planner parts; with ``exact``, floats must be equal bit for bit."""
    found: list[tuple[str, Any, Any]] = []
    rounded: list[float] = []
    for key in COMPARED_KEYS:
        was, now = strip_timing(recorded.get(key)), strip_timing(new.get(key))
        _diff(key, was, now, found, None if exact else rounded)
    out = [
        f"  {path}: recorded {_short(a)}, replayed {_short(b)}"
        for path, a, b in found[:_MAX_DIFFERENCES]
    ]
    if len(found) > _MAX_DIFFERENCES:
        out.append(f"  ... and {len(found) - _MAX_DIFFERENCES} more differences")
    return Comparison(out, len(rounded), max(rounded, default=0.0))


_ABSENT = object()


def _diff(
    path: str, a: Any, b: Any, found: list[tuple[str, Any, Any]], rounded: list[float] | None
) -> None:
    """Append the differing leaves of two JSON values (path, a, b) to ``found``; floats equal
    within the tolerance go to ``rounded`` instead (their relative difference), unless it is
    None (bit for bit)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in [*a, *(k for k in b if k not in a)]:
            _diff(f"{path}.{k}", a.get(k, _ABSENT), b.get(k, _ABSENT), found, rounded)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _diff(f"{path}[{i}]", x, y, found, rounded)
    elif rounded is not None and type(a) is float and type(b) is float and a != b and _close(a, b):
        rounded.append(abs(a - b) / max(abs(a), abs(b)))
    elif a != b or type(a) is not type(b):
        found.append((path, a, b))


def _close(a: float, b: float) -> bool:
    """Equal to within floating-point rounding (see ``FLOAT_REL_TOL``)."""
    return math.isclose(a, b, rel_tol=FLOAT_REL_TOL, abs_tol=FLOAT_ABS_TOL)


def _short(value: Any) -> str:
    """A value as JSON, cut to stay readable (a list of another length, a whole part)."""
    if value is _ABSENT:
        return "(absent)"
    text = json.dumps(value)
    return text if len(text) <= 120 else f"{text[:117]}..."


def _progress(i: int, label: str) -> None:
    """A progress line on stderr (only on a terminal)."""
    if sys.stderr.isatty():
        print(f"\r{label} {i}", end="", file=sys.stderr, flush=True)


_NO_PLANS = "holds no recorded plan request: not a quadgrasp session, or one that recorded none"


def verify(path: Path, *, exact: bool = False) -> int:
    """Re-plan every recorded request; 0 when all match (with ``exact``, bit for bit; else
    floats within ``FLOAT_REL_TOL``), 1 otherwise (RecordingError: not a session, or one
    without a single request)."""
    checked = skipped = failed = rounded = 0
    largest_rel = 0.0
    i = 0
    stopped: list[int] = []
    for i, plan in enumerate(read_plans(path, stopped=stopped), start=1):
        _progress(i, "verifying")
        if plan.image is None:
            skipped += 1  # refused before its frame was decoded: nothing was planned
            continue
        rid = plan.request.get("request_id")
        refused: str | None = None
        try:
            new = replan(plan)
        except PlannerError as exc:
            refused = f"[planner_error] {exc}"
        except RequestError as exc:
            refused = f"[{exc.code}] {exc.message}"
        if plan.error is not None:
            # Refused after planning (planner_error, part_not_found, ...): refused again, with
            # the same code.
            checked += 1
            if refused is None or refused.split("]")[0] != plan.error.split("]")[0]:
                failed += 1
                print(f"request {rid} (#{i}): recorded {plan.error!r}, replayed {refused!r}")
            continue
        if plan.reply is None:
            skipped += 1
            continue
        if refused is not None:
            failed += 1
            print(f"request {rid} (#{i}): the planner now refuses it: {refused}")
            continue
        found = compare(plan.reply, new, exact=exact)
        checked += 1
        if found.differences:
            failed += 1
            print(
                f"request {rid} (#{i}, camera {plan.request.get('camera')}, frame "
                f"{plan.request.get('frame_id')}) differs:\n" + "\n".join(found.differences)
            )
        elif found.rounded:
            rounded += 1
            largest_rel = max(largest_rel, found.largest_rel)
    if sys.stderr.isatty():
        print(file=sys.stderr)
    if i == 0:
        raise RecordingError(path, _NO_PLANS)
    print(
        f"{path}: {checked} plans verified, {failed} differ, {skipped} without a plan "
        "(refused requests)"
        + (
            f"; {rounded} of them equal only to within floating-point rounding (largest relative "
            f"difference {largest_rel:.1e}: this machine's CPU or numpy/OpenCV build rounds "
            "the last bits otherwise than the recorder's; --exact counts them as differing)"
            if rounded
            else ""
        )
        + (
            f"; unreadable beyond byte {stopped[0]}, the plans after it unchecked"
            if stopped
            else ""
        )
    )
    return 1 if failed else 0


def summary(path: Path) -> dict[str, Any]:
    """The session's golden summary: what was asked and answered, timing and ids aside."""
    plans = []
    for plan in read_plans(path):
        req = plan.request
        plans.append(
            {
                "camera": req.get("camera"),
                "frame_id": req.get("frame_id"),
                "part": req.get("part"),
                "image_shape": None if plan.image is None else list(plan.image.shape),
                "error": plan.error,
                "reply": None
                if plan.reply is None
                else strip_timing({k: plan.reply[k] for k in COMPARED_KEYS if k in plan.reply}),
            }
        )
    if not plans:
        raise RecordingError(path, _NO_PLANS)
    return {
        "file": path.name,
        "plans": len(plans),
        "planned": sum(p["reply"] is not None for p in plans),
        "errors": sum(p["error"] is not None for p in plans),
        "requests": plans,
    }


def _traced(plan: RecordedPlan, index: int) -> PlanBundle:
    """The bundle of a recorded plan, traced again (replans are identical), with its recorded
    reply and error; ``index`` is its place in the file (its query number if none was
    recorded)."""
    req = plan.request
    unplannable: str | None = None
    try:
        gripper, config, _ = _settings(req)
    except (PlannerError, GraspServiceError, ValueError, TypeError, KeyError) as exc:
        # Settings this version cannot read (a session recorded by a newer service, say): the
        # plan is shown with its frame and its recorded reply, not traced again.
        gripper, config = GripperSpec(Gripper(), {}), PlannerConfig()
        unplannable = f"the recorded settings cannot be used here: {exc}"
    ctx = PlanContext(
        camera=req.get("camera", "camera"),
        frame_id=int(req.get("frame_id", 0)),
        stamp_ns=int(req.get("stamp_ns", 0)),
        image=plan.image,
        gripper=gripper.px,
        request_id=req.get("request_id"),
        service_id=req.get("service_id"),
        # The recorded query number (a rotated file's first plan is not query 0).
        sequence=int(req.get("sequence", index)),
        config=config,
        part=req.get("part"),
        gripper_mm=dict(gripper.mm),
        calibration=req.get("calibration"),
    )
    rec = PlanRecorder(ctx)
    if unplannable is not None:
        rec.bundle.error = ("not_replanned", unplannable)
    elif plan.image is not None:
        try:
            replan(plan, trace=rec)
        except PlannerError as exc:
            rec.bundle.error = ("planner_error", str(exc))
        except RequestError as exc:
            rec.bundle.error = (exc.code, exc.message)
    if plan.error is not None:
        rec.bundle.error = ("recorded", plan.error)
    rec.bundle.reply = plan.reply
    if plan.reply is not None:
        _recorded_timings(rec.bundle, plan.reply)
    return rec.bundle


def _recorded_timings(bundle: PlanBundle, reply: dict[str, Any]) -> None:
    """Put the service's own timings (the recorded reply's) on a bundle traced again here, in
    place of this machine's: a conversion shows how long the plans took on the cell."""
    timing = reply.get("timing_ms")
    if bundle.result is not None and isinstance(timing, dict):
        # A reply without them keeps this machine's.
        with contextlib.suppress(KeyError, TypeError, ValueError):
            bundle.result = replace(
                bundle.result,
                timing=Timing(
                    float(timing["segment"]), float(timing["search"]), float(timing["total"])
                ),
            )
    recorded: dict[tuple[int, int], float] = {}
    for part in reply.get("parts") or []:
        levels = part.get("levels") if isinstance(part, dict) else None
        for level in levels or []:
            try:
                recorded[(int(part["index"]), int(level["level"]))] = float(level["time_ms"])
            except (KeyError, TypeError, ValueError):
                continue
    bundle.levels[:] = [
        replace(ev, time_ms=recorded.get((ev.part_index, ev.level), ev.time_ms))
        for ev in bundle.levels
    ]


def to_rrd(path: Path, out: Path) -> int:
    """The session as a Rerun recording: each plan traced again (replans are identical) and
    each of the service's log lines, in recorded order, as the live recording logs them.

    ``out`` is made once the first plan has been read, so a file that is no session (log
    lines alone included) leaves nothing behind; it may not be ``path`` itself
    (RecordingError).
    """
    from service.sinks.rerun_writer import RerunWriter  # rerun is heavy: import on demand

    if out.resolve() == path.resolve() or (out.exists() and os.path.samefile(out, path)):
        raise RecordingError(out, "is the session being converted: give another OUT.rrd")
    writer: RerunWriter | None = None
    waiting: list[PlanBundle] = []  # log lines before the first plan
    n = lines = 0
    try:
        for item in read_session(path):
            if isinstance(item, RecordedLogLine):
                lines += 1
                if writer is None:
                    waiting.append(item.bundle())
                else:
                    writer.write(item.bundle())
                continue
            _progress(n + 1, "converting")
            bundle = _traced(item, n)
            if writer is None:
                try:
                    # One file, as asked: the service's rotation (by size) is for sessions
                    # that never end.
                    writer = RerunWriter(out, max_bytes=sys.maxsize)
                except (OSError, RuntimeError) as exc:  # rerun raises RuntimeError for paths
                    raise RecordingError(out, f"cannot be written: {exc}") from exc
                for line in waiting:
                    writer.write(line)
                waiting.clear()
            writer.write(bundle)
            n += 1
    finally:
        if writer is not None:
            writer.close()
    if writer is None:
        raise RecordingError(path, _NO_PLANS)
    print(f"{out}: {n} plans and {lines} service log lines from {path}")
    return 0


def _sent_gripper(req: dict[str, Any]) -> dict[str, float]:
    """The gripper sizes as the recorded request gave them: in px, and those it gave in mm
    instead of their px size (recorded apart, in ``gripper_mm``)."""
    mm = dict(req.get("gripper_mm") or {})
    replaced = {k.removesuffix("_mm") + "_px" for k in mm}
    return {**{k: v for k, v in req["gripper"].items() if k not in replaced}, **mm}


def republish(
    path: Path,
    *,
    connect: Sequence[str],
    cell: str,
    speed: float,
    timeout_s: float,
    tls: TlsClientSettings | None = None,
    credentials: Credentials | None = None,
) -> int:
    """Publish each recorded frame and re-send its query to a live service, at the recorded
    pace (``speed`` x); 0 when every query was answered. ``tls`` and ``credentials`` are the
    client's for a secured cell (one identity both publishes and queries)."""
    publishers: dict[str, CameraPublisher] = {}
    answered = reproduced = failed = skipped = 0
    # The file is checked before the session opens (RecordingError: no session, no plan).
    plans = read_plans(path)
    first = next(plans, None)
    if first is None:
        raise RecordingError(path, _NO_PLANS)
    with GraspClient(
        cell, connect=connect, timeout_s=timeout_s, tls=tls, credentials=credentials
    ) as client:
        client.wait_for_service()
        start_wall = time.monotonic()
        start_log: int | None = None
        try:
            for plan in itertools.chain([first], plans):
                req = plan.request
                start_log = plan.log_time_ns if start_log is None else start_log
                due = start_wall + (plan.log_time_ns - start_log) * 1e-9 / speed
                time.sleep(max(0.0, due - time.monotonic()))
                if plan.image is None:  # refused before planning: there is no frame to send
                    skipped += 1
                    continue
                camera = str(req["camera"])
                try:
                    part, gripper = PartSelector.from_obj(req.get("part")), _sent_gripper(req)
                    if req.get("query_image"):
                        # The query carried its image: so does the replayed one (publishing it
                        # would put it among the live camera's frames).
                        own = client.plan(
                            camera,
                            image=plan.image,
                            frame_id=int(req["frame_id"]),
                            part=part,
                            gripper=gripper,
                            config=req["config"],
                        )
                        answered += 1
                        print(f"frame {req['frame_id']} of {camera} (in the query): {own.status}")
                        continue
                    if camera not in publishers:
                        publishers[camera] = CameraPublisher(
                            camera, cell=cell, connect=connect, tls=tls, credentials=credentials
                        )
                    publishers[camera].publish(
                        plan.image, frame_id=int(req["frame_id"]), stamp_ns=int(req["stamp_ns"])
                    )
                    # Plan on the published frame by id (the service may see it a moment later).
                    reply = None
                    for _ in range(100):
                        try:
                            reply = client.plan(
                                camera,
                                frame_id=int(req["frame_id"]),
                                part=part,
                                gripper=gripper,
                                config=req["config"],
                            )
                            break
                        except QuadgraspError as exc:
                            if getattr(exc, "code", None) not in (
                                "unknown_camera",
                                "frame_not_found",
                            ):
                                raise
                            time.sleep(0.01)
                    if reply is None:
                        raise TimeoutError("the service never received the frame")
                    answered += 1
                    print(f"frame {req['frame_id']} of {camera}: {reply.status}")
                except (QuadgraspError, TimeoutError) as exc:
                    code = exc.code if isinstance(exc, ServiceError) else None
                    if code is not None and (plan.error or "").startswith(f"[{code}]"):
                        # The recorded answer was this error too: reproduced, not a failure.
                        answered += 1
                        reproduced += 1
                        print(f"frame {req['frame_id']} of {camera}: {exc} (as recorded)")
                    else:
                        failed += 1
                        print(f"frame {req['frame_id']} of {camera}: {exc}")
        finally:
            for pub in publishers.values():
                pub.close()
    print(
        f"{path}: {answered} queries answered ({reproduced} with the error recorded for them), "
        f"{failed} failed, {skipped} not sent (refused before planning: no frame recorded)"
    )
    return 1 if failed else 0


@quiet_when_stdout_closes
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; the exit code."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s %(message)s")
    p = argparse.ArgumentParser(
        prog="grasp-replay",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", type=Path, help="a recorded MCAP session")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--verify", action="store_true")
    mode.add_argument("--rrd", type=Path, metavar="OUT.rrd")
    mode.add_argument("--republish", action="store_true")
    mode.add_argument("--summary", action="store_true")
    p.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help=f"with --republish (default {DEFAULT_ENDPOINT})",
    )
    p.add_argument(
        "--exact",
        action="store_true",
        help="with --verify: floats must match bit for bit (default: to within rounding, "
        f"{FLOAT_REL_TOL:g} relative, as another CPU or library build may round them)",
    )
    p.add_argument("--cell", default="cell0")
    p.add_argument("--speed", type=float, default=1.0, help="with --republish: pace factor")
    p.add_argument("--timeout", type=float, default=10.0)
    add_security_arguments(p)
    args = p.parse_args(argv)
    if not args.file.is_file():
        what = "is a directory, not a file" if args.file.is_dir() else "no such file"
        print(f"grasp-replay: {args.file}: {what}", file=sys.stderr)
        return 2
    try:
        if args.verify:
            return verify(args.file, exact=args.exact)
        if args.rrd:
            return to_rrd(args.file, args.rrd)
        if args.summary:
            print(json.dumps(summary(args.file), indent=2))
            return 0
    except RecordingError as exc:
        print(f"grasp-replay: {exc}", file=sys.stderr)
        return 2
    if not args.speed > 0:
        print("grasp-replay: --speed must be > 0", file=sys.stderr)
        return 2
    try:
        tls, credentials = security_from_args(p, args)
        return republish(
            args.file,
            connect=args.connect or [DEFAULT_ENDPOINT],
            cell=args.cell,
            speed=args.speed,
            timeout_s=args.timeout,
            tls=tls,
            credentials=credentials,
        )
    except (QuadgraspError, RecordingError) as exc:  # no session, no service; no recording
        print(f"grasp-replay: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
