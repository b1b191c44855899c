"""Opposite-contact search along the inward normal, with the concave validity rule.

From a first contact on boundary pixel ``c`` with inward unit normal ``n``, the opposite contact
is the FIRST interior-to-exterior transition along the ray ``c + t*n`` (t > 0): sample pixels are
``round(c + t*n)``. Taking the first transition is the paper's validity check for concave parts:
the segment between the two contacts lies inside the part by construction, and a farther
boundary across a gap (paper fig. 4, the invalid point) is never returned.

The paper finds the transition by binary search over inside/outside. We get the same point, with
the same logarithmic number of steps on convex parts, by safe stepping on the distance transform:
from a sample whose pixel is at distance ``d`` from the nearest outside pixel, every sample within
``d - sqrt(2)`` is inside, so the search jumps that far, and creeps in 0.5 px steps near the
boundary. It therefore returns the first outside sample of a 0.5 px march, to within 0.5 px.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from planner_core.encoding import BACKGROUND, INTERIOR

FloatArray = NDArray[np.float64]

MIN_STEP_PX = 0.5
# A sample's pixel centre is within sqrt(2)/2 of the sample; two such slacks bound a safe jump.
_SAFETY_PX = math.sqrt(2.0) + 1e-6
_PROBE_PX = 1.5


def inside_distance(mask: NDArray[np.uint8]) -> NDArray[np.float32]:
    """Euclidean distance (px) of each part pixel to the nearest background pixel; 0 outside."""
    dist: NDArray[np.float32] = cv2.distanceTransform(
        (mask != 0).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE
    )
    return dist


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
    dist: NDArray[np.float32],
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
    dist : numpy.ndarray
        HxW float32 from :func:`inside_distance` (outside the array counts as outside).
    x, y : numpy.ndarray
        (N,) float64 ray origins (px), on part pixels.
    dx, dy : numpy.ndarray
        (N,) float64 unit directions.
    max_t_px : float
        Give up beyond this distance.

    Returns
    -------
    numpy.ndarray
        (N,) float64 ``t`` of the first outside sample (a multiple of 0.5 px beyond the last
        jump), or ``inf`` when none lies within ``max_t_px``.
    """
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
        d = _lookup(dist, x[active] + ta * dx[active], y[active] + ta * dy[active], 0.0)
        out = d == 0.0
        t_exit[active[out]] = ta[out]
        t_next = ta + np.maximum(d - _SAFETY_PX, MIN_STEP_PX)
        t[active] = t_next
        active = active[~out & (t_next <= max_t_px)]
    return t_exit
