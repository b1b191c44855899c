"""``request.part``: which of a plan's parts a request asks for."""

from __future__ import annotations

import math

import numpy as np
from quadgrasp_client.protocol import PartSelector

from planner_core import Part, PlanResult
from service.calibration import TableMapping, UnmappablePointError
from service.errors import RequestError


def _bbox_distance(part: Part, x: float, y: float) -> tuple[float, float]:
    """(distance from the point to the part's bbox, 0 inside; distance to its centroid), px."""
    bx, by, bw, bh = part.bbox
    # The bbox covers pixel centres bx..bx+bw-1; its edges are half a pixel further out.
    dx = max(bx - 0.5 - x, 0.0, x - (bx + bw - 0.5))
    dy = max(by - 0.5 - y, 0.0, y - (by + bh - 0.5))
    cx, cy = part.centroid
    return math.hypot(dx, dy), math.hypot(cx - x, cy - y)


def _chosen(parts: tuple[Part, ...], sel: PartSelector, mapping: TableMapping | None) -> list[int]:
    """The indices of the parts the selector picks."""
    if sel.kind in ("near_mm", "roi_mm") and mapping is None:
        raise RequestError(
            "bad_request", f"request.part.{sel.kind} needs a calibrated camera; use pixels"
        )
    near: tuple[float, float] | None = None
    if sel.kind == "near_px":
        near = (float(sel.value[0]), float(sel.value[1]))
    elif sel.kind == "near_mm":
        assert mapping is not None
        try:  # a point the camera cannot see is the request's fault, parts or not
            (x, y), *_ = mapping.to_image([sel.value])
        except UnmappablePointError as exc:
            raise RequestError("bad_request", f"request.part.near_mm: {exc}") from exc
        near = (float(x), float(y))
    if not parts:
        return []
    if sel.kind == "index":
        return [p.index for p in parts if p.index == sel.index]
    if near is not None:
        x, y = near
        return [min(parts, key=lambda p: (*_bbox_distance(p, x, y), p.index)).index]
    if sel.kind == "roi_px":
        x, y, w, h = sel.value
        return [p.index for p in parts if x <= p.centroid[0] < x + w and y <= p.centroid[1] < y + h]
    assert mapping is not None
    x0, y0, x1, y1 = sel.value
    try:
        mm = mapping.to_table(np.array([p.centroid for p in parts], np.float64))
    except UnmappablePointError as exc:
        raise RequestError("bad_image", f"camera's table mapping: {exc}") from exc
    return [
        p.index for p, (mx, my) in zip(parts, mm, strict=True) if x0 <= mx <= x1 and y0 <= my <= y1
    ]


def select_part(
    result: PlanResult, selector: PartSelector, *, mapping: TableMapping | None = None
) -> PlanResult:
    """The result restricted to the parts ``selector`` picks (their grasp, levels, status).

    Raises
    ------
    RequestError
        ``part_not_found`` when no part matches (the message lists the parts there are);
        ``bad_request`` for a selector in mm on an uncalibrated camera, or a table point the
        camera cannot see.
    """
    indices = _chosen(result.parts, selector, mapping)
    if not indices:
        have = [
            {"index": p.index, "centroid": [round(v, 1) for v in p.centroid]}
            for p in sorted(result.parts, key=lambda p: p.index)
        ]
        raise RequestError(
            "part_not_found", f"no part matches request.part {selector.to_obj()}; parts: {have}"
        )
    return result.restricted_to(indices)
