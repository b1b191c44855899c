"""``request.part``: keep the part(s) a request asks for in a reply dict."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from quadgrasp_client.protocol import PartSelector

from service.calibration import TableMapping
from service.errors import RequestError


def _bbox_distance(part: dict[str, Any], x: float, y: float) -> tuple[float, float]:
    """(distance from the point to the part's bbox, 0 inside; distance to its centroid), px."""
    bx, by, bw, bh = part["bbox"]
    # The bbox covers pixel centres bx..bx+bw-1; its edges are half a pixel further out.
    dx = max(bx - 0.5 - x, 0.0, x - (bx + bw - 0.5))
    dy = max(by - 0.5 - y, 0.0, y - (by + bh - 0.5))
    cx, cy = part["centroid"]
    return math.hypot(dx, dy), math.hypot(cx - x, cy - y)


def _chosen(
    parts: list[dict[str, Any]], sel: PartSelector, mapping: TableMapping | None
) -> list[Any]:
    """The parts the selector picks, in the reply's order (best first)."""
    if sel.kind in ("near_mm", "roi_mm") and mapping is None:
        raise RequestError(
            "bad_request", f"request.part.{sel.kind} needs a calibrated camera; use pixels"
        )
    if sel.kind == "index":
        return [p for p in parts if p["index"] == sel.index]
    if sel.kind in ("near_px", "near_mm"):
        x, y = sel.value
        if sel.kind == "near_mm":
            assert mapping is not None
            x, y = (float(v) for v in mapping.to_image([(x, y)])[0])
        if not parts:
            return []
        return [min(parts, key=lambda p: (*_bbox_distance(p, x, y), p["index"]))]
    if sel.kind == "roi_px":
        x, y, w, h = sel.value
        return [p for p in parts if x <= p["centroid"][0] < x + w and y <= p["centroid"][1] < y + h]
    assert mapping is not None
    x0, y0, x1, y1 = sel.value
    if not parts:
        return []
    mm = mapping.to_table(np.array([p["centroid"] for p in parts], np.float64))
    return [p for p, (mx, my) in zip(parts, mm, strict=True) if x0 <= mx <= x1 and y0 <= my <= y1]


def _sum_levels(parts: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per-level sums over parts (as the planner's own ``levels``)."""
    out: dict[int, dict[str, Any]] = {}
    for part in parts:
        for s in part["levels"]:
            acc = out.setdefault(
                s["level"],
                {"level": s["level"], "windows": 0, "candidates": 0, "accepted": 0, "time_ms": 0.0},
            )
            for k in ("windows", "candidates", "accepted", "time_ms"):
                acc[k] += s[k]
    return [out[k] for k in sorted(out)]


def select_part(
    reply: dict[str, Any], selector: PartSelector, *, mapping: TableMapping | None = None
) -> None:
    """Keep only the parts ``selector`` picks (in place); the reply's grasp, levels and status
    become theirs.

    Raises
    ------
    RequestError
        ``part_not_found`` when no part matches (the message lists the parts there are);
        ``bad_request`` for a selector in mm on an uncalibrated camera.
    """
    parts = _chosen(reply["parts"], selector, mapping)
    if not parts:
        have = [
            {"index": p["index"], "centroid": [round(v, 1) for v in p["centroid"]]}
            for p in sorted(reply["parts"], key=lambda p: p["index"])
        ]
        raise RequestError(
            "part_not_found", f"no part matches request.part {selector.to_obj()}; parts: {have}"
        )
    reply["parts"] = parts
    best = parts[0]
    reply["grasp"] = best["grasp"]
    if "grasp_in_table" in best:
        reply["grasp_in_table"] = best["grasp_in_table"]
    reply["levels"] = best["levels"] if len(parts) == 1 else _sum_levels(parts)
    reply["status"] = "ok" if best["grasp"] is not None else "no_grasp"
