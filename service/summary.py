"""One readable line a part, from a result dict (the planner's ``to_dict()`` or a reply)."""

from __future__ import annotations

import math
from typing import Any


def summarize(result: dict[str, Any]) -> str:
    """The status line and each part's grasp (or its absence)."""
    head = f"status: {result['status']}  parts: {len(result['parts'])}"
    if "service_id" in result:
        head += f"  service: {result['service_id']}"
    timing = result.get("timing_ms", {})
    if "total" in timing:
        head += f"  planner: {timing['total']:.2f} ms"
    lines = [head]
    for part in result["parts"]:
        g = part["grasp"]
        if g is None:
            lines.append(
                f"  part #{part['index']}: no acceptable grasp (levels 1..{len(part['levels'])})"
            )
            continue
        lines.append(
            f"  part #{part['index']}: p1=({g['p1'][0]:.1f}, {g['p1'][1]:.1f}) "
            f"p2=({g['p2'][0]:.1f}, {g['p2'][1]:.1f}) width={g['width_px']:.1f}px "
            f"angle={math.degrees(g['angle_rad']):.1f}deg cost={g['cost']:.3f} "
            f"level={g['level']}"
        )
        t = part.get("grasp_in_table")
        if t is not None:
            lines.append(
                f"      in {t['frame']}: center=({t['center_mm'][0]:.1f}, {t['center_mm'][1]:.1f})"
                f" mm width={t['width_mm']:.1f}mm angle={math.degrees(t['angle_rad']):.1f}deg"
            )
        extra = len(part.get("grasps", [])) - 1
        if extra > 0:
            lines.append(f"      and {extra} alternative grasp(s)")
    if result.get("calibrated") is False:
        lines.append("  (camera not calibrated: pixels only)")
    return "\n".join(lines)
