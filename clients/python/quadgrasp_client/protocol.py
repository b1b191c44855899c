"""The wire contract, shared by the client and the service (see docs/protocol.md).

Key expressions (``prefix`` defaults to ``quadgrasp``; names match ``[A-Za-z0-9_-]+``):

- ``{prefix}/{cell}/camera/{camera}/image``: camera frames (put)
- ``{prefix}/{cell}/plan/{service_id}``: plan queries (queryable)
- ``{prefix}/{cell}/service/{service_id}``: liveliness token of a service instance
- ``{prefix}/{cell}/result``: every reply, for monitors (put)
- ``{prefix}/{cell}/health/{service_id}``: health queries (queryable)

Everything here is pure: bytes and dicts in, validated dataclasses out, or a
:class:`~quadgrasp_client.errors.ProtocolError` naming the problem.
"""

from __future__ import annotations

import json
import math
import numbers
import re
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np

from quadgrasp_client.errors import ProtocolError

PROTOCOL_VERSION = 1
DEFAULT_PREFIX = "quadgrasp"
NAME_PATTERN = re.compile(r"[A-Za-z0-9_-]+")
MAX_NAME_LENGTH = 64
MAX_SIDE_PX = 32768
MAX_REQUEST_BYTES = 64 * 1024
# JSON integers beyond this are refused: they cannot be frame ids or nanosecond stamps.
MAX_INT = 2**63 - 1

Encoding = Literal["mono8", "bgr8", "rgb8", "png", "jpeg"]
ENCODINGS: tuple[str, ...] = get_args(Encoding)
RAW_CHANNELS = {"mono8": 1, "bgr8": 3, "rgb8": 3}
ERROR_CODES = (
    "bad_request",
    "unknown_camera",
    "frame_not_found",
    "bad_image",
    "planner_error",
    "busy",
    "too_large",
    "part_not_found",
    "internal",
)
MAX_TOP_K = 32
PartKind = Literal["index", "near_px", "near_mm", "roi_px", "roi_mm"]
PART_KINDS: tuple[str, ...] = get_args(PartKind)
# Gripper sizes a request may give in millimetres (converted per part by the service).
GRIPPER_MM_FIELDS = ("max_opening_mm", "finger_width_mm", "finger_thickness_mm")


def check_name(kind: str, value: object) -> str:
    """Return ``value`` if it is a valid cell/camera/service name, else raise ProtocolError.

    Names are interpolated into key expressions, so nothing but ``[A-Za-z0-9_-]`` (1..64
    characters) is accepted: no ``/``, ``*``, ``$`` or ``?`` can widen a key.
    """
    if not isinstance(value, str) or not NAME_PATTERN.fullmatch(value):
        raise ProtocolError(f"invalid {kind} name {value!r}: must match [A-Za-z0-9_-]+")
    if len(value) > MAX_NAME_LENGTH:
        raise ProtocolError(f"invalid {kind} name: longer than {MAX_NAME_LENGTH} characters")
    return value


def check_prefix(prefix: object) -> str:
    """A key prefix: one or more valid names joined by ``/``."""
    if not isinstance(prefix, str) or not prefix:
        raise ProtocolError(f"invalid key prefix {prefix!r}")
    for part in prefix.split("/"):
        check_name("prefix segment", part)
    return prefix


@dataclass(frozen=True)
class Keys:
    """The key expressions of one cell."""

    cell: str
    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        check_name("cell", self.cell)
        check_prefix(self.prefix)

    @property
    def base(self) -> str:
        """``{prefix}/{cell}``."""
        return f"{self.prefix}/{self.cell}"

    def camera(self, camera: str) -> str:
        """Where ``camera`` puts its frames."""
        return f"{self.base}/camera/{check_name('camera', camera)}/image"

    @property
    def cameras(self) -> str:
        """Every camera of the cell (subscription)."""
        return f"{self.base}/camera/*/image"

    def plan(self, service_id: str) -> str:
        """The plan queryable of one service instance."""
        return f"{self.base}/plan/{check_name('service', service_id)}"

    @property
    def plan_any(self) -> str:
        """Every plan queryable of the cell."""
        return f"{self.base}/plan/*"

    def service(self, service_id: str) -> str:
        """The liveliness token of one service instance."""
        return f"{self.base}/service/{check_name('service', service_id)}"

    @property
    def services(self) -> str:
        """Every liveliness token of the cell."""
        return f"{self.base}/service/*"

    @property
    def result(self) -> str:
        """Where the service also puts every reply (errors as ``{"error": {...}}``)."""
        return f"{self.base}/result"

    def health(self, service_id: str) -> str:
        """The health queryable of one service instance."""
        return f"{self.base}/health/{check_name('service', service_id)}"

    def camera_of(self, key: str) -> str:
        """The camera name in a frame key of this cell; ProtocolError if it is not one."""
        head, tail = f"{self.base}/camera/", "/image"
        if not (key.startswith(head) and key.endswith(tail)):
            raise ProtocolError(f"not a camera key of cell {self.cell!r}: {key!r}")
        return check_name("camera", key[len(head) : -len(tail)])

    def service_of(self, key: str) -> str:
        """The service id in a liveliness key of this cell."""
        head = f"{self.base}/service/"
        if not key.startswith(head):
            raise ProtocolError(f"not a service key of cell {self.cell!r}: {key!r}")
        return check_name("service", key[len(head) :])


def _json_object(data: bytes | bytearray | memoryview, what: str, limit: int) -> dict[str, Any]:
    """Parse UTF-8 JSON that must be an object, within ``limit`` bytes."""
    if len(data) > limit:
        raise ProtocolError(
            f"{what} is {len(data)} bytes; at most {limit} are accepted", code="too_large"
        )
    try:
        value = json.loads(bytes(data).decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ProtocolError(f"{what} is not UTF-8 JSON: {exc}") from exc
    if not isinstance(value, dict):
        raise ProtocolError(f"{what} must be a JSON object, got {type(value).__name__}")
    return value


def _finite(x: float) -> bool:
    """A finite number within float range (a 400-digit JSON integer is not)."""
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


def _no_constant(name: str) -> Any:
    """Refuse NaN and Infinity, which are not JSON."""
    raise ProtocolError(f"{name} is not valid JSON")


def _int(obj: dict[str, Any], key: str, what: str, *, lo: int = 0, hi: int = MAX_INT) -> int:
    """A required integer field within [lo, hi]."""
    value = obj.get(key)
    if not isinstance(value, int) or isinstance(value, bool):
        raise ProtocolError(f"{what}.{key} must be an integer, got {value!r}"[:200])
    if not lo <= value <= hi:
        raise ProtocolError(f"{what}.{key}={value} is outside [{lo}, {hi}]"[:200])
    return value


def _optional_int(obj: dict[str, Any], key: str, what: str, **bounds: int) -> int | None:
    """An optional integer field (absent or null is None)."""
    return None if obj.get(key) is None else _int(obj, key, what, **bounds)


def _unknown_keys(obj: dict[str, Any], allowed: set[str], what: str) -> None:
    """Refuse fields that the contract does not define (typos would be silently ignored)."""
    extra = sorted(set(obj) - allowed)
    if extra:
        raise ProtocolError(f"{what} has unknown fields {extra}; allowed: {sorted(allowed)}"[:300])


def _plain_int(value: object) -> object:
    """An integer as a Python int (numpy's too: an index or count computed with numpy);
    anything else, bools included, as it is (for the caller's check to refuse)."""
    if isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_):
        return int(value)
    return value


@dataclass(frozen=True)
class FrameInfo:
    """What a camera frame's attachment says about its payload.

    Attributes
    ----------
    encoding : {"mono8", "bgr8", "rgb8", "png", "jpeg"}
    width, height : int or None
        Pixels; required for raw encodings (payload = height*width*channels bytes, row-major).
    frame_id : int
        The camera's frame counter (>= 0).
    stamp_ns : int
        Capture time, nanoseconds since the Unix epoch (>= 0).
    """

    encoding: Encoding
    frame_id: int
    stamp_ns: int
    width: int | None = None
    height: int | None = None

    def __post_init__(self) -> None:
        if self.encoding not in ENCODINGS:
            raise ProtocolError(
                f"unknown encoding {self.encoding!r}; one of {ENCODINGS}", code="bad_image"
            )
        for name in ("frame_id", "stamp_ns"):
            value = _plain_int(getattr(self, name))
            object.__setattr__(self, name, value)
            if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= MAX_INT:
                raise ProtocolError(
                    f"{name} must be an integer in [0, 2**63), got {value!r}", code="bad_image"
                )
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is not None and (
                not isinstance(value, int)
                or isinstance(value, bool)
                or not 1 <= value <= MAX_SIDE_PX
            ):
                raise ProtocolError(
                    f"{name} must be an integer in [1, {MAX_SIDE_PX}], got {value!r}",
                    code="bad_image",
                )
        if self.encoding in RAW_CHANNELS and (self.width is None or self.height is None):
            raise ProtocolError(
                f"encoding {self.encoding} needs width and height", code="bad_image"
            )

    @property
    def raw_size(self) -> int | None:
        """Bytes a raw payload must have (None for compressed encodings)."""
        if self.encoding not in RAW_CHANNELS or self.width is None or self.height is None:
            return None
        return self.width * self.height * RAW_CHANNELS[self.encoding]

    def to_json(self) -> bytes:
        """The attachment bytes."""
        obj: dict[str, Any] = {
            "encoding": self.encoding,
            "frame_id": self.frame_id,
            "stamp_ns": self.stamp_ns,
        }
        if self.width is not None:
            obj["width"] = self.width
        if self.height is not None:
            obj["height"] = self.height
        return json.dumps(obj, separators=(",", ":")).encode()

    @staticmethod
    def from_obj(obj: dict[str, Any], what: str = "frame") -> FrameInfo:
        """Validate a decoded attachment object."""
        try:
            _unknown_keys(obj, {"encoding", "width", "height", "frame_id", "stamp_ns"}, what)
        except ProtocolError as exc:
            raise ProtocolError(str(exc), code="bad_image") from exc
        encoding = obj.get("encoding")
        if encoding not in ENCODINGS:
            raise ProtocolError(
                f"{what}.encoding must be one of {ENCODINGS}, got {encoding!r}"[:200],
                code="bad_image",
            )
        try:
            return FrameInfo(
                encoding=encoding,
                frame_id=_int(obj, "frame_id", what),
                stamp_ns=_int(obj, "stamp_ns", what),
                width=_optional_int(obj, "width", what, lo=1, hi=MAX_SIDE_PX),
                height=_optional_int(obj, "height", what, lo=1, hi=MAX_SIDE_PX),
            )
        except ProtocolError as exc:
            raise ProtocolError(str(exc), code="bad_image") from exc

    @staticmethod
    def from_json(data: bytes | bytearray | memoryview | None) -> FrameInfo:
        """Decode a frame attachment (ProtocolError with code ``bad_image`` if invalid)."""
        if data is None:
            raise ProtocolError("frame has no attachment describing it", code="bad_image")
        try:
            obj = _json_object(data, "frame attachment", 4096)
        except ProtocolError as exc:
            raise ProtocolError(str(exc), code="bad_image") from exc
        return FrameInfo.from_obj(obj, "frame attachment")


@dataclass(frozen=True)
class PartSelector:
    """Which part a request plans for (``request.part``).

    Kinds and values:

    - ``index``: the part with this stable index (``parts[].index``); value ``(i,)``.
    - ``near_px`` / ``near_mm``: the part nearest a point, (x, y) in pixels or table mm (the
      latter needs a calibrated camera). Nearest by distance to the part's bounding box (0 when
      the point is inside it), ties broken by the distance to its centroid.
    - ``roi_px``: the parts whose centroid lies in the image rectangle (x, y, w, h) px.
    - ``roi_mm``: the parts whose centroid lies in the table rectangle
      (x_min, y_min, x_max, y_max) mm (calibrated cameras).

    On the wire: ``"part": 3`` (an index), or an object with one of the kinds as its only key,
    e.g. ``{"near_px": [320, 240]}`` or ``{"roi_px": [0, 0, 320, 480]}``.

    The numbers may be any real numbers but bools, numpy's included (``np.int64``,
    ``np.float32``, ...): they are kept as Python ints (integers) and floats (the rest).
    """

    kind: PartKind
    value: tuple[float, ...]  # a list is taken as its tuple

    def __post_init__(self) -> None:
        if isinstance(self.value, list):  # [x, y] reads as naturally as (x, y)
            object.__setattr__(self, "value", tuple(self.value))
        if self.kind not in PART_KINDS:
            raise ProtocolError(f"request.part kind must be one of {PART_KINDS}, got {self.kind!r}")
        n = {"index": 1, "near_px": 2, "near_mm": 2, "roi_px": 4, "roi_mm": 4}[self.kind]
        v = self.value
        if not (isinstance(v, tuple) and len(v) == n):
            raise ProtocolError(f"request.part.{self.kind} needs {n} numbers, got {v!r}"[:200])
        for x in v:
            if isinstance(x, bool) or not isinstance(x, numbers.Real) or not _finite(x):
                raise ProtocolError(
                    f"request.part.{self.kind} must be finite numbers, got {v!r}"[:200]
                )
        # numpy scalars (a centroid, a detection) as plain numbers: the wire form is JSON.
        v = tuple(int(x) if isinstance(x, numbers.Integral) else float(x) for x in v)
        object.__setattr__(self, "value", v)
        if self.kind == "index" and not (isinstance(v[0], int) and 0 <= v[0] <= 1_000_000):
            raise ProtocolError("request.part index must be an integer in [0, 1000000]")
        if self.kind == "roi_px" and not (v[2] > 0 and v[3] > 0):
            raise ProtocolError("request.part.roi_px is (x, y, w, h) with w, h > 0")
        if self.kind == "roi_mm" and not (v[2] > v[0] and v[3] > v[1]):
            raise ProtocolError("request.part.roi_mm is (x_min, y_min, x_max, y_max)")

    @staticmethod
    def of(value: PartSelector | int | None) -> PartSelector | None:
        """An index (an int, numpy's too), a selector or None, as a selector (or None)."""
        if value is None or isinstance(value, PartSelector):
            return value
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ProtocolError(f"part must be an index or a PartSelector, got {value!r}"[:200])
        return PartSelector("index", (int(value),))

    @property
    def index(self) -> int | None:
        """The index of an ``index`` selector, else None."""
        return int(self.value[0]) if self.kind == "index" else None

    def to_obj(self) -> int | dict[str, list[float]]:
        """The wire form: a bare index, or ``{kind: [numbers]}``."""
        if self.kind == "index":
            return int(self.value[0])
        return {self.kind: list(self.value)}

    @staticmethod
    def from_obj(obj: Any) -> PartSelector | None:
        """Decode ``request.part`` (None, an index, or a one-key object)."""
        if obj is None:
            return None
        if isinstance(obj, int) and not isinstance(obj, bool):
            if not 0 <= obj <= 1_000_000:
                raise ProtocolError(f"request.part={obj} is outside [0, 1000000]"[:200])
            return PartSelector("index", (obj,))
        if not (isinstance(obj, dict) and len(obj) == 1):
            raise ProtocolError(
                f"request.part must be an index or an object with one of {PART_KINDS}"
            )
        ((kind, value),) = obj.items()
        if kind not in PART_KINDS:
            raise ProtocolError(
                f"request.part kind must be one of {PART_KINDS}, got {kind!r}"[:200]
            )
        if kind == "index":
            value = [value]
        if not isinstance(value, list):
            raise ProtocolError(f"request.part.{kind} must be a list of numbers"[:200])
        return PartSelector(kind, tuple(value))


def _numpy_scalar(value: object) -> object:
    """``json.dumps``'s fallback: a numpy number or bool as its Python value (an override
    computed with numpy, e.g. an opening from the calibration), TypeError for the rest."""
    if isinstance(value, np.generic) and isinstance(value.item(), int | float | bool):
        return value.item()
    raise TypeError(f"Object of type {type(value).__name__} is not JSON serializable")


@dataclass(frozen=True)
class PlanRequest:
    """A plan query's payload.

    Attributes
    ----------
    camera : str
        Which camera's frame to plan on (also the name recorded with a query-carried image).
    frame_id : int or None
        A frame the service still keeps; None plans on the latest.
    part : PartSelector or None
        Answer for one part (by index, nearest a point, or inside a region; see
        :class:`PartSelector`); None answers for every part. An int is taken as an index.
    top_k : int or None
        Up to this many distinct grasps per part, best first (1..32); None gives one.
    gripper, config : dict
        Overrides of ``planner_core.Gripper`` / ``PlannerConfig`` fields by name. The gripper
        may also be given in millimetres (``max_opening_mm``, ``finger_width_mm``,
        ``finger_thickness_mm``) for a calibrated camera, each size in px or mm, not both.
        Values must be JSON values, numbers finite (else ProtocolError, at once).
    request_id : str or None
        Echoed in the reply; the client sets one per query to match replies to requests.
    image : FrameInfo or None
        Set when the query carries its own frame: the query's attachment holds the image bytes
        (encoded as this says) and no stored frame is used.
    """

    camera: str
    frame_id: int | None = None
    part: PartSelector | None = None
    gripper: dict[str, float] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    request_id: str | None = None
    image: FrameInfo | None = None
    top_k: int | None = None

    def __post_init__(self) -> None:
        check_name("camera", self.camera)
        value = _plain_int(self.frame_id)
        if value is not None and (
            not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= MAX_INT
        ):
            raise ProtocolError(
                f"request.frame_id must be an integer in [0, 2**63) or None, got {value!r}"[:200]
            )
        object.__setattr__(self, "frame_id", value)
        object.__setattr__(self, "part", PartSelector.of(self.part))
        k = _plain_int(self.top_k)
        if k is not None and (
            not isinstance(k, int) or isinstance(k, bool) or not 1 <= k <= MAX_TOP_K
        ):
            raise ProtocolError(
                f"request.top_k must be an integer in [1, {MAX_TOP_K}], got {k!r}"[:200]
            )
        object.__setattr__(self, "top_k", k)
        mm = [f for f in GRIPPER_MM_FIELDS if f in self.gripper]
        both = [f for f in mm if f.replace("_mm", "_px") in self.gripper]
        if both:
            raise ProtocolError(f"request.gripper gives {both} both in mm and in px")
        # Refused here, at once, not when the query is sent (after waiting for a service).
        self.to_json()

    def to_json(self) -> bytes:
        """The query payload bytes (ProtocolError if an override is not finite, or not a
        JSON value; a request is checked so when it is made)."""
        obj: dict[str, Any] = {"v": PROTOCOL_VERSION, "camera": self.camera}
        if self.frame_id is not None:
            obj["frame_id"] = self.frame_id
        if self.part is not None:
            obj["part"] = self.part.to_obj()
        if self.top_k is not None:
            obj["top_k"] = self.top_k
        if self.gripper:
            obj["gripper"] = self.gripper
        if self.config:
            obj["config"] = self.config
        if self.request_id is not None:
            obj["request_id"] = self.request_id
        if self.image is not None:
            obj["image"] = json.loads(self.image.to_json())
        try:
            return json.dumps(
                obj, separators=(",", ":"), allow_nan=False, default=_numpy_scalar
            ).encode()
        except ValueError as exc:
            raise ProtocolError(f"request overrides must be finite numbers: {exc}") from exc
        except TypeError as exc:  # e.g. a set, or an array, among the overrides
            raise ProtocolError(f"request overrides must be JSON values: {exc}") from exc

    @staticmethod
    def from_json(data: bytes | bytearray | memoryview | None) -> PlanRequest:
        """Decode and validate a plan query payload (ProtocolError: ``bad_request``)."""
        if data is None or len(data) == 0:
            raise ProtocolError("plan query has no payload; expected a JSON request")
        obj = _json_object(data, "plan request", MAX_REQUEST_BYTES)
        _unknown_keys(
            obj,
            {
                "v",
                "camera",
                "frame_id",
                "part",
                "top_k",
                "gripper",
                "config",
                "request_id",
                "image",
            },
            "request",
        )
        version = obj.get("v")
        if type(version) is not int or version != PROTOCOL_VERSION:
            raise ProtocolError(f"request.v must be {PROTOCOL_VERSION}, got {obj.get('v')!r}"[:200])
        camera = check_name("camera", obj.get("camera"))
        for key in ("gripper", "config"):
            value = obj.get(key, {})
            if not isinstance(value, dict):
                raise ProtocolError(f"request.{key} must be an object of field overrides")
            for name, v in value.items():
                if isinstance(v, float) and not math.isfinite(v):
                    raise ProtocolError(f"request.{key}.{name} must be finite")
        request_id = obj.get("request_id")
        if request_id is not None and (not isinstance(request_id, str) or len(request_id) > 128):
            raise ProtocolError("request.request_id must be a string of at most 128 characters")
        image = obj.get("image")
        if image is not None and not isinstance(image, dict):
            raise ProtocolError("request.image must be an object describing the attachment")
        return PlanRequest(
            camera=camera,
            frame_id=_optional_int(obj, "frame_id", "request"),
            part=PartSelector.from_obj(obj.get("part")),
            top_k=_optional_int(obj, "top_k", "request", lo=1, hi=MAX_TOP_K),
            gripper=dict(obj.get("gripper", {})),
            config=dict(obj.get("config", {})),
            request_id=request_id,
            image=None if image is None else FrameInfo.from_obj(image, "request.image"),
        )


def error_payload(code: str, message: str) -> bytes:
    """The JSON body of an error reply (``code`` one of :data:`ERROR_CODES`)."""
    if code not in ERROR_CODES:
        raise ValueError(f"unknown error code {code!r}; one of {ERROR_CODES}")
    return json.dumps({"code": code, "message": message}).encode()


def parse_error(data: bytes | bytearray | memoryview) -> tuple[str, str]:
    """(code, message) of an error reply; a non-JSON error becomes ``internal``."""
    try:
        obj = _json_object(data, "error reply", 1 << 20)
        code, message = obj.get("code"), obj.get("message")
        if isinstance(code, str) and isinstance(message, str):
            return code, message
    except ProtocolError:
        pass
    return "internal", bytes(data[:500]).decode("utf-8", "replace")


def parse_reply(data: bytes | bytearray | memoryview) -> dict[str, Any]:
    """A plan reply's JSON object (see docs/protocol.md)."""
    return _json_object(data, "plan reply", 64 << 20)
