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
from planner_core.quadtree import IntArray, summed_area

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class OrientationTables:
    """Summed-area tables of the boundary orientation histogram's circular moments.

    Per pixel: the boundary indicator and cos/sin of twice the normal angle, so the orientation
    statistics of any box are four lookups (the paper reuses the window histogram for the
    curvature; these tables are its sufficient statistics).

    Attributes
    ----------
    table : numpy.ndarray
        (H+1, W+1, 3) float32 summed areas of (indicator, cos 2theta, sin 2theta).
    """

    table: NDArray[np.float32]

    @property
    def count(self) -> NDArray[np.float32]:
        """(H+1, W+1) summed-area table of the boundary indicator."""
        return self.table[:, :, 0]

    @staticmethod
    def of(boundary: BoundaryImage) -> OrientationTables:
        """Build the tables for an encoded boundary image."""
        shape = boundary.encoded.shape
        theta2 = 2.0 * code_to_theta(boundary.codes)
        planes = []
        for values in (np.ones_like(theta2), np.cos(theta2), np.sin(theta2)):
            plane = np.zeros(shape, np.float32)
            plane[boundary.ys, boundary.xs] = values
            planes.append(summed_area(plane))
        # Three single-channel integrals and one stack beat a 3-channel integral by ~2x; the
        # stack makes each box lookup one gather for all three moments.
        return OrientationTables(np.dstack(planes))

    def spread(self, cx: IntArray, cy: IntArray, half: int | IntArray) -> FloatArray:
        """Circular std (rad) of normal orientation in boxes of half-side ``half`` at (cx, cy)."""
        h, w = self.table.shape[0] - 1, self.table.shape[1] - 1
        x0 = np.maximum(cx - half, 0)
        x1 = np.minimum(cx + half + 1, w)
        y0 = np.maximum(cy - half, 0)
        y1 = np.minimum(cy + half + 1, h)
        t = self.table
        box = (t[y1, x1] - t[y0, x1] - t[y1, x0] + t[y0, x0]).astype(np.float64)
        n, c, s = box[:, 0], box[:, 1], box[:, 2]
        r = np.minimum(np.maximum(np.hypot(c, s) / np.maximum(n, 1.0), 1e-12), 1.0)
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
