"""Opposite-contact search along the inward normal, with the concave validity rule.

From a first contact on boundary pixel ``c`` with inward unit normal ``n``, the opposite contact
is the FIRST interior-to-exterior transition along the ray ``c + t*n`` (t > 0): sample pixels are
``round(c + t*n)``. Taking the first transition is the paper's validity check for concave parts:
the segment between the two contacts lies inside the part by construction, and a farther
boundary across a gap (paper fig. 4, the invalid point) is never returned.

The paper finds the transition by binary search over inside/outside. We get the same point, with
the same logarithmic number of steps on convex parts, by safe stepping on a distance map: from a
sample whose pixel is at least ``d`` from every outside pixel, every sample within
``d - sqrt(2)`` is inside, so the search jumps that far, and creeps in 0.5 px steps near the
boundary. It therefore returns the first outside sample of a 0.5 px march, to within 0.5 px.
The distance map is computed on a 2x-coarser grid (a quarter of the work), which still gives a
valid lower bound (see :class:`DistanceMap`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from planner_core.encoding import BACKGROUND, INTERIOR

FloatArray = NDArray[np.float64]

MIN_STEP_PX = 0.5
# Slack of a safe jump of 2*d_coarse: sqrt(2) for the coarse-to-fine bound (see DistanceMap)
# plus sqrt(2) for the two samples' distances to their pixel centres.
_SAFETY_PX = 2.0 * math.sqrt(2.0) + 1e-6
_PROBE_PX = 1.5
# Largest ratio of OpenCV's 5x5 chamfer distance (weights 1, 1.4, 2.1969) to the Euclidean
# distance (measured: 1.0192); tests/planner_core/test_opposite.py checks it.
CHAMFER5_MAX_RATIO = 1.02
_BLOCK = np.ones((2, 2), np.uint8)


@dataclass(frozen=True)
class DistanceMap:
    """What the opposite-point search looks up: the part mask and a distance lower bound.

    ``coarse`` is a lower bound of the Euclidean distance transform of the 2x2-block minimum of
    the mask (a coarse pixel is inside only when its four pixels are). For a pixel ``P`` in
    coarse pixel ``L`` and any outside pixel ``o`` (which lies in an outside coarse pixel),
    ``|P - o| >= 2 * coarse[L] - sqrt(2)``: each pixel centre is within sqrt(2)/2 px of its
    coarse centre.

    Attributes
    ----------
    inside : numpy.ndarray
        HxW uint8, 1 on the part.
    coarse : numpy.ndarray
        (ceil(H/2), ceil(W/2)) float32 lower bounds of the distances, in coarse pixels.
    """

    inside: NDArray[np.uint8]
    coarse: NDArray[np.float32]


def inside_distance(mask: NDArray[np.uint8]) -> DistanceMap:
    """Build the :class:`DistanceMap` of a part mask (HxW uint8, nonzero on the part)."""
    inside = (mask != 0).astype(np.uint8)
    # 2x2 block minimum: erode with a 2x2 kernel anchored top-left, keep every other pixel.
    # (Outside the array counts as outside, so an odd last row or column is handled too.)
    blocks = cv2.erode(
        inside, _BLOCK, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT, borderValue=0
    )[::2, ::2]
    # The 5x5 chamfer transform is deterministic (OpenCV's "precise" one varies in the last
    # bits between calls, which would break bit-for-bit replay) and fast; it overestimates the
    # Euclidean distance by at most CHAMFER5_MAX_RATIO, which we divide out.
    chamfer = cv2.distanceTransform(np.ascontiguousarray(blocks), cv2.DIST_L2, 5)
    coarse = (chamfer * np.float32(1.0 / CHAMFER5_MAX_RATIO)).astype(np.float32)
    return DistanceMap(inside, coarse)


def _lookup(image: NDArray[np.generic], x: FloatArray, y: FloatArray, fill: float) -> FloatArray:
    """image[round(y), round(x)] as float64, ``fill`` outside the array."""
    h, w = image.shape
    ix = np.rint(x).astype(np.int64)
    iy = np.rint(y).astype(np.int64)
    ok = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    out = np.full(x.shape, fill, np.float64)
    out[ok] = image[iy[ok], ix[ok]]
    return out


def inward_sign(
    encoded: NDArray[np.uint8], x: FloatArray, y: FloatArray, nx: FloatArray, ny: FloatArray
) -> NDArray[np.int8]:
    """+1 if ``(nx, ny)`` points into the part at each contact, -1 if it points out, 0 if unclear.

    The orientation is stored mod pi; the inward side is the one whose probe 1.5 px away is
    more inside (interior > boundary > background). Equal probes (a one-pixel spur, a corner
    the normal does not resolve) give 0: no opposite point is sought there.
    """

    def score(v: FloatArray) -> FloatArray:
        return np.where(v == INTERIOR, 2.0, np.where(v == BACKGROUND, 0.0, 1.0))

    fwd = score(_lookup(encoded, x + _PROBE_PX * nx, y + _PROBE_PX * ny, BACKGROUND))
    back = score(_lookup(encoded, x - _PROBE_PX * nx, y - _PROBE_PX * ny, BACKGROUND))
    return np.sign(fwd - back).astype(np.int8)


def first_exit(
    dmap: DistanceMap,
    x: FloatArray,
    y: FloatArray,
    dx: FloatArray,
    dy: FloatArray,
    *,
    max_t_px: float,
) -> FloatArray:
    """Distance along each ray to its first sample outside the part.

    Parameters
    ----------
    dmap : DistanceMap
        From :func:`inside_distance`. The mask must have background all round its border (the
        planner's crops have a margin), so every ray leaves the part inside the array.
    x, y : numpy.ndarray
        (N,) float64 ray origins (px), on part pixels.
    dx, dy : numpy.ndarray
        (N,) float64 unit directions.
    max_t_px : float
        Give up beyond this distance.

    Returns
    -------
    numpy.ndarray
        (N,) float64 ``t`` of the first outside sample (the last step is always 0.5 px), or
        ``inf`` when none lies within ``max_t_px``.
    """
    h, w = dmap.inside.shape
    wc = dmap.coarse.shape[1]
    inside = dmap.inside.ravel()
    coarse = dmap.coarse.ravel()
    n = x.size
    t_exit = np.full(n, np.inf)
    t = np.full(n, MIN_STEP_PX)
    active = np.arange(n)
    # Each pass either advances a ray by >= 0.5 px or retires it, so this bound is never hit
    # before max_t_px; it only guards against a bug turning into a hang.
    for _ in range(int(2 * max_t_px / MIN_STEP_PX) + 4):
        if active.size == 0:
            break
        ta = t[active]
        # Clipping keeps a malformed call (no margin) in bounds; with a margin it never acts.
        ix = np.clip(np.rint(x[active] + ta * dx[active]).astype(np.int64), 0, w - 1)
        iy = np.clip(np.rint(y[active] + ta * dy[active]).astype(np.int64), 0, h - 1)
        out = inside[iy * w + ix] == 0
        t_exit[active[out]] = ta[out]
        d = coarse[(iy >> 1) * wc + (ix >> 1)]
        t_next = ta + np.maximum(2.0 * d - _SAFETY_PX, MIN_STEP_PX)
        t[active] = t_next
        active = active[~out & (t_next <= max_t_px)]
    return t_exit
