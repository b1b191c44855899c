"""Drawing a plan onto the image: part outlines, quadtree windows, candidates, chosen grasps.

Pure drawing on arrays (no file I/O): the CLI and the service encode and write the result.
"""

from __future__ import annotations

import math
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from planner_core.collision import finger_corners
from planner_core.config import Gripper
from planner_core.encoding import BACKGROUND, INTERIOR
from planner_core.image import as_grey
from planner_core.result import Grasp, PlanResult
from planner_core.trace import Reason, TraceRecorder

# BGR colours, chosen to stay apart on grey images.
OUTLINE = (0, 220, 255)
GRASP = (60, 255, 60)
FINGER = (255, 160, 0)
REASON_COLOURS: dict[Reason, tuple[int, int, int]] = {
    Reason.ACCEPTED: (0, 255, 0),
    Reason.NO_OPPOSITE: (160, 160, 160),
    Reason.WIDTH: (255, 0, 255),
    Reason.COST: (0, 140, 255),
    Reason.COLLISION: (0, 0, 255),
}
_SHIFT = 4
_SCALE = 1 << _SHIFT


def _level_colour(level: int) -> tuple[int, int, int]:
    """A blue-to-white ramp over levels 1..6."""
    k = min(max(level - 1, 0), 5) / 5.0
    return (255, int(90 + 165 * k), int(40 + 215 * k))


def _fixed(p: tuple[float, float]) -> tuple[int, int]:
    """A point in cv2's fixed-point sub-pixel coordinates."""
    return (round(p[0] * _SCALE), round(p[1] * _SCALE))


def draw_grasp(canvas: NDArray[np.uint8], grasp: Grasp, gripper: Gripper) -> None:
    """Draw the jaw axis, both finger rectangles and the centre of one grasp, in place."""
    ux, uy = math.cos(grasp.angle_rad), math.sin(grasp.angle_rad)
    # angle_rad is mod pi; orient the axis from p1 to p2.
    if (grasp.p2[0] - grasp.p1[0]) * ux + (grasp.p2[1] - grasp.p1[1]) * uy < 0:
        ux, uy = -ux, -uy
    for contact, out in ((grasp.p1, (-ux, -uy)), (grasp.p2, (ux, uy))):
        corners = finger_corners(contact, out, gripper)
        pts = np.round(corners * _SCALE).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(canvas, [pts], True, FINGER, 2, cv2.LINE_AA, _SHIFT)
    cv2.line(canvas, _fixed(grasp.p1), _fixed(grasp.p2), GRASP, 2, cv2.LINE_AA, _SHIFT)
    cv2.drawMarker(
        canvas, (round(grasp.center[0]), round(grasp.center[1])), GRASP, cv2.MARKER_CROSS, 12, 2
    )


def draw_overlay(
    image: NDArray[np.uint8],
    result: PlanResult,
    *,
    gripper: Gripper,
    trace: TraceRecorder | None = None,
) -> NDArray[np.uint8]:
    """Render a plan over the image.

    Parameters
    ----------
    image : numpy.ndarray
        The planned HxW grey or HxWx3 BGR uint8 image.
    result : PlanResult
    gripper : Gripper
        The gripper planned with (for the finger rectangles).
    trace : TraceRecorder, optional
        When given, also draws each part's boundary, the kept quadtree windows of every level
        (blue, lighter per level) and every candidate's first contact coloured by its fate
        (:data:`REASON_COLOURS`; the accepted ones drawn last, over the others).

    Returns
    -------
    numpy.ndarray
        HxWx3 uint8 BGR.
    """
    canvas = cast("NDArray[np.uint8]", cv2.cvtColor(as_grey(image), cv2.COLOR_GRAY2BGR))
    if trace is not None:
        for ev in trace.parts:
            codes = ev.encoded
            ys, xs = np.nonzero((codes != BACKGROUND) & (codes != INTERIOR))
            canvas[ys + ev.origin_xy[1], xs + ev.origin_xy[0]] = OUTLINE
        for lv in trace.levels:
            colour = _level_colour(lv.level)
            for x0, y0, x1, y1 in lv.windows_xyxy:
                cv2.rectangle(
                    canvas, _fixed((x0, y0)), _fixed((x1, y1)), colour, 1, cv2.LINE_8, _SHIFT
                )
        # The accepted candidates last, so that no rejected neighbour's dot hides them.
        for accepted in (False, True):
            for batch in trace.candidates:
                for (x, y), reason in zip(batch.p1, batch.reason, strict=True):
                    if (reason == Reason.ACCEPTED) != accepted:
                        continue
                    cv2.circle(
                        canvas,
                        _fixed((x, y)),
                        2 * _SCALE,
                        REASON_COLOURS[Reason(reason)],
                        -1,
                        cv2.LINE_AA,
                        _SHIFT,
                    )
    for part in result.parts:
        if part.grasp is not None:
            draw_grasp(canvas, part.grasp, gripper)
            cv2.putText(
                canvas,
                f"#{part.index} c={part.grasp.cost:.2f} L{part.grasp.level}",
                (part.bbox[0], max(12, part.bbox[1] - 4)),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                GRASP,
                1,
                cv2.LINE_AA,
            )
    return canvas
