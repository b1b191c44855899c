"""Millimetres in requests and replies: the gripper given in mm, grasps reported in table mm."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from quadgrasp_client.protocol import GRIPPER_MM_FIELDS

from planner_core import Gripper, PlannerError
from service.calibration import TableMapping
from service.errors import RequestError
from service.overrides import from_overrides

Point = tuple[float, float]


@dataclass(frozen=True)
class GripperSpec:
    """A request's gripper: sizes in pixels, and those given in millimetres instead.

    Attributes
    ----------
    px : Gripper
        The gripper with the request's pixel sizes (defaults for the rest).
    mm : dict
        ``max_opening_mm`` / ``finger_width_mm`` / ``finger_thickness_mm`` given by the request;
        each replaces its ``_px`` size, scaled by the mapping's px/mm at each part's centroid.
    """

    px: Gripper
    mm: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for k, v in self.mm.items():
            if k not in GRIPPER_MM_FIELDS:
                raise RequestError(
                    "bad_request", f"unknown gripper size {k!r}; in mm: {GRIPPER_MM_FIELDS}"
                )
            ok = isinstance(v, int | float) and not isinstance(v, bool)
            if not (ok and math.isfinite(v) and v > 0):
                raise RequestError(
                    "bad_request", f"request.gripper.{k} must be a finite number > 0, got {v!r}"
                )
        object.__setattr__(self, "mm", {k: float(v) for k, v in self.mm.items()})

    @staticmethod
    def from_request(sizes: Mapping[str, Any]) -> GripperSpec:
        """From ``request.gripper`` (RequestError ``bad_request`` if a value is invalid)."""
        mm: dict[str, float] = {}
        for k, v in sizes.items():
            if k in GRIPPER_MM_FIELDS:
                try:
                    mm[k] = float(v) if not isinstance(v, bool) else math.nan
                except (TypeError, ValueError, OverflowError):
                    mm[k] = math.nan  # refused below, naming the field
        px = {k: v for k, v in sizes.items() if k not in GRIPPER_MM_FIELDS}
        try:
            return GripperSpec(from_overrides(Gripper, px), mm)
        except (PlannerError, TypeError) as exc:
            raise RequestError("bad_request", str(exc)) from exc

    @property
    def units(self) -> str:
        """``"mm"`` when any size is in millimetres, else ``"px"``."""
        return "mm" if self.mm else "px"

    def check(self, mapping: TableMapping | None) -> None:
        """RequestError ``bad_request`` when sizes in mm meet a camera without a mapping."""
        if self.mm and mapping is None:
            raise RequestError(
                "bad_request",
                f"request.gripper gives {sorted(self.mm)} in mm but the camera is not "
                "calibrated; give the sizes in px or calibrate the camera (grasp-calibrate)",
            )

    def at(self, mapping: TableMapping | None, point_px: Point) -> Gripper:
        """The pixel gripper for a part centred at ``point_px``."""
        self.check(mapping)
        if not self.mm:
            return self.px
        assert mapping is not None
        scale = mapping.px_per_mm_at(point_px)
        sizes = self.px.to_dict()
        sizes.update({k.replace("_mm", "_px"): v * scale for k, v in self.mm.items()})
        try:
            return Gripper(**sizes)
        except PlannerError as exc:
            raise RequestError(
                "bad_request",
                f"the gripper in mm at image point ({point_px[0]:.1f}, {point_px[1]:.1f}), "
                f"{scale:.3f} px/mm: {exc}",
            ) from exc

    def for_planner(self, mapping: TableMapping | None) -> Gripper | Callable[[Point], Gripper]:
        """What ``plan_grasp(gripper=...)`` takes: the pixel gripper, or one per part centroid."""
        self.check(mapping)
        if not self.mm:
            return self.px
        return lambda point_px: self.at(mapping, point_px)


def describe_in_table(
    reply: dict[str, Any], *, mapping: TableMapping | None, gripper: GripperSpec
) -> None:
    """Add the table frame to a planner reply dict, in place.

    Top level: ``calibrated`` (bool), ``frame`` (the table frame's name or None),
    ``gripper_units`` (``"px"`` or ``"mm"``) and ``grasp_in_table`` (None when uncalibrated or
    no grasp). Each part of a calibrated camera also gets ``gripper_px`` (the pixel gripper
    planned with), ``px_per_mm`` (the local scale at its centroid), ``grasp_in_table`` and
    ``grasps_in_table`` (parallel to ``grasps``, or to ``[grasp]`` when there is no
    ``grasps``: top_k 1); an uncalibrated camera's parts stay as the
    planner gave them, in pixels.
    """
    reply["calibrated"] = mapping is not None
    reply["frame"] = None if mapping is None else mapping.frame
    reply["gripper_units"] = gripper.units
    reply["grasp_in_table"] = None
    if mapping is None:
        return
    for part in reply["parts"]:
        centroid = (float(part["centroid"][0]), float(part["centroid"][1]))
        part["gripper_px"] = gripper.at(mapping, centroid).to_dict()
        part["px_per_mm"] = mapping.px_per_mm_at(centroid)
        grasps = part.get("grasps", [] if part["grasp"] is None else [part["grasp"]])
        part["grasps_in_table"] = [mapping.grasp_in_table(g) for g in grasps]
        part["grasp_in_table"] = (
            None if part["grasp"] is None else mapping.grasp_in_table(part["grasp"])
        )
    if reply["grasp"] is not None:
        reply["grasp_in_table"] = mapping.grasp_in_table(reply["grasp"])
