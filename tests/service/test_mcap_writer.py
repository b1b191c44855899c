"""McapWriter: real plans written, read back with mcap's own readers."""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import math
import os
import selectors
import signal
import subprocess
import sys
import textwrap
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pytest
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

from planner_core import Gripper, Reason, plan_grasp
from planner_core.collision import finger_corners
from planner_core.scenes import demo_scene, make_part, render_scene
from service.sinks.base import PlanBundle, PlanContext, PlanRecorder
from service.sinks.files import rotated_path
from service.sinks.mcap_writer import JSON_SCHEMAS, McapWriter
from tests.conftest import mcap_topic_counts

STAMP = 1_700_000_000_000_000_000
ROOT = Path(__file__).resolve().parents[2]


def make_bundle(
    shape: str = "u_shape",
    *,
    frame_id: int = 3,
    colour: bool = False,
    size_hw: tuple[int, int] = (480, 640),
) -> PlanBundle:
    img = demo_scene(shape, size_hw=size_hw).image
    if colour:
        img = np.ascontiguousarray(np.dstack([img, img // 2, 255 - img]))
    ctx = PlanContext(
        camera="cam0",
        frame_id=frame_id,
        stamp_ns=STAMP + frame_id * 1_000_000,
        image=img,
        gripper=Gripper(),
        request_id=f"r{frame_id}",
        service_id="svc",
        sequence=frame_id,
    )
    rec = PlanRecorder(ctx)
    plan_grasp(img, gripper=ctx.gripper, trace=rec)
    return rec.bundle


def error_bundle() -> PlanBundle:
    ctx = PlanContext(
        camera="-",
        frame_id=0,
        stamp_ns=STAMP,
        image=None,
        gripper=Gripper(),
        request_id="bad1",
        service_id="svc",
    )
    return PlanBundle(ctx, error=("unknown_camera", "no frame received from camera 'cam9'"))


def parts_bundle() -> PlanBundle:
    """A plan of three parts, the first touching the image's top edge, with 2 to 4 levels."""
    scene = render_scene(
        [
            make_part("square", center_xy=(120, 58), size_px=90, angle_rad=0.35),
            make_part("u_shape", center_xy=(450, 190), size_px=170, angle_rad=-0.4),
            make_part("merged_ellipses", center_xy=(180, 340), size_px=200, angle_rad=0.45),
        ],
        noise_sigma=2.0,
        blur_sigma_px=0.8,
    )
    ctx = PlanContext(
        camera="cam0", frame_id=7, stamp_ns=STAMP + 7, image=scene.image, gripper=Gripper()
    )
    rec = PlanRecorder(ctx)
    plan_grasp(scene.image, gripper=ctx.gripper, trace=rec)
    return rec.bundle


def write(path: Path, bundles: list[PlanBundle], **kwargs: Any) -> McapWriter:
    writer = McapWriter(path, **kwargs)
    for b in bundles:
        writer.write(b)
    writer.close()
    return writer


class JsonDecoderFactory(DecoderFactory):
    """JSON messages with a JSON Schema: parsed strictly (a NaN token is an error)."""

    def decoder_for(
        self, message_encoding: str, schema: Schema | None
    ) -> Callable[[bytes], Any] | None:
        if message_encoding != "json" or schema is None or schema.encoding != "jsonschema":
            return None
        return lambda data: json.loads(data, parse_constant=_no_constant)


def _no_constant(name: str) -> Any:
    raise ValueError(f"non-JSON constant {name}")


Decoded = tuple[str, Schema | None, Channel, Message, Any]


def read(path: Path) -> list[Decoded]:
    """Every message of a finished file, decoded, with the seeking reader."""
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), JsonDecoderFactory()])
        return [
            (ch.topic, sc, ch, msg, dec)
            for sc, ch, msg, dec in reader.iter_decoded_messages(log_time_order=False)
        ]


def by_topic(decoded: list[Decoded]) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for topic, _, _, _, dec in decoded:
        out.setdefault(topic, []).append(dec)
    return out


@pytest.fixture(scope="module")
def bundle() -> PlanBundle:
    return make_bundle()


@pytest.fixture(scope="module")
def written(bundle: PlanBundle, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("mcap") / "plan.mcap"
    write(path, [bundle])
    return path


def test_schemas_channels_and_encodings(written: Path) -> None:
    with written.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    schemas = {s.id: s for s in summary.schemas.values()}
    channels = {c.topic: c for c in summary.channels.values()}
    expected = {
        "/cam0/image": ("protobuf", "foxglove.RawImage", "protobuf"),
        "/cam0/plan/level": ("protobuf", "foxglove.ImageAnnotations", "protobuf"),
        "/cam0/plan/result": ("protobuf", "foxglove.ImageAnnotations", "protobuf"),
        "/quadgrasp/request": ("json", "quadgrasp.PlanRequest", "jsonschema"),
        "/quadgrasp/reply": ("json", "quadgrasp.PlanReply", "jsonschema"),
        "/quadgrasp/trace": ("json", "quadgrasp.TraceEvent", "jsonschema"),
    }
    assert set(channels) == set(expected)
    for topic, (msg_enc, schema_name, schema_enc) in expected.items():
        ch = channels[topic]
        assert ch.message_encoding == msg_enc
        assert schemas[ch.schema_id].name == schema_name
        assert schemas[ch.schema_id].encoding == schema_enc
        if schema_enc == "jsonschema":
            schema = json.loads(schemas[ch.schema_id].data)
            jsonschema.Draft202012Validator.check_schema(schema)
            assert schema == JSON_SCHEMAS[schema_name]
    # The two annotation topics share one schema record.
    assert channels["/cam0/plan/level"].schema_id == channels["/cam0/plan/result"].schema_id
    assert summary.chunk_indexes
    assert {c.compression for c in summary.chunk_indexes} <= {"zstd", "lz4"}


def test_message_counts_match_the_trace(bundle: PlanBundle, written: Path) -> None:
    counts = Counter(topic for topic, *_ in read(written))
    assert len(bundle.levels) >= 2
    assert counts == {
        "/cam0/image": 1,
        "/quadgrasp/request": 1,
        "/cam0/plan/level": 1,  # every level in one overlay (see below)
        "/cam0/plan/result": 1,
        "/quadgrasp/trace": len(bundle.parts)
        + len(bundle.levels)
        + len(bundle.candidates)
        + len(bundle.choices),
        "/quadgrasp/reply": 1,
    }


def test_json_messages_follow_their_schemas(bundle: PlanBundle, written: Path) -> None:
    for _, schema, _, _, dec in read(written):
        if schema is not None and schema.encoding == "jsonschema":
            jsonschema.validate(dec, json.loads(schema.data))
    topics = by_topic(read(written))
    (request,) = topics["/quadgrasp/request"]
    assert request["camera"] == "cam0"
    assert request["frame_id"] == 3
    assert request["stamp_ns"] == bundle.context.stamp_ns
    assert request["request_id"] == "r3"
    assert request["service_id"] == "svc"
    assert request["gripper"] == dataclasses.asdict(Gripper())
    assert request["image"] == {"width": 640, "height": 480, "channels": 1}
    (reply,) = topics["/quadgrasp/reply"]
    assert bundle.result is not None
    assert reply == json.loads(json.dumps(bundle.result.to_dict()))
    kinds = [m["kind"] for m in topics["/quadgrasp/trace"]]
    assert Counter(kinds) == {
        "part": len(bundle.parts),
        "level": len(bundle.levels),
        "candidates": len(bundle.candidates),
        "choice": len(bundle.choices),
    }
    batches = [m for m in topics["/quadgrasp/trace"] if m["kind"] == "candidates"]
    for msg, batch in zip(batches, bundle.candidates, strict=True):
        assert msg["count"] == len(batch)
        assert msg["reason"] == batch.reason.tolist()
        assert np.allclose(np.array(msg["p1"], dtype=float), batch.p1)
        assert sum(msg["counts"].values()) == len(batch)
    # Parts first, then each level followed by its own candidates, then the choices.
    trace = topics["/quadgrasp/trace"]
    assert kinds[: len(bundle.parts)] == ["part"] * len(bundle.parts)
    assert kinds[-len(bundle.choices) :] == ["choice"] * len(bundle.choices)
    for i, msg in enumerate(trace):
        if msg["kind"] == "level":
            nxt = trace[i + 1]
            assert nxt["kind"] == "candidates"
            assert (nxt["part_index"], nxt["level"]) == (msg["part_index"], msg["level"])


def foxglove_datatypes(schema: dict[str, Any], name: str) -> dict[str, dict[str, str]]:
    """The datatypes Foxglove makes of a JSON Schema: a port of @mcap/support's parseJsonSchema
    (github.com/foxglove/mcap, typescript/support/src/parseJsonSchema.ts), raising where it
    throws. Foxglove drops a channel whose schema it throws on ("Error in topic ...")."""
    out: dict[str, dict[str, str]] = {}

    def walk(obj: dict[str, Any], type_name: str, path: list[str]) -> None:
        if obj.get("type") != "object":
            raise ValueError(f'Expected "type": "object" for schema {type_name}')
        if not isinstance(obj.get("properties"), dict):  # Object.entries(undefined)
            raise TypeError(f"Cannot convert undefined or null to object at {path}")
        fields: dict[str, str] = {}
        for field, sub in obj["properties"].items():
            where = ".".join([*path, field])
            if isinstance(sub.get("oneOf"), list):
                if not all(type(alt.get("const")) in (int, float) for alt in sub["oneOf"]):
                    raise ValueError(f"Unsupported type for {where}: oneOf alternatives")
                fields[field] = "uint32"
                continue
            kind = sub.get("type")
            if kind in ("boolean", "number", "integer"):
                fields[field] = kind
            elif kind == "string":
                if sub.get("contentEncoding") not in (None, "base64"):
                    raise ValueError(f"Unsupported contentEncoding in {where}")
                fields[field] = "string"
            elif kind == "object":
                walk(sub, f"{type_name}.{field}", [*path, field])
                fields[field] = f"{type_name}.{field}"
            elif kind == "array":
                items = sub.get("items")
                if not isinstance(items, dict):  # itemSchema.type of undefined
                    raise TypeError(f"Cannot read properties of undefined for {where}")
                item = items.get("type")
                if item in ("boolean", "number", "integer"):
                    fields[field] = f"{item}[]"
                elif item == "string" and items.get("contentEncoding") is None:
                    fields[field] = "string[]"
                elif item == "object":
                    walk(items, f"{type_name}.{field}", [*path, field])
                    fields[field] = f"{type_name}.{field}[]"
                else:
                    raise ValueError(f"Unsupported type {item!r} for array item {where}")
            else:
                raise ValueError(f"Unsupported type {kind!r} for {where}")
        out[type_name] = fields

    walk(schema, name, [])
    return out


_REQUEST, _REPLY, _TRACE = "quadgrasp.PlanRequest", "quadgrasp.PlanReply", "quadgrasp.TraceEvent"


def test_foxglove_reads_the_json_schemas(tmp_path: Path) -> None:
    """Foxglove's JSON Schema reader takes one plain type a field (no ["string", "null"], no
    enum without a type, no arrays of arrays, objects with properties): the three schemas had
    all of these, so Foxglove dropped /quadgrasp/request, /reply and /trace whole. Still valid
    JSON Schemas that every kind of message follows (the rest is typed under allOf)."""
    refused = make_bundle(frame_id=4, colour=True)
    refused.error = ("part_not_found", "no part at index 9")
    ctx = dataclasses.replace(
        parts_bundle().context, part={"near_px": [1.0, 2.0]}, calibration={"frame": "t"}
    )
    assert ctx.image is not None
    planned = PlanRecorder(ctx)
    plan_grasp(ctx.image, gripper=ctx.gripper, trace=planned)
    path = tmp_path / "json.mcap"
    write(path, [error_bundle(), refused, planned.bundle, make_bundle()])
    decoded = read(path)
    schemas = {sc.name: sc for _, sc, _, _, _ in decoded if sc is not None}
    typed: dict[str, dict[str, str]] = {}
    for name in JSON_SCHEMAS:
        schema = json.loads(schemas[name].data)
        typed[name] = foxglove_datatypes(schema, name)[name]
        jsonschema.Draft202012Validator.check_schema(schema)
    assert {"camera", "frame_id", "stamp_ns", "gripper", "config"} <= set(typed[_REQUEST])
    assert {"status", "camera", "frame_id", "parts", "levels", "timing_ms"} <= set(typed[_REPLY])
    assert {"kind", "part_index", "level", "reason", "counts"} <= set(typed[_TRACE])
    seen: Counter[str] = Counter()
    for _, sc, _, _, dec in decoded:
        if sc is not None and sc.encoding == "jsonschema":
            jsonschema.validate(dec, json.loads(sc.data))
            seen[sc.name] += 1
    assert (seen[_REQUEST], seen[_REPLY]) == (4, 2)
    assert seen[_TRACE] > 10
    with pytest.raises(ValueError, match="Unsupported type"):  # the port refuses as Foxglove
        foxglove_datatypes(
            {"type": "object", "properties": {"x": {"type": ["string", "null"]}}}, "X"
        )


def test_raw_image_round_trips_mono_and_bgr(tmp_path: Path) -> None:
    mono, bgr = make_bundle(), make_bundle(frame_id=4, colour=True)
    path = tmp_path / "img.mcap"
    write(path, [mono, bgr])
    images = [(msg, dec) for topic, _, _, msg, dec in read(path) if topic == "/cam0/image"]
    assert len(images) == 2
    for (msg, img), b, enc in zip(images, [mono, bgr], ["mono8", "bgr8"], strict=True):
        src = b.context.image
        assert src is not None
        h, w = src.shape[:2]
        channels = 1 if src.ndim == 2 else 3
        assert (img.encoding, img.width, img.height, img.step) == (enc, w, h, w * channels)
        assert img.frame_id == "cam0"
        assert img.timestamp.ToNanoseconds() == b.context.stamp_ns
        assert msg.log_time == msg.publish_time == b.context.stamp_ns
        pixels = np.frombuffer(img.data, np.uint8).reshape(src.shape)
        np.testing.assert_array_equal(pixels, src)


def _xy(points: Any) -> np.ndarray:
    return np.array([(p.x, p.y) for p in points], dtype=float)


_REASON_RGB = {
    Reason.ACCEPTED: (0.0, 1.0, 0.0),  # green
    Reason.COST: (1.0, 0.55, 0.0),  # orange
    Reason.COLLISION: (1.0, 0.0, 0.0),  # red
    Reason.WIDTH: (1.0, 0.0, 1.0),  # magenta
    Reason.NO_OPPOSITE: (0.63, 0.63, 0.63),  # grey
}


def test_level_annotations_show_windows_and_candidates(bundle: PlanBundle, written: Path) -> None:
    (ann,) = by_topic(read(written))["/cam0/plan/level"]
    assert {kv.key: kv.value for kv in ann.metadata} == {"frame_id": "3"}
    loops = [p for p in ann.points if p.type == p.LINE_LOOP]
    boxes = [box for event in bundle.levels for box in event.windows_xyxy]
    assert len(loops) == len(boxes)
    for loop, (x0, y0, x1, y1) in zip(loops, boxes, strict=True):
        # Foxglove's origin is the top-left pixel's corner; the planner's is its centre.
        want = np.array([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]) + 0.5
        np.testing.assert_allclose(_xy(loop.points), want)
    dots = [p for p in ann.points if p.type == p.POINTS]
    assert sum(len(p.points) for p in dots) == sum(len(b) for b in bundle.candidates)
    by_key = {tuple(kv.value for kv in p.metadata): p for p in dots}  # part, level, reason
    assert len(by_key) == len(dots)
    for batch in bundle.candidates:
        for reason in Reason:
            sel = batch.reason == reason
            if sel.any():
                p = by_key[(str(batch.part_index), str(batch.level), reason.label)]
                c = p.outline_color
                assert (round(c.r, 2), round(c.g, 2), round(c.b, 2)) == _REASON_RGB[reason]
                assert all(0.0 <= v <= 1.0 for v in (c.r, c.g, c.b, c.a))
                np.testing.assert_allclose(_xy(p.points), batch.p1[sel] + 0.5)
    (caption,) = ann.texts
    assert caption.text.startswith(f"part 0 levels 1-{bundle.levels[-1].level}: ")


def test_every_part_and_level_is_in_the_one_overlay_of_its_plan(tmp_path: Path) -> None:
    """Foxglove's Image panel draws the latest message of an annotation topic (seeking looks
    back for it, in 100 ms steps): the levels were one message each, 1 ns apart, and only the
    last part's last level ever showed."""
    plan = parts_bundle()
    path = tmp_path / "parts.mcap"
    write(path, [plan, make_bundle(frame_id=8)])
    levels = by_topic(read(path))["/cam0/plan/level"]
    assert len(levels) == 2  # one a plan
    ann = levels[0]
    assert len({lv.part_index for lv in plan.levels}) == 3
    assert len({lv.level for lv in plan.levels}) >= 3
    loops = [p for p in ann.points if p.type == p.LINE_LOOP]
    assert len(loops) == sum(len(lv.windows_xyxy) for lv in plan.levels)
    # Windows lighter per level, as in the PNG overlay: one colour a level, blue first.
    at = 0
    colour_of: dict[int, tuple[float, float, float]] = {}
    for lv in plan.levels:
        for loop in loops[at : at + len(lv.windows_xyxy)]:
            c = loop.outline_color
            colour_of.setdefault(lv.level, (c.r, c.g, c.b))
            assert colour_of[lv.level] == (c.r, c.g, c.b)
        at += len(lv.windows_xyxy)
    ramp = [colour_of[level] for level in sorted(colour_of)]
    assert ramp[0][2] == 1.0
    assert ramp[0][0] < 0.5
    assert all(a[0] < b[0] for a, b in itertools.pairwise(ramp))
    dots = [p for p in ann.points if p.type == p.POINTS]
    assert sum(len(p.points) for p in dots) == sum(len(b) for b in plan.candidates)
    drawn = {
        (int(m["part_index"]), int(m["level"]))
        for m in ({kv.key: kv.value for kv in p.metadata} for p in dots)
    }
    assert drawn == {(b.part_index, b.level) for b in plan.candidates}
    assert sorted(t.text.split(" ")[1] for t in ann.texts) == ["0", "1", "2"]  # a caption each
    # The accepted candidates last: a later annotation is drawn over an earlier one, and an
    # accepted dot was hidden by a rejected neighbour's drawn after it.
    reasons = [{kv.key: kv.value for kv in p.metadata}["reason"] for p in dots]
    accepted = [r == Reason.ACCEPTED.label for r in reasons]
    assert any(accepted)
    assert not all(accepted)
    assert accepted == sorted(accepted)


def test_a_frame_without_parts_clears_the_previous_overlays(tmp_path: Path) -> None:
    """The Image panel keeps drawing an annotation topic's last message: a no_part plan wrote
    no level overlay, a planner error neither overlay, so the previous plan's windows and
    grasps stood over their frame."""
    empty = np.full((480, 640), 50, np.uint8)
    ctx = PlanContext("cam0", 9, STAMP + 9, empty, Gripper(), request_id="r9", sequence=9)
    rec = PlanRecorder(ctx)
    assert plan_grasp(empty, trace=rec).status == "no_part"
    failed_ctx = dataclasses.replace(ctx, frame_id=10, stamp_ns=STAMP + 10)
    failed = PlanBundle(failed_ctx, error=("planner_error", "part 0 touches the image border"))
    bundles = [make_bundle(), rec.bundle, make_bundle(frame_id=5), failed]
    path = tmp_path / "clear.mcap"
    write(path, bundles)
    topics = by_topic(read(path))
    assert len(topics["/cam0/image"]) == 4
    for topic in ("/cam0/plan/level", "/cam0/plan/result"):
        overlays = topics[topic]
        assert len(overlays) == 4, topic  # one with each frame
        for ann, b, drawn in zip(overlays, bundles, [True, False, True, False], strict=True):
            assert bool(ann.points) == drawn, topic
            assert not ann.circles
            assert ann.timestamp.ToNanoseconds() == b.context.stamp_ns
    headers = [[t.text for t in a.texts] for a in topics["/cam0/plan/result"]]
    assert headers[1] == ["frame 9: no_part"]
    assert headers[3] == ["frame 10: planner_error"]
    assert not topics["/cam0/plan/level"][1].texts


def test_annotations_carry_their_frame_stamp_everywhere(tmp_path: Path) -> None:
    """With "sync annotations" Foxglove's Image panel matches annotations to the image by the
    annotations' own timestamps (each annotation's, before ImageAnnotations had its own); they
    were 0, so a synced panel waited for annotations forever and showed no image."""
    plan = parts_bundle()
    path = tmp_path / "stamps.mcap"
    write(path, [plan])
    topics = by_topic(read(path))
    (image,) = topics["/cam0/image"]
    stamp = image.timestamp.ToNanoseconds()
    assert stamp == plan.context.stamp_ns
    for topic in ("/cam0/plan/level", "/cam0/plan/result"):
        for ann in topics[topic]:
            assert ann.timestamp.ToNanoseconds() == stamp
            inner = [*ann.circles, *ann.points, *ann.texts]
            assert len(inner) > 3
            assert {a.timestamp.ToNanoseconds() for a in inner} == {stamp}, topic


def test_text_labels_rise_from_their_position_inside_the_image(tmp_path: Path) -> None:
    """Foxglove anchors a TextAnnotation at its label's bottom-left corner. The labels were
    placed as if at their top-left: the frame's status line stood mostly above the image, the
    level captions 16 px above their part, or above the image for a part at its top edge."""
    plan = parts_bundle()
    path = tmp_path / "texts.mcap"
    write(path, [plan])
    topics = by_topic(read(path))
    assert plan.context.image is not None
    h, w = plan.context.image.shape[:2]
    texts = [
        t for topic in ("/cam0/plan/level", "/cam0/plan/result") for t in topics[topic][0].texts
    ]
    for t in texts:  # the whole label's height inside the image, its left edge too
        assert t.font_size > 0
        assert t.font_size <= t.position.y <= h, t.text
        assert 0.0 <= t.position.x < w, t.text
    (header,) = [t for t in topics["/cam0/plan/result"][0].texts if t.text.startswith("frame")]
    assert header.position.y - header.font_size <= 8.0  # at the top-left corner
    assert header.position.x <= 8.0
    bbox = {p.part_index: p.bbox for p in plan.parts}
    assert bbox[0][1] < 12  # the first part touches the top edge
    for t in topics["/cam0/plan/level"][0].texts:
        x, top = bbox[int(t.text.split(" ")[1])][:2]
        assert t.position.x == x + 0.5  # the box's left edge (Foxglove: pixel corners)
        if top >= t.font_size + 4:  # room above the box: the label's bottom just above it
            assert top - 8.0 <= t.position.y <= top + 0.5, t.text
        else:  # none: the label at the image's top, over the box
            assert t.position.y - t.font_size <= 1.0, t.text


def test_result_annotation_shows_axis_fingers_and_cost(bundle: PlanBundle, written: Path) -> None:
    (ann,) = by_topic(read(written))["/cam0/plan/result"]
    assert bundle.result is not None
    g = bundle.result.grasp
    assert g is not None
    strips = [p for p in ann.points if p.type == p.LINE_STRIP]
    loops = [p for p in ann.points if p.type == p.LINE_LOOP]
    assert len(strips) == 1
    np.testing.assert_allclose(_xy(strips[0].points), np.array([g.p1, g.p2]) + 0.5)
    u = (np.array(g.p2) - np.array(g.p1)) / math.dist(g.p1, g.p2)
    want1 = finger_corners(g.p1, (-u[0], -u[1]), bundle.context.gripper) + 0.5
    want2 = finger_corners(g.p2, (u[0], u[1]), bundle.context.gripper) + 0.5
    assert len(loops) == 2
    np.testing.assert_allclose(_xy(loops[0].points), want1)
    np.testing.assert_allclose(_xy(loops[1].points), want2)
    # The fingers lie outside the jaw gap: finger 1 beyond p1, finger 2 beyond p2.
    assert np.all((want1 - 0.5 - np.array(g.p1)) @ u <= 1e-9)
    assert np.all((want2 - 0.5 - np.array(g.p2)) @ u >= -1e-9)
    assert any(f"cost {g.cost:.3f}" in t.text for t in ann.texts)


def test_nan_is_null_in_json(bundle: PlanBundle, tmp_path: Path) -> None:
    at, batch = next((j, b) for j, b in enumerate(bundle.candidates) if b.scored.kept.size)
    s = batch.scored
    values = s.values.copy()
    values[2:4, 0] = np.nan  # p2
    values[s.VALUE_ROWS.index("cost"), 0] = np.inf
    nan_batch = dataclasses.replace(batch, scored=dataclasses.replace(s, values=values))
    candidates = list(bundle.candidates)
    candidates[at] = nan_batch
    nan_bundle = dataclasses.replace(bundle, candidates=candidates)
    path = tmp_path / "nan.mcap"
    write(path, [nan_bundle])
    trace = by_topic(read(path))["/quadgrasp/trace"]  # strict parsing: no NaN token
    (msg,) = [
        m
        for m in trace
        if m["kind"] == "candidates"
        and m["level"] == batch.level
        and m["part_index"] == batch.part_index
    ]
    i = int(s.kept[0])
    assert msg["p2"][i] == [None, None]
    assert msg["cost"][i] is None
    others = [j for j in range(len(batch)) if j != i]
    assert [msg["p2"][j] for j in others] == [
        [None if np.isnan(v) else v for v in batch.p2[j].tolist()] for j in others
    ]


def test_error_bundle_is_a_log_message(bundle: PlanBundle, tmp_path: Path) -> None:
    path = tmp_path / "err.mcap"
    write(path, [error_bundle(), bundle])
    topics = by_topic(read(path))
    (log,) = topics["/quadgrasp/log"]
    assert log.level == log.ERROR
    assert "unknown_camera" in log.message
    assert "cam9" in log.message
    assert log.name == "svc"
    assert log.timestamp.ToNanoseconds() > 0
    requests = topics["/quadgrasp/request"]
    assert [r["request_id"] for r in requests] == ["bad1", "r3"]
    assert requests[0]["image"] is None
    assert "/-/image" not in topics  # the refused request had no frame
    assert len(topics["/cam0/image"]) == 1
    assert len(topics["/quadgrasp/reply"]) == 1  # the error bundle has neither reply nor result


def test_a_plan_refused_after_planning_records_its_error_not_a_reply(tmp_path: Path) -> None:
    """part_not_found is decided after planning: the bundle has a result but the answer was
    the error. The result used to be written on /quadgrasp/reply as if it had been sent."""
    refused = make_bundle(frame_id=4)
    assert refused.result is not None
    refused.reply = None
    refused.error = ("part_not_found", "no part at index 9; the frame has parts 0..0")
    path = tmp_path / "refused.mcap"
    write(path, [refused])
    topics = by_topic(read(path))
    assert "/quadgrasp/reply" not in topics
    (log,) = topics["/quadgrasp/log"]
    assert "part_not_found" in log.message
    assert len(topics["/quadgrasp/trace"]) > 0  # what was planned is still in the trace


def test_log_times(tmp_path: Path) -> None:
    bundles = [make_bundle(frame_id=i) for i in (5, 6)]
    path = tmp_path / "times.mcap"
    before = time.time_ns()
    write(path, bundles)
    after = time.time_ns()
    decoded = read(path)
    frames = [m.log_time for t, _, _, m, _ in decoded if t == "/cam0/image"]
    assert frames == [b.context.stamp_ns for b in bundles]
    times = [m.log_time for t, _, _, m, _ in decoded if t != "/cam0/image"]
    assert all(before <= t <= after + 1000 for t in times)
    assert len(set(times)) == len(times)  # strictly increasing: one ns apart within a bundle
    assert times == sorted(times)  # in file order


def test_rotation_by_size(tmp_path: Path) -> None:
    bundles = [make_bundle(frame_id=i, size_hw=(240, 320)) for i in range(3)]
    path = tmp_path / "rot.mcap"
    writer = write(path, bundles, max_bytes=1)
    assert writer.paths == [
        path,
        tmp_path / "rot-0001.mcap",
        tmp_path / "rot-0002.mcap",
    ]
    assert writer.paths == [rotated_path(path, i, default_suffix=".mcap") for i in range(3)]
    assert sorted(tmp_path.iterdir()) == sorted(writer.paths)  # no empty trailing file
    frames: list[int] = []
    for p in writer.paths:
        decoded = read(p)  # each one finished: summary and footer
        topics = by_topic(decoded)
        assert len(topics["/cam0/image"]) == 1
        assert len(topics["/quadgrasp/request"]) == 1
        frames.extend(r["frame_id"] for r in topics["/quadgrasp/request"])
    assert frames == [0, 1, 2]


def test_rotation_keeps_the_newest_files(tmp_path: Path) -> None:
    # A recording left on for months must not fill the disk: keep_files=2 keeps the file
    # being written and the 2 finished before it.
    bundles = [make_bundle(frame_id=i, size_hw=(240, 320)) for i in range(5)]
    path = tmp_path / "kept.mcap"
    writer = write(path, bundles, max_bytes=1, keep_files=2)
    assert writer.paths == [rotated_path(path, i, default_suffix=".mcap") for i in range(5)]
    assert sorted(tmp_path.iterdir()) == sorted(writer.paths[-3:])
    frames = [
        r["frame_id"] for p in writer.paths[-3:] for r in by_topic(read(p))["/quadgrasp/request"]
    ]
    assert frames == [2, 3, 4]  # each kept file whole (summary, footer)
    with pytest.raises(ValueError, match="keep_files"):
        McapWriter(tmp_path / "x.mcap", keep_files=-1)


def test_rotation_by_duration(tmp_path: Path) -> None:
    path = tmp_path / "age.mcap"
    now = [100.0]
    writer = McapWriter(path, max_duration_s=60.0, clock=lambda: now[0])
    small = make_bundle(size_hw=(240, 320))
    writer.write(small)
    now[0] += 59.0
    writer.write(small)  # the same file: 59 s old
    writer.write(small)
    now[0] += 1.0
    writer.write(small)  # still the first file: its age is checked after writing, then closed
    assert writer.paths == [path]
    now[0] += 3600.0
    writer.write(small)  # the second file, opened for this bundle
    writer.close()
    assert writer.paths == [path, tmp_path / "age-0001.mcap"]
    assert [len(by_topic(read(p))["/cam0/image"]) for p in writer.paths] == [4, 1]


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_other_compressions(bundle: PlanBundle, tmp_path: Path, compression: str) -> None:
    path = tmp_path / f"{compression}.mcap"
    write(path, [bundle], compression=compression)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert {c.compression for c in summary.chunk_indexes} == {
        "" if compression == "none" else compression
    }
    assert len(by_topic(read(path))["/cam0/plan/level"]) == 1
    with pytest.raises(ValueError, match="compression"):
        McapWriter(tmp_path / "x.mcap", compression="gzip")


def test_close_is_idempotent_and_final(bundle: PlanBundle, tmp_path: Path) -> None:
    writer = McapWriter(tmp_path / "c.mcap")
    writer.close()
    writer.close()
    with pytest.raises(RuntimeError):
        writer.write(bundle)
    assert read(tmp_path / "c.mcap") == []  # an empty but valid file


def test_bad_image_is_refused_before_anything_is_written(
    bundle: PlanBundle, tmp_path: Path
) -> None:
    ctx = dataclasses.replace(bundle.context, image=np.zeros((4, 4), np.float32))
    writer = McapWriter(tmp_path / "bad.mcap")
    with pytest.raises(ValueError, match="uint8"):
        writer.write(dataclasses.replace(bundle, context=ctx))
    writer.write(bundle)
    writer.close()
    assert Counter(t for t, *_ in read(tmp_path / "bad.mcap"))["/quadgrasp/request"] == 1


@dataclasses.dataclass
class Recovered:
    """What StreamReader got out of a file until the first damaged record."""

    topics: dict[str, list[Message]]
    schemas: dict[str, Schema]
    error: Exception | None


def recover(path: Path) -> Recovered:
    """Read a file sequentially, as far as it goes."""
    channels: dict[int, str] = {}
    schemas: dict[str, Schema] = {}
    out: dict[str, list[Message]] = {}
    error: Exception | None = None
    with path.open("rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Schema):
                    schemas[record.name] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    out.setdefault(channels[record.channel_id], []).append(record)
        except Exception as exc:  # the truncated end: EndOfFile, or a cut chunk
            error = exc
    return Recovered(out, schemas, error)


def _seeking_reader_count(path: Path) -> int | None:
    """Messages the seeking reader gets, or None when it refuses the file."""
    with path.open("rb") as f:
        try:
            return sum(1 for _ in make_reader(f).iter_messages())
        except (McapError, ValueError, OSError, EOFError):
            return None


KILLED_WRITER = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, {root!r})
    sys.path.insert(0, {tests!r})
    from test_mcap_writer import make_bundle
    from service.sinks.mcap_writer import McapWriter

    bundles = [make_bundle(frame_id=i, size_hw=(240, 320)) for i in range(3)]
    writer = McapWriter(sys.argv[1], chunk_size=64 * 1024)
    for b in bundles:
        writer.write(b)
    print("written", flush=True)
    time.sleep(60)
    """
)


def test_killed_writer_leaves_a_recoverable_file(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    script = KILLED_WRITER.format(root=str(ROOT), tests=str(Path(__file__).parent))
    proc = subprocess.Popen(
        [sys.executable, "-c", script, str(path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        assert sel.select(timeout=60), "the writer process never reported"
        line = proc.stdout.readline()
        assert line.strip() == "written", proc.stderr.read() if proc.stderr else ""
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        for pipe in (proc.stdout, proc.stderr):
            if pipe is not None:
                pipe.close()
    assert proc.returncode == -signal.SIGKILL
    got = recover(path)
    topics = got.topics
    assert isinstance(got.error, McapError)  # no footer: the stream just ends
    # Every written plan is on disk whole: its chunk is finished when the plan is written.
    # (Before, each 240x320 frame (77 kB) closed a 64 kB chunk at once and the last plan's
    # reply and trace waited in memory for the next plan: the crash lost them.)
    assert len(topics["/cam0/image"]) == 3
    assert len(topics["/quadgrasp/reply"]) == 3
    assert len(topics["/quadgrasp/request"]) == 3
    decode = ProtobufDecoderFactory().decoder_for("protobuf", got.schemas["foxglove.RawImage"])
    assert decode is not None
    want = make_bundle(frame_id=2, size_hw=(240, 320)).context.image
    assert want is not None
    img = decode(topics["/cam0/image"][2].data)
    np.testing.assert_array_equal(np.frombuffer(img.data, np.uint8).reshape(240, 320), want)
    assert _seeking_reader_count(path) in (None, 0, 1, 2, 3)  # it may refuse; no crash


def test_file_cut_mid_chunk_recovers_the_chunks_before(tmp_path: Path) -> None:
    """A copy of a file still being written (never closed), then cut inside its last chunk."""
    path = tmp_path / "open.mcap"
    writer = McapWriter(path, chunk_size=16 * 1024)
    for i in range(4):
        writer.write(make_bundle(frame_id=i, size_hw=(240, 320)))
    data = path.read_bytes()  # flushed after each bundle: complete chunks are all here
    writer.close()
    whole = tmp_path / "whole.mcap"
    whole.write_bytes(data)
    got_whole = recover(whole)
    assert isinstance(got_whole.error, McapError)  # no footer
    assert len(got_whole.topics["/cam0/image"]) == 4
    assert len(got_whole.topics["/quadgrasp/reply"]) >= 3
    assert _seeking_reader_count(whole) is None  # the seeking reader refuses it

    # Where the chunks are: the finished file starts with the same bytes.
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    inside = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= len(data)]
    assert len(inside) >= 4
    last = inside[-1]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: last.chunk_start_offset + last.chunk_length // 2])
    with whole.open("rb") as f:
        in_chunks: list[list[Message]] = []
        with contextlib.suppress(McapError):
            for record in StreamReader(f, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    in_chunks.append([r for r in breakup_chunk(record) if isinstance(r, Message)])
    assert len(in_chunks) == len(inside)
    got_cut = recover(cut)
    assert got_cut.error is not None
    recovered = [m for msgs in got_cut.topics.values() for m in msgs]
    before_last = [m for msgs in in_chunks[:-1] for m in msgs]
    assert len(recovered) == len(before_last)  # every complete chunk, nothing of the cut one
    assert sorted((m.channel_id, m.sequence, m.log_time) for m in recovered) == sorted(
        (m.channel_id, m.sequence, m.log_time) for m in before_last
    )
    assert len(got_cut.topics["/cam0/image"]) >= 3


FULL_DISK_WRITER = textwrap.dedent(
    """
    import json, resource, signal, sys
    sys.path.insert(0, {root!r})
    sys.path.insert(0, {tests!r})
    from test_mcap_writer import make_bundle
    from service.sinks.mcap_writer import McapWriter

    # A full disk, then room again: writes past RLIMIT_FSIZE fail with EFBIG (SIGXFSZ
    # ignored), and raising the limit again frees the room.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    bundles = [make_bundle(frame_id=i, size_hw=(240, 320)) for i in range(9)]
    writer = McapWriter(sys.argv[1], chunk_size=64 * 1024)
    failed = []
    for i, b in enumerate(bundles):
        if i == 3:  # room for a file's header, not for a plan
            resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, hard))
        if i == 6:
            resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        try:
            writer.write(b)
        except OSError:
            failed.append(i)
    writer.close()
    print(json.dumps({{"failed": failed, "paths": [str(p) for p in writer.paths]}}))
    """
)


def test_a_full_disk_leaves_every_written_plan_readable(tmp_path: Path) -> None:
    # After a failed write the writer went on appending to the torn file: readers stopped at
    # the tear, and the plans written once the disk had room again were lost to them (the
    # footer still counted them). Now the torn file is left as a crash would leave it, and
    # the next plan starts the next file.
    path = tmp_path / "full.mcap"
    script = FULL_DISK_WRITER.format(root=str(ROOT), tests=str(Path(__file__).parent))
    out = subprocess.run(
        [sys.executable, "-c", script, str(path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    paths = [Path(p) for p in report["paths"]]
    assert report["failed"] == [3, 4, 5]
    assert paths[0] == path
    # Every plan that was written, once each, across the files: 0-2 in the first (torn by
    # plan 3), 6-8 in the last, which ends with its summary.
    frames = []
    for p in paths:
        requests = recover(p).topics.get("/quadgrasp/request", [])
        frames += [json.loads(m.data)["frame_id"] for m in requests]
    assert sorted(frames) == [0, 1, 2, 6, 7, 8]
    assert mcap_topic_counts(paths[-1])["/quadgrasp/request"] == 3
