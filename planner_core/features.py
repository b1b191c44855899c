"""The three grasp features of paper eq. (1) and the cost that combines them.

- curvature: the spread of boundary orientation in a window around each contact, as the
  circular standard deviation of the doubled angles (orientations are axial, so codes 1 and 254
  are neighbours), averaged over the two contacts, in radians. A straight edge gives 0.
- parallelism: the axial difference of the two contact normals, in [0, pi/2] rad, each the
  mean boundary orientation in a 7x7 box at the contact (a single pixel's code carries the
  mask's staircase: a degree or two, which weighs as much as an off-centre axis).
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


# Per code: cos and sin of twice the normal angle (the doubled angle makes axial statistics
# circular ones); 0 for background and interior.
_THETA2 = 2.0 * np.nan_to_num(code_to_theta(np.arange(256, dtype=np.uint8)))
_COS2 = np.where(np.arange(256) % 255 == 0, 0.0, np.cos(_THETA2)).astype(np.float32)
_SIN2 = np.where(np.arange(256) % 255 == 0, 0.0, np.sin(_THETA2)).astype(np.float32)
# Half side (px) of the box whose mean boundary orientation is a contact's normal for the
# parallelism feature: 7x7, a few boundary pixels either side along the edge.
NORMAL_HALF_PX = 3


@dataclass(frozen=True)
class OrientationTables:
    """Summed-area tables of the boundary orientation histogram's circular moments.

    Per pixel: the boundary indicator and cos/sin of twice the normal angle, so the orientation
    statistics of any box are four lookups (the paper reuses the window histogram for the
    curvature; these tables are its sufficient statistics). The three planes lie side by side
    in one image, plane ``j`` in columns ``j*W .. (j+1)*W - 1``, under one summed-area table: a
    box within one plane's columns sums that plane alone (the planes to its left cancel), and
    one integral is ~3x cheaper than three.

    Attributes
    ----------
    table : numpy.ndarray
        (H+1, 3*W+1) float32 summed areas of the planes (indicator, cos 2theta, sin 2theta).
    width : int
        W, the crop's width.
    """

    table: NDArray[np.float32]
    width: int

    @staticmethod
    def of(boundary: BoundaryImage) -> OrientationTables:
        """Build the tables for an encoded boundary image."""
        h, w = boundary.encoded.shape
        planes = np.zeros((h, 3 * w), np.float32)
        i = boundary.ys * (3 * w) + boundary.xs
        flat = planes.ravel()
        flat[i] = 1.0
        flat[i + w] = _COS2[boundary.codes]
        flat[i + 2 * w] = _SIN2[boundary.codes]
        return OrientationTables(summed_area(planes), w)

    def box_moments(self, cx: IntArray, cy: IntArray, *, half: int | IntArray) -> FloatArray:
        """(M, 3) float64 sums of (indicator, cos 2theta, sin 2theta) over the boxes of half-side
        ``half`` centred on pixels (cx, cy), clipped to the crop."""
        t = self.table
        w = self.width
        h = t.shape[0] - 1
        stride = t.shape[1]
        x0 = np.maximum(cx - half, 0)
        x1 = np.minimum(cx + half + 1, w)
        r0 = np.maximum(cy - half, 0) * stride
        r1 = np.minimum(cy + half + 1, h) * stride
        corners = np.array([r1 + x1, r0 + x1, r1 + x0, r0 + x0])
        v = t.ravel()[corners[:, :, None] + np.array([0, w, 2 * w])]
        box: FloatArray = (v[0] - v[1] - v[2] + v[3]).astype(np.float64)
        return box


def spread_of(box: FloatArray) -> FloatArray:
    """Circular std of the normal orientation in boxes.

    Parameters
    ----------
    box : numpy.ndarray
        (M, 3) float64 box moments (see :meth:`OrientationTables.box_moments`).

    Returns
    -------
    numpy.ndarray
        (M,) float64 spread, rad; 0 for an empty box.
    """
    n, c, s = box[:, 0], box[:, 1], box[:, 2]
    r = np.minimum(np.maximum(np.hypot(c, s) / np.maximum(n, 1.0), 1e-12), 1.0)
    # Std of the doubled angle is sqrt(-2 ln R); halve it back to the normal's angle.
    spread: FloatArray = 0.5 * np.sqrt(-2.0 * np.log(r))
    return spread


def mean_orientation(box: FloatArray) -> FloatArray:
    """Mean normal orientation in boxes: half the angle of the mean doubled-angle vector.

    Parameters
    ----------
    box : numpy.ndarray
        (M, 3) float64 box moments (see :meth:`OrientationTables.box_moments`).

    Returns
    -------
    numpy.ndarray
        (M,) float64 axial angle, rad in [-pi/2, pi/2] (compare with
        :func:`axial_difference`); 0 for an empty box.
    """
    mean: FloatArray = 0.5 * np.arctan2(box[:, 2], box[:, 1])
    return mean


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
