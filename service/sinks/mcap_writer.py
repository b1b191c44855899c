"""Every plan to an MCAP file that Foxglove opens as it is (no extension, no converter).

Topics (``{camera}`` is :attr:`PlanContext.camera`):

============================ ========================= =======================================
topic                        schema (encoding)         content
============================ ========================= =======================================
``/{camera}/image``          foxglove.RawImage (pb)    the frame: mono8, bgr8 (or bgra8)
``/{camera}/image/compressed`` foxglove.CompressedImage instead, when the frame arrived as
                             (pb)                      PNG or JPEG: those very bytes
``/{camera}/plan/level``     foxglove.ImageAnnotations one message per plan, every part's
                             (pb)                      quadtree levels: the kept windows
                                                       (LINE_LOOP, lighter per level), the first
                                                       contacts of the candidates (POINTS, one
                                                       annotation per :class:`Reason` and batch),
                                                       a caption above each part
``/{camera}/plan/result``    foxglove.ImageAnnotations the chosen grasp of each part: the p1-p2
                             (pb)                      axis (LINE_STRIP), both finger rectangles
                                                       (LINE_LOOP), the cost (text)
``/quadgrasp/request``       quadgrasp.PlanRequest     the :class:`PlanContext` (no pixels)
                             (json / jsonschema)
``/quadgrasp/reply``         quadgrasp.PlanReply       ``bundle.reply``, else (no error)
                             (json / jsonschema)       ``bundle.result.to_dict()``
``/quadgrasp/trace``         quadgrasp.TraceEvent      one message per trace event, ``kind`` one
                             (json / jsonschema)       of part / level / candidates / choice
``/quadgrasp/log``           foxglove.Log (pb)         ``bundle.error`` as an ERROR line
``/quadgrasp/service_log``   foxglove.Log (pb)         the service's own log lines
                                                       (``bundle.log_line``, WARNING and up)
============================ ========================= =======================================

In JSON, numpy arrays are lists and NaN / infinity are ``null``. Points keep the planner's
convention (x = column, y = row, origin at the *centre* of the top-left pixel); the Foxglove
annotations are shifted by +0.5 px because Foxglove puts the origin at the top-left pixel's
*corner*, so the overlays land on the right pixels. A text annotation's position is the
label's *bottom-left* corner (Foxglove's TextAnnotation), so captions sit a line above it.
The Image panel draws only the latest message of each annotation topic (it "looks back" for
the last one when seeking, in steps of 100 ms): hence one ``plan/level`` message per plan.

Times. A frame is logged (log_time and publish_time, and its ``timestamp`` field) at its
capture time ``context.stamp_ns``. Every other message of a bundle is logged at a wall-clock
time (``time.time_ns()``) taken once when :meth:`McapWriter.write` starts, made strictly
increasing: each message gets one nanosecond more than the previous one, and a clock step
backwards never makes a later message older. A service log line's ``timestamp`` field is
when the service logged it (the recorder writes it later, by its backlog). The annotations'
``timestamp`` fields (the message's and every annotation's) are the frame's ``stamp_ns``, so
Foxglove's Image panel matches them to their frame with "sync annotations" on.

The JSON Schemas keep to what Foxglove's JSON Schema reader types (see ``JSON_SCHEMAS``): a
schema it cannot read makes it drop the whole topic.

Schema source. The Foxglove message types come from ``foxglove-schemas-protobuf`` (the
protobuf classes Foxglove generates from the definitions behind its documentation, with type
stubs) and their schema records from ``mcap-protobuf-support`` (the FileDescriptorSet builder
the MCAP project maintains for this very ``mcap`` writer; its decoder reads them back in the
tests). Both are pure Python on ``protobuf``: about 3.5 MB installed together. ``foxglove-sdk``
installs here too and could feed the same writer (``msg.encode()``, ``type.get_schema()``), but
it is a 54 MB native extension that brings its own MCAP writer and WebSocket server, and the
module it names ``foxglove.schemas`` already warns it is deprecated. Nothing Foxglove-specific
is written by hand; only the three quadgrasp JSON Schemas below are.

Files. Chunked (1 MiB by default) and compressed with zstd (lz4 if ``zstandard`` is missing).
The file object is flushed after every bundle, so every finished chunk is in the OS's hands:
if the process dies, ``mcap.stream_reader.StreamReader`` still reads the file up to its last
complete chunk (the seeking reader refuses such a file: it has no footer or summary). Rotation
by size (``max_bytes``, checked after each bundle on the bytes written so far, so a file can
exceed it by about one chunk plus one bundle) and/or by age (``max_duration_s``, monotonic
seconds since the file was opened): the file is finished (summary, footer) at once and the next one,
``name-0001.mcap``, ``name-0002.mcap``, ..., is opened when the next bundle comes. Existing
files of those names are overwritten. With ``keep_files`` N, opening a file deletes this
writer's files but that one and the N finished before it, so the recording takes at most
about N + 1 times ``max_bytes`` of disk.

Thread safety: none, as the ``mcap`` writer has none; one thread (the recorder process's main
thread, see :mod:`service.sinks.process`) calls :meth:`McapWriter.write` and
:meth:`McapWriter.close`. The writer starts no thread.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import IO, Any, TypeVar

import numpy as np
import orjson
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as _Mcap
from mcap_protobuf.schema import build_file_descriptor_set
from numpy.typing import NDArray

from planner_core import (
    CandidateBatch,
    ChoiceEvent,
    Grasp,
    Gripper,
    LevelEvent,
    Reason,
)
from planner_core.collision import finger_corners
from planner_core.overlay import REASON_COLOURS
from service.sinks.base import PlanBundle
from service.sinks.files import MCAP_SUFFIX, drop_oldest, rotated_path

__all__ = ["JSON_SCHEMAS", "McapWriter"]

_log = logging.getLogger("service.sinks.mcap")
_P = TypeVar("_P", RawImage, CompressedImage, ImageAnnotations, Log)

MIB = 1 << 20
LIBRARY = "quadgrasp McapWriter"
TOPIC_REQUEST = "/quadgrasp/request"
TOPIC_REPLY = "/quadgrasp/reply"
TOPIC_TRACE = "/quadgrasp/trace"
TOPIC_LOG = "/quadgrasp/log"
TOPIC_SERVICE_LOG = "/quadgrasp/service_log"
_LOG_LEVELS = {
    "DEBUG": Log.DEBUG,
    "INFO": Log.INFO,
    "WARNING": Log.WARNING,
    "ERROR": Log.ERROR,
    "CRITICAL": Log.FATAL,
}

# --- JSON Schemas of the quadgrasp channels -------------------------------------------------
#
# Foxglove reads a JSON Schema into the datatypes of its topic with @mcap/support's
# parseJsonSchema (github.com/foxglove/mcap, typescript/support/src/parseJsonSchema.ts), and a
# channel whose schema it cannot read is dropped whole: "Error in topic ... (channel N)", none
# of its messages shown. It reads only ``properties`` (an object needs them, ``{}`` will do),
# and each of them must have one ``type`` of boolean, string, number, integer, object or array,
# an array's ``items`` one of those but array. A value that may be null or is an array of
# arrays (points) has no such type: those fields are typed under ``allOf`` instead, which
# validators apply and Foxglove does not read (its Raw Messages panel shows them all the same).

_INT = {"type": "integer"}
_NUM = {"type": "number"}
_STR = {"type": "string"}
_NO_FIELDS: dict[str, Any] = {}  # an object's properties Foxglove is not told about
_POINT = {"type": "array", "items": _NUM, "minItems": 2, "maxItems": 2}
_NULLABLE_NUMBERS = {"type": "array", "items": {"type": ["number", "null"]}}
_NULLABLE_POINTS = {
    "type": "array",
    "items": {"type": "array", "items": {"type": ["number", "null"]}},
}


def _object(
    properties: dict[str, Any], *, untyped: dict[str, Any] | None = None, **extra: Any
) -> dict[str, Any]:
    """An object schema Foxglove reads: ``properties`` it can type, the ``untyped`` ones (null
    or nested arrays allowed) under ``allOf``."""
    schema: dict[str, Any] = {"type": "object", **extra, "properties": properties}
    if untyped:
        schema["allOf"] = [{"properties": untyped}]
    return schema


_GRASP = {
    "type": ["object", "null"],
    "description": "p1, p2, center ([x, y] px), angle_rad, width_px, cost, level, part_index, "
    "features (curvature, parallelism, com_distance); null: none.",
}

JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "quadgrasp.PlanRequest": {
        "title": "quadgrasp.PlanRequest",
        "description": "Where a plan came from: the camera frame and the request (no pixels; "
        "the frame is on /{camera}/image).",
        **_object(
            {
                "camera": _STR,
                "frame_id": {"type": "integer", "description": "The camera's frame number."},
                "stamp_ns": {"type": "integer", "description": "Capture time, ns since the epoch."},
                "sequence": {"type": "integer", "description": "The plan's sequence number."},
                "query_image": {
                    "type": "boolean",
                    "description": "The query carried its frame itself (request.image), not "
                    "a camera's stored frame.",
                },
                "gripper": _object(
                    {
                        "max_opening_px": _NUM,
                        "finger_width_px": _NUM,
                        "finger_thickness_px": _NUM,
                    },
                    description="The gripper model, image px.",
                    additionalProperties=_NUM,
                ),
                "config": _object(
                    _NO_FIELDS,
                    description="The PlannerConfig in force (all fields), so a replay can plan "
                    "again exactly.",
                ),
                "gripper_mm": _object(
                    _NO_FIELDS,
                    description="Gripper sizes the request gave in mm: each replaces its _px "
                    "size, scaled by the calibration's px/mm at each part's centroid.",
                    additionalProperties=_NUM,
                ),
            },
            untyped={
                "request_id": {"type": ["string", "null"]},
                "service_id": {"type": ["string", "null"]},
                "image": {
                    "type": ["object", "null"],
                    "description": "The frame's size (null: no frame, e.g. a refused request).",
                    "properties": {"width": _INT, "height": _INT, "channels": _INT},
                },
                "part": {
                    "type": ["integer", "object", "null"],
                    "description": "request.part as sent: an index, or {kind: [numbers]} "
                    "(near_px, near_mm, roi_px, roi_mm); null for every part.",
                },
                "calibration": {
                    "type": ["object", "null"],
                    "description": "The camera's table mapping (the [cameras.NAME] TOML "
                    "table's fields); null when the camera is not calibrated.",
                },
            },
            required=["camera", "frame_id", "stamp_ns", "gripper", "config"],
        ),
    },
    "quadgrasp.PlanReply": {
        "title": "quadgrasp.PlanReply",
        "description": "The reply sent (docs/schemas/plan_reply.schema.json), or the planner's "
        "result when no reply was recorded. Points are [x, y] image px, origin at the centre "
        "of the top-left pixel; NaN is null.",
        **_object(
            {
                "v": _INT,
                "camera": _STR,
                "frame_id": _INT,
                "stamp_ns": _INT,
                "service_id": _STR,
                "status": {"type": "string", "enum": ["ok", "no_grasp", "no_part"]},
                "calibrated": {"type": "boolean"},
                "gripper_units": {"type": "string", "enum": ["px", "mm"]},
                "parts": {
                    "type": "array",
                    "items": _object(
                        {
                            "index": _INT,
                            "area_px": _NUM,
                            "centroid": _POINT,
                            "bbox": {"type": "array", "items": _INT, "description": "x, y, w, h"},
                            "px_per_mm": _NUM,
                        },
                        untyped={"grasp": _GRASP},
                    ),
                },
                "levels": {
                    "type": "array",
                    "items": _object(
                        {
                            "level": _INT,
                            "windows": _INT,
                            "candidates": _INT,
                            "accepted": _INT,
                            "time_ms": _NUM,
                        }
                    ),
                },
                "timing_ms": _object(
                    {k: _NUM for k in ("segment", "search", "total", "decode", "plan", "encode")},
                    additionalProperties=_NUM,
                ),
                "code": {"type": "string", "description": "Error replies: what went wrong."},
                "message": {"type": "string", "description": "Error replies: explanation."},
            },
            untyped={
                "request_id": {"type": ["string", "null"]},
                "grasp": _GRASP,
                "frame": {"type": ["string", "null"]},
                "grasp_in_table": {"type": ["object", "null"]},
            },
        ),
    },
    "quadgrasp.TraceEvent": {
        "title": "quadgrasp.TraceEvent",
        "description": "One planner trace event (planner_core.trace). kind part: a part was "
        "found and encoded; level: a quadtree level of a part was expanded; candidates: the "
        "scored candidates of that level (parallel arrays; reason codes 0 accepted, "
        "1 no_opposite, 2 width, 3 cost, 4 collision); choice: the part's grasp (null: none). "
        "Image px, origin at the centre of the top-left pixel; NaN is null.",
        **_object(
            {
                "kind": {"type": "string", "enum": ["part", "level", "candidates", "choice"]},
                "frame_id": _INT,
                "sequence": _INT,
                "part_index": _INT,
                "level": _INT,
                "bbox": {"type": "array", "items": _INT, "description": "x, y, w, h"},
                "centroid_xy": _POINT,
                "area_px": _NUM,
                "origin_xy": {"type": "array", "items": _INT},
                "encoded_shape": {"type": "array", "items": _INT},
                "window_size_px": _NUM,
                "candidates": _INT,
                "accepted": _INT,
                "time_ms": _NUM,
                "count": _INT,
                "counts": _object(
                    {r.label: _INT for r in Reason},
                    description="Candidates per reason label.",
                    additionalProperties=_INT,
                ),
                "reason": {"type": "array", "items": {"type": "integer", "minimum": 0}},
            },
            untyped={
                "encoded": {
                    "type": "array",
                    "items": {"type": "array", "items": _INT},
                    "description": "The boundary image crop (only with include_encoded).",
                },
                "windows_xyxy": {
                    "type": "array",
                    "items": {"type": "array", "items": _NUM},
                    "description": "Kept windows, pixel-edge boxes [x_min, y_min, x_max, y_max].",
                },
                "p1": _NULLABLE_POINTS,
                "p2": _NULLABLE_POINTS,
                "width_px": _NULLABLE_NUMBERS,
                "curvature": _NULLABLE_NUMBERS,
                "parallelism": _NULLABLE_NUMBERS,
                "com_distance": _NULLABLE_NUMBERS,
                "cost": _NULLABLE_NUMBERS,
                "grasp": _GRASP,
            },
            required=["kind", "part_index"],
        ),
    },
}
_REQUEST, _REPLY, _TRACE = "quadgrasp.PlanRequest", "quadgrasp.PlanReply", "quadgrasp.TraceEvent"

# --- colours (RGBA, 0..1) ---------------------------------------------------------------------


def _colour(rgb: tuple[int, int, int], alpha: float = 1.0) -> Color:
    return Color(r=rgb[0] / 255.0, g=rgb[1] / 255.0, b=rgb[2] / 255.0, a=alpha)


_REASON_RGB = {r: REASON_COLOURS[r][::-1] for r in Reason}  # the overlay's BGR, as RGB
# The accepted candidates are drawn last, over the others (a later annotation covers an
# earlier one): no rejected neighbour's dot hides them.
_DRAW_ORDER = sorted(Reason, key=lambda r: r == Reason.ACCEPTED)


def _window_rgb(level: int) -> tuple[int, int, int]:
    """A level's windows: the PNG overlay's blue-to-white ramp over levels 1..6, as RGB."""
    k = min(max(level - 1, 0), 5) / 5.0
    return (int(40 + 215 * k), int(90 + 165 * k), 255)


_AXIS = (0, 255, 0)
_FINGER = (255, 220, 0)
_TEXT = (255, 255, 255)
_TEXT_BG = Color(r=0.0, g=0.0, b=0.0, a=0.6)


# --- conversions --------------------------------------------------------------------------------


_ProtoType = type[RawImage] | type[CompressedImage] | type[ImageAnnotations] | type[Log]


def _stamped(msg: _P, ns: int) -> _P:
    """msg with its ``timestamp`` field set to ``ns`` (ns since the epoch)."""
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(int(ns), 1_000_000_000)
    return msg


def _stamped_overlay(msg: ImageAnnotations, ns: int) -> ImageAnnotations:
    """msg and every annotation in it stamped ``ns``, the frame's time. Foxglove's Image panel
    (with "sync annotations") matches annotations to the image by these stamps: by each
    annotation's own in every Foxglove before ImageAnnotations had a ``timestamp`` (2026), and
    in Lichtblick; by the message's where it has one (it then ignores the others)."""
    _stamped(msg, ns)
    for ann in (*msg.circles, *msg.points, *msg.texts):
        ann.timestamp.CopyFrom(msg.timestamp)
    return msg


def _pt(x: float, y: float) -> Point2:
    """A planner point (origin at the top-left pixel's centre) in Foxglove's image coordinates
    (origin at its top-left corner)."""
    return Point2(x=float(x) + 0.5, y=float(y) + 0.5)


_JSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def _json_fallback(obj: Any) -> Any:
    """orjson's fallback: arrays it does not take as they are (strided, other dtypes)."""
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "biuf" and not obj.flags.c_contiguous:
            return np.ascontiguousarray(obj)
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def _json(obj: Any) -> bytes:
    """Compact JSON of dicts, lists, numbers and numpy arrays; NaN and infinities as null
    (orjson writes non-finite floats as null, in numpy arrays too)."""
    return orjson.dumps(obj, default=_json_fallback, option=_JSON_OPTIONS)


def _raw_image(image: NDArray[np.uint8], frame: str, stamp_ns: int) -> RawImage:
    """A RawImage of an HxW (mono8), HxWx3 (bgr8) or HxWx4 (bgra8) uint8 image."""
    a = np.ascontiguousarray(image)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    channels = 1 if a.ndim == 2 else (int(a.shape[2]) if a.ndim == 3 else 0)
    encoding = {1: "mono8", 3: "bgr8", 4: "bgra8"}.get(channels)
    if a.dtype != np.uint8 or encoding is None:
        raise ValueError(f"image must be uint8 HxW, HxWx3 or HxWx4, got {a.dtype} {a.shape}")
    h, w = int(a.shape[0]), int(a.shape[1])
    msg = RawImage(
        frame_id=frame, width=w, height=h, encoding=encoding, step=w * channels, data=a.tobytes()
    )
    return _stamped(msg, stamp_ns)


def _loop(
    points: Iterable[Any],
    rgb: tuple[int, int, int],
    kind: PointsAnnotation.Type.ValueType = PointsAnnotation.LINE_LOOP,
    thickness: float = 1.0,
) -> PointsAnnotation:
    """A points annotation (a closed loop by default) of (x, y) planner points."""
    msg = PointsAnnotation(type=kind, outline_color=_colour(rgb), thickness=thickness)
    _add_points(msg, np.asarray(points, dtype=np.float64).reshape(-1, 2))
    if kind == PointsAnnotation.POINTS:  # viewers differ on which colour field dots use
        msg.outline_colors.extend([msg.outline_color] * len(msg.points))
        msg.fill_color.CopyFrom(msg.outline_color)
    return msg


def _add_points(msg: PointsAnnotation, xy: NDArray[np.float64]) -> None:
    """Append (N, 2) planner points to ``msg`` in Foxglove's image coordinates (see _pt).
    (``points.add`` builds each point in place: a third of the cost of Point2 objects.)"""
    add = msg.points.add
    for x, y in (xy + 0.5).tolist():
        add(x=x, y=y)


def _window_loops(msg: ImageAnnotations, boxes: NDArray[np.float64], level: int) -> None:
    """One LINE_LOOP per (K, 4) pixel-edge box, appended to ``msg``, in the level's colour."""
    colour = _colour(_window_rgb(level))
    corners = boxes[:, [0, 1, 2, 1, 2, 3, 0, 3]].reshape(-1, 4, 2)
    for loop in corners:
        ann = msg.points.add(type=PointsAnnotation.LINE_LOOP, thickness=1.0)
        ann.outline_color.CopyFrom(colour)
        _add_points(ann, loop)


def _text(x: float, y: float, text: str, size: float = 12.0) -> TextAnnotation:
    """A label whose *bottom-left* corner is at planner point (x, y): Foxglove puts a text
    annotation's ``position`` at the label's bottom-left, the text rising ``size`` px above."""
    return TextAnnotation(
        position=_pt(x, y),
        text=text,
        font_size=size,
        text_color=_colour(_TEXT),
        background_color=_TEXT_BG,
    )


def _meta(**kv: object) -> list[KeyValuePair]:
    return [KeyValuePair(key=k, value=str(v)) for k, v in kv.items()]


_CAPTION_PX = 12.0
_HEADER_PX = 14.0


def level_annotations(bundle: PlanBundle) -> ImageAnnotations:
    """The quadtree expansion of every part in one overlay: each level's kept windows
    (LINE_LOOP, lighter per level), the first contacts of every candidate batch (POINTS, one
    annotation per :class:`Reason`, its metadata naming part, level and reason) and a caption
    above each part. One message a plan, because Foxglove's Image panel draws only the latest
    message of an annotation topic (one per level, 1 ns apart, showed the last part's last
    level alone)."""
    ctx = bundle.context
    parts = {p.part_index: p for p in bundle.parts}
    msg = ImageAnnotations(metadata=_meta(frame_id=ctx.frame_id))
    by_part: dict[int, list[LevelEvent]] = {}
    for lv in bundle.levels:
        by_part.setdefault(lv.part_index, []).append(lv)
        boxes = np.asarray(lv.windows_xyxy, dtype=np.float64).reshape(-1, 4)
        _window_loops(msg, boxes, lv.level)
    batches = [(b, np.isfinite(b.p1).all(axis=1)) for b in bundle.candidates if len(b)]
    for reason in _DRAW_ORDER:
        for batch, drawn in batches:
            sel = (batch.reason == reason) & drawn
            if np.any(sel):
                dots = _loop(
                    batch.p1[sel], _REASON_RGB[reason], PointsAnnotation.POINTS, thickness=4.0
                )
                dots.metadata.extend(
                    _meta(part_index=batch.part_index, level=batch.level, reason=reason.label)
                )
                msg.points.append(dots)
    for index, events in by_part.items():
        part = parts.get(index)
        x, top = (part.bbox[0], part.bbox[1]) if part is not None else (0, 0)
        levels = sorted({lv.level for lv in events})
        caption = (
            f"part {index} levels {levels[0]}-{levels[-1]}: "
            f"{sum(lv.candidates for lv in events)} candidates, "
            f"{sum(lv.accepted for lv in events)} accepted, "
            f"{sum(lv.time_ms for lv in events):.1f} ms"
        )
        # Just above the part's box, as the PNG overlay's label; inside the image at its top.
        msg.texts.append(_text(x, max(_CAPTION_PX, top - 4.0), caption, _CAPTION_PX))
    return _stamped_overlay(msg, ctx.stamp_ns)


def result_annotations(bundle: PlanBundle) -> ImageAnnotations:
    """The chosen grasp of each part: axis, both fingers, the cost."""
    ctx = bundle.context
    if bundle.result is not None:
        chosen = [(p.index, p.grasp, p.centroid) for p in bundle.result.parts]
        status: str = bundle.result.status
    else:
        centroids = {p.part_index: p.centroid_xy for p in bundle.parts}
        chosen = [
            (c.part_index, c.grasp, centroids.get(c.part_index, (0.0, 0.0))) for c in bundle.choices
        ]
        status = "unfinished"
    if bundle.error is not None:  # what the client was answered (what was planned is drawn)
        status = bundle.error[0]
    points: list[PointsAnnotation] = []
    # The top-left corner, 4 px in: the label's bottom edge is a line of text lower.
    texts = [_text(4.0, 4.0 + _HEADER_PX, f"frame {ctx.frame_id}: {status}", _HEADER_PX)]
    for index, grasp, centroid in chosen:
        if grasp is None:
            texts.append(_text(centroid[0], centroid[1], f"part {index}: no grasp"))
            continue
        points.extend(_grasp_shapes(grasp, bundle.gripper_of(index)))
        texts.append(
            _text(
                grasp.center[0] + 6.0,
                grasp.center[1],
                f"part {index}: cost {grasp.cost:.3f} (level {grasp.level})",
            )
        )
    msg = ImageAnnotations(
        points=points, texts=texts, metadata=_meta(frame_id=ctx.frame_id, status=status)
    )
    return _stamped_overlay(msg, ctx.stamp_ns)


def _grasp_shapes(grasp: Grasp, gripper: Gripper) -> list[PointsAnnotation]:
    p1, p2 = np.asarray(grasp.p1, dtype=np.float64), np.asarray(grasp.p2, dtype=np.float64)
    shapes = [_loop(((p1[0], p1[1]), (p2[0], p2[1])), _AXIS, PointsAnnotation.LINE_STRIP, 2.0)]
    length = float(np.hypot(*(p2 - p1)))
    if length > 0.0 and math.isfinite(length):
        ux, uy = (p2 - p1) / length
        for contact, out in ((grasp.p1, (-ux, -uy)), (grasp.p2, (ux, uy))):
            corners = finger_corners(
                (float(contact[0]), float(contact[1])), (float(out[0]), float(out[1])), gripper
            )
            shapes.append(_loop(corners, _FINGER, thickness=2.0))
    return shapes


def trace_messages(
    bundle: PlanBundle, *, include_encoded: bool = False
) -> Iterator[dict[str, Any]]:
    """The trace as JSON-able dicts: parts, then each level followed by its candidates, then
    the candidate batches without a level event, then the choices."""
    ctx = bundle.context
    base = {"frame_id": ctx.frame_id, "sequence": ctx.sequence}
    for p in bundle.parts:
        msg: dict[str, Any] = {
            "kind": "part",
            **base,
            "part_index": p.part_index,
            "bbox": list(p.bbox),
            "centroid_xy": list(p.centroid_xy),
            "area_px": p.area_px,
            "origin_xy": list(p.origin_xy),
            "encoded_shape": list(p.encoded.shape),
        }
        if include_encoded:
            msg["encoded"] = p.encoded.tolist()
        yield msg
    batches: dict[tuple[int, int], list[CandidateBatch]] = {}
    for b in bundle.candidates:
        batches.setdefault((b.part_index, b.level), []).append(b)
    done: set[int] = set()  # ids of the batches written
    for lv in bundle.levels:
        yield {
            "kind": "level",
            **base,
            "part_index": lv.part_index,
            "level": lv.level,
            "windows_xyxy": lv.windows_xyxy,
            "window_size_px": lv.window_size_px,
            "candidates": lv.candidates,
            "accepted": lv.accepted,
            "time_ms": lv.time_ms,
        }
        for b in batches.pop((lv.part_index, lv.level), []):
            done.add(id(b))
            yield _batch_message(b, base)
    for b in bundle.candidates:
        if id(b) not in done:
            yield _batch_message(b, base)
    for c in bundle.choices:
        yield _choice_message(c, base)


def _batch_message(b: CandidateBatch, base: dict[str, Any]) -> dict[str, Any]:
    codes = np.asarray(b.reason, dtype=np.int64)
    return {
        "kind": "candidates",
        **base,
        "part_index": b.part_index,
        "level": b.level,
        "count": len(b),
        "counts": {r.label: int(np.count_nonzero(codes == r)) for r in Reason},
        "p1": b.p1,
        "p2": b.p2,
        "width_px": b.width_px,
        "curvature": b.curvature,
        "parallelism": b.parallelism,
        "com_distance": b.com_distance,
        "cost": b.cost,
        "reason": codes,
    }


def _choice_message(c: ChoiceEvent, base: dict[str, Any]) -> dict[str, Any]:
    return {
        "kind": "choice",
        **base,
        "part_index": c.part_index,
        "level": c.level,
        "grasp": None if c.grasp is None else c.grasp.to_dict(),
    }


@dataclass
class _File:
    """One open MCAP file and the schemas and channels registered in it."""

    path: Path
    stream: IO[bytes]
    mcap: _Mcap
    opened_s: float
    schemas: dict[str, int] = field(default_factory=dict)
    channels: dict[str, int] = field(default_factory=dict)


def _compression(name: str) -> CompressionType:
    if name == "zstd":
        try:
            import zstandard  # noqa: F401
        except ImportError:
            _log.warning("zstandard is not installed; MCAP chunks use lz4")
            return CompressionType.LZ4
        return CompressionType.ZSTD
    if name == "lz4":
        return CompressionType.LZ4
    if name == "none":
        return CompressionType.NONE
    raise ValueError(f"compression must be zstd, lz4 or none, got {name!r}")


class McapWriter:
    """Writes plan bundles to MCAP files (Foxglove-ready), rotated by size and/or age.

    Parameters
    ----------
    path : str or Path
        The first file; later ones are ``name-0001.mcap``, ``name-0002.mcap``, ...
    max_bytes : int or None
        Rotate once a file holds this many bytes (checked after each bundle). Default 256 MiB.
    max_duration_s : float or None
        Rotate once a file has been open this long (wall clock, checked after each bundle).
    chunk_size : int
        Uncompressed bytes per chunk at most (a larger message is a chunk of its own). Each
        plan's chunk is finished when the plan is written: every written plan survives a
        crash whole.
    compression : {"zstd", "lz4", "none"}
    include_encoded : bool
        Put each part's encoded boundary crop in its trace message (large); default only its
        shape.
    clock : callable
        Seconds of a monotonic clock, for ``max_duration_s`` (default :func:`time.monotonic`).
    keep_files : int
        Besides the file being written, keep only the newest this many finished files of this
        writer (0: every file, the default).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        max_bytes: int | None = 256 * MIB,
        max_duration_s: float | None = None,
        chunk_size: int = MIB,
        compression: str = "zstd",
        include_encoded: bool = False,
        clock: Callable[[], float] = time.monotonic,
        keep_files: int = 0,
    ) -> None:
        if keep_files < 0:
            raise ValueError(f"keep_files must be >= 0, got {keep_files}")
        if max_bytes is not None and max_bytes <= 0:
            raise ValueError(f"max_bytes must be positive, got {max_bytes}")
        if max_duration_s is not None and not max_duration_s > 0:
            raise ValueError(f"max_duration_s must be positive, got {max_duration_s}")
        self.path = Path(path)
        self.max_bytes = max_bytes
        self.max_duration_s = max_duration_s
        self.chunk_size = int(chunk_size)
        self.compression = _compression(compression)
        self.include_encoded = include_encoded
        self._clock = clock
        self.keep_files = keep_files
        self.paths: list[Path] = []  # every file opened so far, in order (deleted ones too)
        self._file: _File | None = None
        self._next_ns = 0  # the next non-frame log time
        self._sequence: dict[str, int] = {}  # the last message sequence number of each topic
        self._closed = False
        self._open()

    # --- files ---

    def _open(self) -> None:
        path = rotated_path(self.path, len(self.paths), default_suffix=MCAP_SUFFIX)
        path.parent.mkdir(parents=True, exist_ok=True)
        stream = path.open("wb")
        try:
            writer = _Mcap(stream, chunk_size=self.chunk_size, compression=self.compression)
            writer.start(profile="", library=LIBRARY)
            stream.flush()
        except Exception:
            with contextlib.suppress(OSError):  # the flush of a full disk fails again
                stream.close()
            raise
        self.paths.append(path)
        self._file = _File(path, stream, writer, self._clock())
        drop_oldest(self.paths, keep=self.keep_files)

    def _finish(self) -> None:
        f, self._file = self._file, None
        if f is None:
            return
        try:
            f.mcap.finish()  # type: ignore[no-untyped-call]
        finally:
            f.stream.close()

    def _due(self, f: _File) -> bool:
        if self.max_bytes is not None and f.stream.tell() >= self.max_bytes:
            return True
        return self.max_duration_s is not None and self._clock() - f.opened_s >= self.max_duration_s

    def _channel(self, f: _File, topic: str, schema: str | _ProtoType) -> int:
        cid = f.channels.get(topic)
        if cid is not None:
            return cid
        if isinstance(schema, str):
            name, encoding, message_encoding = (
                schema,
                SchemaEncoding.JSONSchema,
                MessageEncoding.JSON,
            )
            data = _json(JSON_SCHEMAS[schema])
        else:
            name = schema.DESCRIPTOR.full_name
            encoding, message_encoding = SchemaEncoding.Protobuf, MessageEncoding.Protobuf
            data = build_file_descriptor_set(schema).SerializeToString()
        sid = f.schemas.get(name)
        if sid is None:
            sid = f.schemas[name] = f.mcap.register_schema(name, encoding, data)
        cid = f.channels[topic] = f.mcap.register_channel(topic, message_encoding, sid)
        return cid

    # --- writing ---

    def _tick(self) -> int:
        """The next non-frame log time: the bundle's wall-clock capture, plus 1 ns a message."""
        t = self._next_ns
        self._next_ns += 1
        return t

    def _put(
        self,
        f: _File,
        topic: str,
        schema: str | _ProtoType,
        data: bytes,
        t_ns: int | None = None,
    ) -> None:
        t = self._tick() if t_ns is None else t_ns
        seq = self._sequence[topic] = self._sequence.get(topic, -1) + 1
        f.mcap.add_message(
            self._channel(f, topic, schema), log_time=t, data=data, publish_time=t, sequence=seq
        )

    def write(self, bundle: PlanBundle) -> None:
        """Record one plan (from the one thread that owns the writer)."""
        if self._closed:
            raise RuntimeError("McapWriter is closed")
        if self._file is None:
            self._open()
        f = self._file
        assert f is not None
        try:
            self._write(f, bundle)
        except OSError:
            # A failed write (a full disk) tears the file there: readers stop at its last
            # whole chunk, and every plan appended after the tear was lost to them, though the
            # footer counted it. The file is left as a crash would leave it, and the next plan
            # starts the next file.
            self._file = None
            with contextlib.suppress(OSError):
                f.stream.close()
            raise

    def _write(self, f: _File, bundle: PlanBundle) -> None:
        """Write one bundle to the open file ``f`` (rotating after it when due)."""
        ctx = bundle.context
        # One wall-clock capture for the bundle; never older than the previous bundle's.
        self._next_ns = max(time.time_ns(), self._next_ns)
        if bundle.log_line is not None:
            level, name, message = bundle.log_line
            t = self._tick()
            log = Log(level=_LOG_LEVELS.get(level, Log.INFO), message=message, name=name)
            # Logged (log_time) as it is written, in order with the plans around it; its
            # timestamp field says when the service logged it (the recorder may write it up
            # to its backlog later).
            when = ctx.stamp_ns or t
            try:
                self._put(f, TOPIC_SERVICE_LOG, Log, _stamped(log, when).SerializeToString(), t)
            finally:
                f.stream.flush()
            return
        cam = ctx.camera.strip("/") or "camera"
        image: RawImage | CompressedImage | None = None
        image_topic = f"/{cam}/image"
        if ctx.compressed is not None:
            # The frame arrived as PNG/JPEG: keep those bytes (smaller, and exactly what the
            # service decoded) as a CompressedImage, on Foxglove's usual topic for it.
            fmt, data = ctx.compressed
            image = _stamped(CompressedImage(frame_id=cam, data=data, format=fmt), ctx.stamp_ns)
            image_topic = f"/{cam}/image/compressed"
        elif ctx.image is not None:
            image = _raw_image(ctx.image, cam, ctx.stamp_ns)
        try:
            self._put(f, TOPIC_REQUEST, _REQUEST, _json(self._request(bundle)))
            if image is not None:
                self._put(f, image_topic, type(image), image.SerializeToString(), ctx.stamp_ns)
            if image is not None or bundle.result is not None or bundle.levels or bundle.choices:
                # Both overlays with every frame, empty ones too (no_part, a planner error):
                # Foxglove's Image panel keeps drawing a topic's last message, the previous
                # plan's over this frame.
                for topic, ann in (
                    (f"/{cam}/plan/level", level_annotations(bundle)),
                    (f"/{cam}/plan/result", result_annotations(bundle)),
                ):
                    self._put(f, topic, ImageAnnotations, ann.SerializeToString())
            for msg in trace_messages(bundle, include_encoded=self.include_encoded):
                self._put(f, TOPIC_TRACE, _TRACE, _json(msg))
            reply = bundle.reply
            if reply is None and bundle.result is not None and bundle.error is None:
                # A bundle with a result and no reply (a local traced plan): its result is
                # what would be answered. A refused plan's answer was its error alone.
                reply = bundle.result.to_dict()
            if reply is not None:
                self._put(f, TOPIC_REPLY, _REPLY, _json(reply))
            if bundle.error is not None:
                code, message = bundle.error
                t = self._tick()
                log = Log(
                    level=Log.ERROR,
                    message=f"[{code}] {message}",
                    name=ctx.service_id or "quadgrasp",
                )
                self._put(f, TOPIC_LOG, Log, _stamped(log, t).SerializeToString(), t)
        finally:
            # The bundle's chunk is finished here and goes to the OS with every earlier one:
            # a crash loses at most the plan being written. (Left open, the chunk after a
            # frame larger than chunk_size held its reply and trace until the next plan.)
            f.mcap.flush()  # type: ignore[no-untyped-call]
        if self._due(f):
            self._finish()

    @staticmethod
    def _request(bundle: PlanBundle) -> dict[str, Any]:
        ctx = bundle.context
        image = None
        if ctx.image is not None:
            shape = ctx.image.shape
            image = {
                "width": int(shape[1]),
                "height": int(shape[0]),
                "channels": int(shape[2]) if len(shape) == 3 else 1,
            }
        return {
            "camera": ctx.camera,
            "frame_id": ctx.frame_id,
            "stamp_ns": ctx.stamp_ns,
            "request_id": ctx.request_id,
            "service_id": ctx.service_id,
            "sequence": ctx.sequence,
            "image": image,
            "query_image": ctx.query_image,
            "gripper": {fl.name: getattr(ctx.gripper, fl.name) for fl in fields(ctx.gripper)},
            "config": ctx.config.to_dict(),
            "part": ctx.part,
            "gripper_mm": ctx.gripper_mm,
            "calibration": ctx.calibration,
        }

    def close(self) -> None:
        """Finish the current file (summary and footer). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._finish()
