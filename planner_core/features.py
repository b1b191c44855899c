"""The three grasp features of paper eq. (1) and the cost that combines them.

- curvature: the spread of boundary orientation in a window around each contact, as the
  circular standard deviation of the doubled angles (orientations are axial, so codes 1 and 254
  are neighbours), averaged over the two contacts, in radians. A straight edge gives 0.
- parallelism: the axial difference of the two contact normals, in [0, pi/2] rad.
- com_distance: the perpendicular distance from the part's centre of area to the grasp axis,
  divided by the part's equivalent radius sqrt(area/pi), so it is scale free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner_core.config import PlannerConfig
from planner_core.encoding import BoundaryImage, code_to_theta
from planner_core.quadtree import IntArray, box_sum, summed_area

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class OrientationTables:
    """Summed-area tables of the boundary orientation histogram's circular moments.

    They hold, per pixel, the boundary indicator and cos/sin of twice the normal angle, so the
    orientation histogram statistics of any box are four lookups (the paper reuses the window
    histogram for the curvature; these tables are its sufficient statistics).
    """

    count: NDArray[np.float32]
    cos2: NDArray[np.float32]
    sin2: NDArray[np.float32]

    @staticmethod
    def of(boundary: BoundaryImage) -> OrientationTables:
        """Build the tables for an encoded boundary image."""
        shape = boundary.encoded.shape
        count = np.zeros(shape, np.float32)
        cos2 = np.zeros(shape, np.float32)
        sin2 = np.zeros(shape, np.float32)
        theta2 = 2.0 * code_to_theta(boundary.codes)
        count[boundary.ys, boundary.xs] = 1.0
        cos2[boundary.ys, boundary.xs] = np.cos(theta2)
        sin2[boundary.ys, boundary.xs] = np.sin(theta2)
        return OrientationTables(summed_area(count), summed_area(cos2), summed_area(sin2))

    def spread(self, cx: IntArray, cy: IntArray, half: int) -> FloatArray:
        """Circular std (rad) of normal orientation in boxes of half-side ``half`` at (cx, cy)."""
        h, w = self.count.shape[0] - 1, self.count.shape[1] - 1
        x0, x1 = np.clip(cx - half, 0, w), np.clip(cx + half + 1, 0, w)
        y0, y1 = np.clip(cy - half, 0, h), np.clip(cy + half + 1, 0, h)
        n = box_sum(self.count, x0, y0, x1, y1)
        c = box_sum(self.cos2, x0, y0, x1, y1)
        s = box_sum(self.sin2, x0, y0, x1, y1)
        r = np.clip(np.hypot(c, s).astype(np.float64) / np.maximum(n, 1.0), 1e-12, 1.0)
        # Std of the doubled angle is sqrt(-2 ln R); halve it back to the normal's angle.
        spread: FloatArray = 0.5 * np.sqrt(-2.0 * np.log(r))
        return spread


def axial_difference(theta1: FloatArray, theta2: FloatArray) -> FloatArray:
    """Difference of two axial angles (rad, mod pi), in [0, pi/2]."""
    d = np.mod(np.abs(theta1 - theta2), math.pi)
    diff: FloatArray = np.minimum(d, math.pi - d)
    return diff


def axis_offset(
    px: FloatArray, py: FloatArray, ux: FloatArray, uy: FloatArray, centroid: tuple[float, float]
) -> FloatArray:
    """Perpendicular distance (px) from ``centroid`` to the lines through p with direction u."""
    off: FloatArray = np.abs((centroid[0] - px) * uy - (centroid[1] - py) * ux)
    return off


def cost(
    curvature: FloatArray,
    parallelism: FloatArray,
    com_distance: FloatArray,
    config: PlannerConfig,
) -> FloatArray:
    """Paper eq. (1): ``a*curvature + b*parallelism + c*com_distance``."""
    total: FloatArray = (
        config.a_curvature * curvature
        + config.b_parallelism * parallelism
        + config.c_com_distance * com_distance
    )
    return total
