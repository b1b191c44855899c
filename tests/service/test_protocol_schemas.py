"""The JSON Schemas of docs/schemas/ against protocol.py, the planner and docs/protocol.md.

(a) every schema is a valid draft 2020-12 schema whose references resolve; (b) what
``quadgrasp_client.protocol`` produces, and a real plan reply, validates; (c) invalid messages
are refused by the schema and by protocol.py's decoders alike; and the schemas agree with the
code's constants (encodings, error codes, limits, planner fields and defaults).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import sys
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from jsonschema import Draft202012Validator
from referencing import Registry, Resource

ROOT = Path(__file__).resolve().parents[2]
SCHEMAS = ROOT / "docs" / "schemas"
PROTOCOL_MD = ROOT / "docs" / "protocol.md"

try:
    import quadgrasp_client  # noqa: F401
except ImportError:  # not pip-installed (yet): use the source tree
    sys.path.insert(0, str(ROOT / "clients" / "python"))

from quadgrasp_client import errors as qerrors  # noqa: E402
from quadgrasp_client.errors import ProtocolError  # noqa: E402
from quadgrasp_client.protocol import (  # noqa: E402
    ENCODINGS,
    ERROR_CODES,
    GRIPPER_MM_FIELDS,
    MAX_INT,
    MAX_NAME_LENGTH,
    MAX_REQUEST_BYTES,
    MAX_SIDE_PX,
    PROTOCOL_VERSION,
    FrameInfo,
    PlanRequest,
    error_payload,
)

import planner_core  # noqa: E402
from planner_core import scenes  # noqa: E402
from service.calibration import TableMapping  # noqa: E402
from service.table import GripperSpec, describe_in_table  # noqa: E402

NAMES = ("frame_attachment", "plan_request", "plan_reply", "error_reply", "health_reply")
STAMP = 1_767_225_600_000_000_000


@cache
def schema(name: str) -> dict[str, Any]:
    """The parsed schema ``docs/schemas/{name}.schema.json``."""
    loaded: dict[str, Any] = json.loads((SCHEMAS / f"{name}.schema.json").read_text("utf-8"))
    return loaded


@cache
def registry() -> Registry[Any]:
    """Every schema, under its file name (the relative ``$id`` and ``$ref`` targets)."""
    return Registry().with_resources(
        (f"{n}.schema.json", Resource.from_contents(schema(n))) for n in NAMES
    )


@cache
def validator(name: str) -> Draft202012Validator:
    """A validator for schema ``name`` that resolves the cross-file references."""
    return Draft202012Validator(schema(name), registry=registry())


def strict_loads(data: bytes | str) -> Any:
    """RFC 8259 JSON only: NaN, Infinity and numbers overflowing to infinity raise ValueError."""

    def refuse_constant(name: str) -> Any:
        raise ValueError(f"{name} is not JSON")

    def finite_float(text: str) -> float:
        value = float(text)
        if not math.isfinite(value):
            raise ValueError(f"{text} overflows")
        return value

    return json.loads(data, parse_constant=refuse_constant, parse_float=finite_float)


def schema_accepts(name: str, data: bytes) -> bool:
    """Whether ``data`` is JSON that validates against schema ``name``."""
    try:
        obj = strict_loads(data)
    except ValueError:
        return False
    return bool(validator(name).is_valid(obj))


def assert_valid(name: str, obj: Any) -> None:
    """Validate ``obj`` against schema ``name``, listing every error on failure."""
    problems = [
        f"{'/'.join(map(str, e.absolute_path)) or '<root>'}: {e.message}"
        for e in validator(name).iter_errors(obj)
    ]
    assert not problems, f"{name}: " + "; ".join(problems)


def encode(obj: Any) -> bytes:
    """Compact JSON bytes of ``obj``."""
    return json.dumps(obj, separators=(",", ":")).encode()


def reply_of(
    result: planner_core.PlanResult, *, mapping: TableMapping | None = None, **extra: Any
) -> dict[str, Any]:
    """A plan reply as the service builds it: the result dict plus the request's context."""
    reply = result.to_dict()
    describe_in_table(reply, mapping=mapping, gripper=GripperSpec(planner_core.Gripper()))
    reply.update(
        {
            "v": PROTOCOL_VERSION,
            "request_id": "ctl-0001",
            "camera": "cam0",
            "frame_id": 42,
            "stamp_ns": STAMP,
            "service_id": "svc-a",
        }
    )
    reply["timing_ms"].update({"decode": 0.4, "plan": 3.9, "encode": 0.1})
    reply.update(extra)
    return reply


# (a) the schemas themselves -------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_schema_is_valid_draft_2020_12(name: str) -> None:
    """Each schema validates against the 2020-12 metaschema and names itself by file."""
    s = schema(name)
    Draft202012Validator.check_schema(s)
    assert s["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert s["$id"] == f"{name}.schema.json"
    assert s["type"] == "object"


def test_no_stray_schema_files() -> None:
    """docs/schemas holds exactly the five message schemas."""
    assert sorted(p.name for p in SCHEMAS.iterdir()) == sorted(f"{n}.schema.json" for n in NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_schema_examples_validate(name: str) -> None:
    """The ``examples`` embedded in a schema (if any) validate, references resolving."""
    for example in schema(name).get("examples", []):
        assert_valid(name, example)


def test_protocol_md_examples_validate() -> None:
    """Every JSON example of docs/protocol.md tagged ``<!-- schema: NAME -->`` validates,
    and every schema has at least one."""
    text = PROTOCOL_MD.read_text("utf-8")
    blocks = re.findall(r"<!-- schema: (\w+) -->\s*```json\n(.*?)```", text, re.DOTALL)
    seen = {name for name, _ in blocks}
    assert seen == set(NAMES)
    for name, body in blocks:
        assert_valid(name, strict_loads(body))
    for name in NAMES:
        assert f"schemas/{name}.schema.json" in text, f"protocol.md does not link {name}"


# (b) what protocol.py and the planner produce validates ----------------------------------------

FRAMES = [
    FrameInfo(encoding="bgr8", frame_id=42, stamp_ns=STAMP, width=640, height=480),
    FrameInfo(encoding="rgb8", frame_id=0, stamp_ns=0, width=1, height=1),
    FrameInfo(encoding="mono8", frame_id=MAX_INT, stamp_ns=MAX_INT, width=32768, height=32768),
    FrameInfo(encoding="png", frame_id=7, stamp_ns=STAMP),
    FrameInfo(encoding="jpeg", frame_id=8, stamp_ns=STAMP, width=1920, height=1080),
]


@pytest.mark.parametrize("info", FRAMES, ids=lambda f: f.encoding)
def test_frame_info_validates_and_round_trips(info: FrameInfo) -> None:
    """FrameInfo.to_json() is a valid frame attachment, and decodes back to itself."""
    assert_valid("frame_attachment", strict_loads(info.to_json()))
    assert FrameInfo.from_json(info.to_json()) == info


REQUESTS = [
    PlanRequest(camera="cam0"),
    PlanRequest(camera="cam_0-A", frame_id=0, part=0, request_id=""),
    PlanRequest(
        camera="c" * MAX_NAME_LENGTH,
        frame_id=MAX_INT,
        part=1_000_000,
        gripper={"max_opening_px": 180.0, "finger_width_px": 20, "finger_thickness_px": 8.5},
        config={
            "max_level": 4,
            "early_stop": False,
            "segmentation": "otsu",
            "accept_cost": 0.6,
            "local_block_px": 51,
            "on_clipped_part": "skip",
        },
        request_id="r" * 128,
    ),
    PlanRequest(camera="bench", request_id="ctl-3", image=FRAMES[0]),
    PlanRequest(camera="bench", image=FRAMES[3]),
]


@pytest.mark.parametrize("request_", REQUESTS, ids=["minimal", "ids", "full", "raw", "png"])
def test_plan_request_validates_and_round_trips(request_: PlanRequest) -> None:
    """PlanRequest.to_json() is a valid request, and decodes back to itself."""
    payload = request_.to_json()
    assert len(payload) <= MAX_REQUEST_BYTES
    assert_valid("plan_request", strict_loads(payload))
    assert PlanRequest.from_json(payload) == request_


@pytest.mark.parametrize("code", ERROR_CODES)
def test_error_payload_validates(code: str) -> None:
    """error_payload() for every code is a valid error reply."""
    assert_valid("error_reply", strict_loads(error_payload(code, f"something {code}")))


def test_real_plan_reply_validates() -> None:
    """A reply built from a real plan (circle demo scene) validates, as JSON too."""
    result = planner_core.plan_grasp(scenes.demo_scene("circle").image)
    assert result.status == "ok"
    reply = reply_of(result)
    assert_valid("plan_reply", reply)
    assert_valid("plan_reply", strict_loads(json.dumps(reply)))
    assert_valid("plan_reply", reply_of(result, request_id=None, extra_field={"x": 1}))
    # A calibrated camera's reply: grasps in table mm beside the pixels.
    mm = TableMapping(np.array([[0.5, 0.0, -160.0], [0.0, -0.5, 120.0], [0.0, 0.0, 1.0]]))
    calibrated = reply_of(result, mapping=mm)
    assert calibrated["calibrated"] is True
    assert calibrated["grasp_in_table"]["width_mm"] == pytest.approx(
        calibrated["grasp"]["width_px"] / 2
    )
    assert_valid("plan_reply", calibrated)
    assert not validator("plan_reply").is_valid(reply_of(result, mapping=mm, gripper_units="in"))


def test_no_part_and_no_grasp_replies_validate() -> None:
    """The replies of the other two statuses validate; an inconsistent status does not."""
    empty = planner_core.plan_grasp(np.full((96, 128), 50, np.uint8))
    assert empty.status == "no_part"
    assert_valid("plan_reply", reply_of(empty))
    hopeless = planner_core.plan_grasp(
        scenes.demo_scene("square").image, config=planner_core.PlannerConfig(accept_cost=1e-9)
    )
    assert hopeless.status == "no_grasp"
    assert_valid("plan_reply", reply_of(hopeless))
    assert not validator("plan_reply").is_valid(reply_of(hopeless, status="ok"))
    assert not validator("plan_reply").is_valid(reply_of(empty, status="no_grasp"))


@pytest.mark.parametrize(
    ("change", "value"),
    [
        ("v", 2),
        ("camera", "cam/0"),
        ("frame_id", -1),
        ("stamp_ns", 1.5),
        ("status", "maybe"),
        ("timing_ms", {"segment": 1.0, "search": 1.0, "total": 2.0}),
        ("grasp", {"p1": [0, 0]}),
    ],
)
def test_broken_plan_reply_is_rejected(change: str, value: Any) -> None:
    """The reply schema is not vacuous: wrong values and missing timing keys fail."""
    reply = reply_of(planner_core.plan_grasp(scenes.demo_scene("circle").image))
    reply[change] = value
    assert not validator("plan_reply").is_valid(reply)
    del reply[change]
    assert not validator("plan_reply").is_valid(reply)


def test_service_health_validates() -> None:
    """What the service's health queryable answers (no session needed) validates."""
    from service.config import ServiceConfig
    from service.server import GraspService

    config = ServiceConfig.load(ROOT / "docker" / "service.toml")
    health = GraspService(config).health()
    assert_valid("health_reply", strict_loads(json.dumps(health)))
    assert not validator("health_reply").is_valid({**health, "cell": "cell 0"})
    assert not validator("health_reply").is_valid({**health, "errors": -1})
    assert not validator("health_reply").is_valid({**health, "errors_by_code": {"oops": 1}})


def test_service_plan_reply_validates() -> None:
    """The service's handler, fed a stored PNG frame, replies with a valid plan reply, and
    with wire codes the error schema knows."""
    import cv2

    from service.config import ServiceConfig
    from service.errors import RequestError
    from service.frames import FrameStore, StoredFrame
    from service.handler import handle_plan

    config = ServiceConfig.load(ROOT / "docker" / "service.toml")
    store = FrameStore(config.frames_per_camera)
    ok, png = cv2.imencode(".png", scenes.demo_scene("hexagon").image)
    assert ok
    store.put("cam0", StoredFrame(png.tobytes(), FrameInfo("png", frame_id=3, stamp_ns=STAMP)))
    for request_ in (PlanRequest(camera="cam0", request_id="a"), PlanRequest("cam0", part=0)):
        payload, body = handle_plan(request_.to_json(), None, store=store, config=config)
        assert_valid("plan_reply", strict_loads(payload))
        assert (body["frame_id"], body["request_id"]) == (3, request_.request_id)
    for bad in (PlanRequest("cam9"), PlanRequest("cam0", frame_id=4), PlanRequest("cam0", part=5)):
        with pytest.raises(RequestError) as excinfo:
            handle_plan(bad.to_json(), None, store=store, config=config)
        assert_valid("error_reply", strict_loads(error_payload(excinfo.value.code, "x")))


# the schemas agree with the code --------------------------------------------------------------


def test_request_fields_match_protocol() -> None:
    """The request schema's fields are PlanRequest's plus ``v``; the image is a FrameInfo."""
    props = schema("plan_request")["properties"]
    assert set(props) == {f.name for f in dataclasses.fields(PlanRequest)} | {"v"}
    assert props["v"]["const"] == PROTOCOL_VERSION
    assert {"$ref": "frame_attachment.schema.json"} in props["image"]["anyOf"]
    frame_props = schema("frame_attachment")["properties"]
    assert set(frame_props) == {f.name for f in dataclasses.fields(FrameInfo)}
    assert tuple(frame_props["encoding"]["enum"]) == ENCODINGS
    for side in ("width", "height"):
        assert frame_props[side]["maximum"] == MAX_SIDE_PX
    for key in ("frame_id", "stamp_ns"):
        assert frame_props[key]["maximum"] == MAX_INT
    assert schema("plan_request")["$defs"]["name"]["maxLength"] == MAX_NAME_LENGTH


@pytest.mark.parametrize(
    ("key", "cls"), [("gripper", planner_core.Gripper), ("config", planner_core.PlannerConfig)]
)
def test_override_fields_match_planner(key: str, cls: type) -> None:
    """The override objects list exactly the planner's fields, with its defaults."""
    props = schema("plan_request")["properties"][key]["properties"]
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    if key == "gripper":
        # The sizes may also be given in mm (no defaults: px is the default unit).
        assert {k: props.pop(k).get("default") for k in GRIPPER_MM_FIELDS} == dict.fromkeys(
            GRIPPER_MM_FIELDS
        )
    assert set(props) == set(defaults)
    assert {name: p["default"] for name, p in props.items()} == defaults
    cls(**{name: p["default"] for name, p in props.items()})  # the defaults are valid


def test_error_codes_match_errors_module() -> None:
    """The error schema's codes are protocol.ERROR_CODES and errors.ERROR_CLASSES."""
    codes = schema("error_reply")["properties"]["code"]["enum"]
    assert tuple(codes) == ERROR_CODES
    assert set(codes) == set(qerrors.ERROR_CLASSES)


# (c) invalid messages: refused by the schema and by the decoders -------------------------------


def req(**fields: Any) -> bytes:
    """A request with ``v`` and ``camera`` set, then ``fields`` applied (None deletes)."""
    obj: dict[str, Any] = {"v": 1, "camera": "cam0"}
    for key, value in fields.items():
        if value is None:
            obj.pop(key, None)
        else:
            obj[key] = value
    return encode(obj)


RAW_FRAME = {"encoding": "mono8", "frame_id": 1, "stamp_ns": STAMP, "width": 4, "height": 3}

BAD_REQUESTS: dict[str, tuple[bytes, str]] = {
    "unknown field": (req(frame=3), "bad_request"),
    "typo of a field": (req(requestid="x"), "bad_request"),
    "camera not a string": (req(camera=5), "bad_request"),
    "camera with slash": (req(camera="cam/0"), "bad_request"),
    "camera with star": (req(camera="cam*"), "bad_request"),
    "camera with space": (req(camera="cam 0"), "bad_request"),
    "camera with newline": (req(camera="cam0\n"), "bad_request"),
    "camera empty": (req(camera=""), "bad_request"),
    "camera too long": (req(camera="c" * (MAX_NAME_LENGTH + 1)), "bad_request"),
    "camera missing": (req(camera=None), "bad_request"),
    "v missing": (req(v=None), "bad_request"),
    "v 2": (req(v=2), "bad_request"),
    "v string": (req(v="1"), "bad_request"),
    "frame_id string": (req(frame_id="3"), "bad_request"),
    "frame_id negative": (req(frame_id=-1), "bad_request"),
    "frame_id fractional": (req(frame_id=1.5), "bad_request"),
    "frame_id bool": (req(frame_id=True), "bad_request"),
    "frame_id too big": (req(frame_id=MAX_INT + 1), "bad_request"),
    "part too big": (req(part=1_000_001), "bad_request"),
    "gripper not an object": (req(gripper=[180]), "bad_request"),
    "config not an object": (req(config="fast"), "bad_request"),
    "request_id too long": (req(request_id="r" * 129), "bad_request"),
    "request_id number": (req(request_id=7), "bad_request"),
    "image not an object": (req(image="png"), "bad_request"),
    "NaN": (b'{"v":1,"camera":"cam0","gripper":{"max_opening_px":NaN}}', "bad_request"),
    "Infinity": (b'{"v":1,"camera":"cam0","config":{"accept_cost":Infinity}}', "bad_request"),
    "-Infinity": (b'{"v":1,"camera":"cam0","config":{"a_curvature":-Infinity}}', "bad_request"),
    "overflow to infinity": (
        b'{"v":1,"camera":"cam0","gripper":{"finger_width_px":1e999}}',
        "bad_request",
    ),
    "not JSON": (b'{"v":1,"camera":', "bad_request"),
    "not UTF-8": (b'{"v":1,"camera":"\xff"}', "bad_request"),
    "not an object": (b"[1]", "bad_request"),
    "image unknown field": (req(image={**RAW_FRAME, "stride": 4}), "bad_image"),
    "image unknown encoding": (req(image={**RAW_FRAME, "encoding": "tiff"}), "bad_image"),
    "image raw without width": (req(image={**RAW_FRAME, "width": None}), "bad_image"),
    "image raw without height": (
        req(image={k: v for k, v in RAW_FRAME.items() if k != "height"}),
        "bad_image",
    ),
    "image width 0": (req(image={**RAW_FRAME, "width": 0}), "bad_image"),
    "image height too big": (req(image={**RAW_FRAME, "height": MAX_SIDE_PX + 1}), "bad_image"),
    "image frame_id negative": (req(image={**RAW_FRAME, "frame_id": -1}), "bad_image"),
}


@pytest.mark.parametrize("case", list(BAD_REQUESTS))
def test_bad_request_is_refused_by_schema_and_decoder(case: str) -> None:
    """Each invalid request fails the schema and PlanRequest.from_json, with the right code."""
    payload, code = BAD_REQUESTS[case]
    assert not schema_accepts("plan_request", payload)
    with pytest.raises(ProtocolError) as excinfo:
        PlanRequest.from_json(payload)
    assert excinfo.value.code == code


def frame(**fields: Any) -> bytes:
    """A raw frame attachment with ``fields`` applied (None deletes)."""
    obj = {**RAW_FRAME, **fields}
    return encode({k: v for k, v in obj.items() if v is not None})


BAD_FRAMES: dict[str, bytes] = {
    "unknown field": frame(stride=4),
    "unknown encoding": frame(encoding="tiff"),
    "encoding missing": frame(encoding=None),
    "encoding wrong case": frame(encoding="BGR8"),
    "raw without width": frame(width=None),
    "raw without height": frame(height=None),
    "raw with null width": b'{"encoding":"bgr8","frame_id":1,"stamp_ns":1,"width":null,"height":2}',
    "width 0": frame(width=0),
    "width too big": frame(width=MAX_SIDE_PX + 1),
    "height string": frame(height="3"),
    "frame_id negative": frame(frame_id=-1),
    "frame_id string": frame(frame_id="1"),
    "stamp_ns fractional": frame(stamp_ns=0.5),
    "stamp_ns too big": frame(stamp_ns=MAX_INT + 1),
    "NaN": b'{"encoding":"png","frame_id":1,"stamp_ns":NaN}',
    "not JSON": b"encoding=png",
    "not an object": b'"png"',
}


@pytest.mark.parametrize("case", list(BAD_FRAMES))
def test_bad_frame_attachment_is_refused_by_schema_and_decoder(case: str) -> None:
    """Each invalid attachment fails the schema and FrameInfo.from_json (code bad_image)."""
    data = BAD_FRAMES[case]
    assert not schema_accepts("frame_attachment", data)
    with pytest.raises(ProtocolError) as excinfo:
        FrameInfo.from_json(data)
    assert excinfo.value.code == "bad_image"


def test_missing_attachment_is_bad_image() -> None:
    """A frame without attachment cannot be described."""
    with pytest.raises(ProtocolError) as excinfo:
        FrameInfo.from_json(None)
    assert excinfo.value.code == "bad_image"


def test_limits_the_schema_cannot_express() -> None:
    """Sizes and integer spelling are enforced by the decoder alone (documented as such)."""
    huge = req(request_id="r", config={"pad": "x" * MAX_REQUEST_BYTES})
    with pytest.raises(ProtocolError, match="at most"):
        PlanRequest.from_json(huge)
    with pytest.raises(ProtocolError, match="no payload"):
        PlanRequest.from_json(b"")
    with pytest.raises(ProtocolError) as excinfo:
        FrameInfo.from_json(frame(pad="x" * 4096))
    assert excinfo.value.code == "bad_image"
    # JSON Schema's "integer" admits 1.0; the decoder does not.
    assert schema_accepts("plan_request", req(frame_id=1.0))
    with pytest.raises(ProtocolError):
        PlanRequest.from_json(req(frame_id=1.0))


@pytest.mark.parametrize(
    ("key", "overrides"),
    [
        ("gripper", {"max_opening": 180}),
        ("gripper", {"max_opening_px": 0}),
        ("gripper", {"max_opening_px": "wide"}),
        ("config", {"max_level": 11}),
        ("config", {"local_block_px": 100}),
        ("config", {"segmentation": "watershed"}),
        ("config", {"early_stop": 1}),
        ("config", {"accept_costs": 0.5}),
    ],
)
def test_bad_overrides_are_refused_by_schema_and_planner(
    key: str, overrides: dict[str, Any]
) -> None:
    """Override values pass protocol.py untouched; the schema and the planner refuse them."""
    payload = req(**{key: overrides})
    assert not schema_accepts("plan_request", payload)
    request_ = PlanRequest.from_json(payload)
    cls = planner_core.Gripper if key == "gripper" else planner_core.PlannerConfig
    with pytest.raises(planner_core.InvalidConfigError):
        cls.from_dict(request_.gripper if key == "gripper" else request_.config)


def test_v_true_is_refused_by_decoder() -> None:
    """``"v": true`` is not version 1; the schema refuses it, the decoder should too."""
    assert not schema_accepts("plan_request", req(v=True))
    with pytest.raises(ProtocolError):
        PlanRequest.from_json(req(v=True))


def test_top_k_limit_is_the_planners() -> None:
    """The client cannot import planner_core, so it has its own copy of the top_k limit."""
    from quadgrasp_client.protocol import MAX_TOP_K

    from planner_core.config import MAX_TOP_K as PLANNER_MAX_TOP_K

    assert MAX_TOP_K == PLANNER_MAX_TOP_K
    assert schema("plan_request")["properties"]["top_k"]["maximum"] == MAX_TOP_K
