"""Typed plan replies, parsed from the reply JSON (see docs/protocol.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from quadgrasp_client.errors import ProtocolError

Point = tuple[float, float]


def _point(value: Any, what: str) -> Point:
    """[x, y] -> (x, y)."""
    if not (isinstance(value, list) and len(value) == 2):
        raise ProtocolError(f"reply field {what} must be [x, y], got {value!r}"[:200])
    return (float(value[0]), float(value[1]))


@dataclass(frozen=True)
class Grasp:
    """A grasp in image pixels (x = column, y = row, origin at the top-left pixel's centre).

    ``p1``/``p2`` are the contacts, ``angle_rad`` the closing axis p1 -> p2 mod pi,
    ``width_px`` the jaw gap at contact, ``cost`` the paper's cost (acceptable at or below
    ``accept_cost``, 0.7 by default), ``features`` its terms, ``level`` the quadtree level it
    was found at, ``part_index`` the ``index`` of the part gripped.
    """

    p1: Point
    p2: Point
    center: Point
    angle_rad: float
    width_px: float
    cost: float
    level: int
    part_index: int
    features: dict[str, float]

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Grasp:
        """Parse a reply's grasp object."""
        try:
            return Grasp(
                p1=_point(d["p1"], "p1"),
                p2=_point(d["p2"], "p2"),
                center=_point(d["center"], "center"),
                angle_rad=float(d["angle_rad"]),
                width_px=float(d["width_px"]),
                cost=float(d["cost"]),
                level=int(d["level"]),
                part_index=int(d["part_index"]),
                features={k: float(v) for k, v in d["features"].items()},
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ProtocolError(f"malformed grasp in reply: {exc!r}") from exc


@dataclass(frozen=True)
class GraspInTable:
    """A grasp on the table plane, millimetres, in the frame named ``frame``.

    ``p1_mm``/``p2_mm`` are the contacts (x, y), ``center_mm`` their midpoint, ``angle_rad``
    the closing axis p1 -> p2 about the table normal (from +X towards +Y, in [0, pi)) and
    ``width_mm`` the jaw gap at contact.
    """

    frame: str
    p1_mm: Point
    p2_mm: Point
    center_mm: Point
    angle_rad: float
    width_mm: float

    @staticmethod
    def from_dict(d: dict[str, Any]) -> GraspInTable:
        """Parse a reply's ``grasp_in_table`` object."""
        try:
            return GraspInTable(
                frame=str(d["frame"]),
                p1_mm=_point(d["p1_mm"], "p1_mm"),
                p2_mm=_point(d["p2_mm"], "p2_mm"),
                center_mm=_point(d["center_mm"], "center_mm"),
                angle_rad=float(d["angle_rad"]),
                width_mm=float(d["width_mm"]),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ProtocolError(f"malformed grasp_in_table in reply: {exc!r}") from exc

    @staticmethod
    def maybe(d: Any) -> GraspInTable | None:
        """None stays None."""
        return None if d is None else GraspInTable.from_dict(d)


@dataclass(frozen=True)
class PartResult:
    """One part the service found.

    ``index`` (stable), ``centroid``, ``area_px``, ``bbox`` (x, y, w, h); ``grasp`` its best
    grasp (None if none is acceptable) and ``grasps`` up to ``top_k`` distinct ones, best
    first. With a calibrated camera, ``grasp_in_table`` / ``grasps_in_table`` are the same in
    table mm and ``px_per_mm`` the local scale at the centroid. ``gripper_px`` is the pixel
    gripper planned with (converted from mm at the centroid when given in mm).
    """

    index: int
    centroid: Point
    area_px: float
    bbox: tuple[int, int, int, int]
    grasp: Grasp | None
    grasps: tuple[Grasp, ...] = ()
    grasp_in_table: GraspInTable | None = None
    grasps_in_table: tuple[GraspInTable, ...] = ()
    px_per_mm: float | None = None
    gripper_px: dict[str, float] | None = None

    @staticmethod
    def from_dict(d: dict[str, Any]) -> PartResult:
        """Parse a reply's part object."""
        try:
            x, y, w, h = (int(v) for v in d["bbox"])
            grasp = None if d.get("grasp") is None else Grasp.from_dict(d["grasp"])
            grasps = d.get("grasps")
            scale = d.get("px_per_mm")
            gripper = d.get("gripper_px")
            return PartResult(
                index=int(d["index"]),
                centroid=_point(d["centroid"], "centroid"),
                area_px=float(d["area_px"]),
                bbox=(x, y, w, h),
                grasp=grasp,
                grasps=(
                    tuple(Grasp.from_dict(g) for g in grasps)
                    if grasps is not None
                    else (() if grasp is None else (grasp,))
                ),
                grasp_in_table=GraspInTable.maybe(d.get("grasp_in_table")),
                grasps_in_table=tuple(
                    GraspInTable.from_dict(g) for g in d.get("grasps_in_table") or []
                ),
                px_per_mm=None if scale is None else float(scale),
                gripper_px=None if gripper is None else {k: float(v) for k, v in gripper.items()},
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ProtocolError(f"malformed part in reply: {exc!r}") from exc


@dataclass(frozen=True)
class PlanReply:
    """A successful plan reply.

    ``status`` is ``"ok"``, ``"no_grasp"`` (parts, but none graspable) or ``"no_part"``;
    ``grasp`` is the best grasp (None unless ok), in pixels. ``calibrated`` says whether the
    camera has a table mapping; if so ``grasp_in_table`` is the same grasp in table mm (frame
    ``frame``), else None: the reply is in pixels only. ``gripper_units`` is how the request
    gave the gripper (``"px"`` or ``"mm"``). ``timing_ms`` holds the service's ``decode``,
    ``plan`` and ``encode`` figures beside the planner's own. ``raw`` is the whole reply
    object.
    """

    status: str
    grasp: Grasp | None
    parts: tuple[PartResult, ...]
    request_id: str | None
    camera: str
    frame_id: int
    stamp_ns: int
    service_id: str
    timing_ms: dict[str, float]
    raw: dict[str, Any]
    calibrated: bool = False
    frame: str | None = None
    grasp_in_table: GraspInTable | None = None
    gripper_units: str = "px"

    @staticmethod
    def from_dict(d: dict[str, Any]) -> PlanReply:
        """Parse a reply object (ProtocolError if it is malformed)."""
        try:
            return PlanReply(
                status=str(d["status"]),
                grasp=None if d.get("grasp") is None else Grasp.from_dict(d["grasp"]),
                parts=tuple(PartResult.from_dict(p) for p in d["parts"]),
                request_id=d.get("request_id"),
                camera=str(d["camera"]),
                frame_id=int(d["frame_id"]),
                stamp_ns=int(d["stamp_ns"]),
                service_id=str(d["service_id"]),
                timing_ms={k: float(v) for k, v in d["timing_ms"].items()},
                raw=d,
                calibrated=bool(d.get("calibrated", False)),
                frame=None if d.get("frame") is None else str(d["frame"]),
                grasp_in_table=GraspInTable.maybe(d.get("grasp_in_table")),
                gripper_units=str(d.get("gripper_units", "px")),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ProtocolError(f"malformed plan reply: {exc!r}") from exc
