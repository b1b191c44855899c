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
# Samples 0.5 px apart are examined in blocks: 8 px first (the safe jump is small near the
# boundary the ray starts from), then 4 px, growing for rays that run along the boundary.
_BLOCK_LENGTHS_PX = (8.0, 4.0, 4.0, 4.0, 4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 16.0, 32.0, 64.0)
_BLOCKS = tuple(np.arange(1, 2 * n + 1, dtype=np.float64) * MIN_STEP_PX for n in _BLOCK_LENGTHS_PX)
_MIN_BLOCK_PX = min(_BLOCK_LENGTHS_PX)
_BACK_STEPS = MIN_STEP_PX * np.arange(1, 5, dtype=np.float64)
_BISECTIONS = 4
# Slack of a safe jump of 2*d_coarse: sqrt(2) for the coarse-to-fine bound (see DistanceMap)
# plus sqrt(2) for the two samples' distances to their pixel centres.
_SAFETY_PX = 2.0 * math.sqrt(2.0) + 1e-6
_PROBE_PX = 1.5
# Largest ratio of OpenCV's 5x5 chamfer distance (weights 1, 1.4, 2.1969) to the Euclidean
# distance (measured: 1.0192); tests/planner_core/test_opposite.py checks it.
CHAMFER5_MAX_RATIO = 1.02
_BLOCK = np.ones((2, 2), np.uint8)
# How far inside an encoded value is: background 0, boundary codes 1, interior 2.
_INSIDENESS = np.ones(256, np.int8)
_INSIDENESS[BACKGROUND], _INSIDENESS[INTERIOR] = 0, 2


@dataclass(frozen=True)
class DistanceMap:
    """What the opposite-point search looks up: for every pixel, how far a ray may safely jump.

    The distance lower bound comes from a 2x-coarser grid (a quarter of the work): the
    Euclidean distance transform of the 2x2-block minimum of the mask (a coarse pixel is inside
    only when its four pixels are). For a pixel ``P`` in coarse pixel ``L`` and any outside
    pixel ``o`` (which lies in an outside coarse pixel), ``|P - o| >= 2 * d(L) - sqrt(2)``: each
    pixel centre is within sqrt(2)/2 px of its coarse centre. A jump of ``s`` from a sample
    whose pixel is ``P`` meets only pixels within ``s + sqrt(2)`` of ``P``, hence the safe jump
    ``2 * d(L) - 2*sqrt(2)``.

    Attributes
    ----------
    step : numpy.ndarray
        HxW float32: the safe jump (px, >= 0) from each part pixel, and -1 on every pixel
        outside the part.
    """

    step: NDArray[np.float32]


def inside_distance(mask: NDArray[np.uint8]) -> DistanceMap:
    """Build the :class:`DistanceMap` of a part mask (HxW uint8, nonzero on the part)."""
    inside = (mask != 0).astype(np.uint8)
    h, w = inside.shape
    # 2x2 block minimum: erode with a 2x2 kernel anchored top-left, keep every other pixel.
    # (Outside the array counts as outside, so an odd last row or column is handled too.)
    blocks = cv2.erode(
        inside, _BLOCK, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT, borderValue=0
    )[::2, ::2]
    # The 5x5 chamfer transform is deterministic (OpenCV's "precise" one varies in the last
    # bits between calls, which would break bit-for-bit replay) and fast; it overestimates the
    # Euclidean distance by at most CHAMFER5_MAX_RATIO, which we divide out.
    chamfer = cv2.distanceTransform(np.ascontiguousarray(blocks), cv2.DIST_L2, 5)
    coarse = chamfer * np.float32(2.0 / CHAMFER5_MAX_RATIO) - np.float32(_SAFETY_PX)
    fine = cv2.resize(
        coarse, (2 * coarse.shape[1], 2 * coarse.shape[0]), interpolation=cv2.INTER_NEAREST
    )[:h, :w]
    step = np.where(inside != 0, np.maximum(fine, np.float32(0.0)), np.float32(-1.0))
    return DistanceMap(step)


def _flat(x: FloatArray, y: FloatArray, w: int) -> NDArray[np.int64]:
    """Flat index of the nearest pixel of each point (row-major, row length ``w``).

    Points off the array give wrong or clipped indices; the search reads such samples only
    after a ray's true exit (every sample before it is on the part), so they never matter.
    """
    flat: NDArray[np.int64] = np.rint(y).astype(np.int64) * w + np.rint(x).astype(np.int64)
    return flat


def inward_sign(
    encoded: NDArray[np.uint8], x: FloatArray, y: FloatArray, nx: FloatArray, ny: FloatArray
) -> NDArray[np.int8]:
    """+1 if ``(nx, ny)`` points into the part at each contact, -1 if it points out, 0 if unclear.

    The orientation is stored mod pi; the inward side is the one whose probe 1.5 px away is
    more inside (interior > boundary > background). Equal probes (a one-pixel spur, a corner
    the normal does not resolve) give 0: no opposite point is sought there. Probes off the
    array count as background.
    """
    h, w = encoded.shape
    px = np.concatenate([x + _PROBE_PX * nx, x - _PROBE_PX * nx])
    py = np.concatenate([y + _PROBE_PX * ny, y - _PROBE_PX * ny])
    ix, iy = np.rint(px).astype(np.int64), np.rint(py).astype(np.int64)
    off = (ix < 0) | (ix >= w) | (iy < 0) | (iy >= h)
    score = np.take(_INSIDENESS, np.take(encoded, iy * w + ix, mode="clip"))
    score[off] = 0
    k = x.size
    sign: NDArray[np.int8] = np.sign(score[:k] - score[k:]).astype(np.int8)
    return sign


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
        (N,) float64 ``t`` of the first outside sample (always 0.5 px after an inside one), or
        ``inf`` when none lies within ``max_t_px``.
    """
    w = dmap.step.shape[1]
    step = dmap.step.ravel()
    t_exit = np.full(x.size, np.inf)
    # State of the rays still searching, compacted as they finish. Every pass jumps each ray as
    # far as is safe from its current (inside) sample, then examines the next block of 0.5 px
    # samples: the first outside one is the exit, else the ray moves to the block's end.
    idx = np.arange(x.size)
    t = np.zeros(x.size)
    px, py, ux, uy = x.copy(), y.copy(), dx, dy
    for it in range(int(max_t_px / _MIN_BLOCK_PX) + 2):
        if idx.size == 0:
            break
        if it:  # the origin is on the boundary: no jump from there
            jump = np.take(step, _flat(px, py, w), mode="clip")
            t += jump
            px += jump * ux
            py += jump * uy
        # A ray still going after a few passes runs along the boundary; ever longer blocks
        # finish such rays in few passes.
        steps = _BLOCKS[min(it, len(_BLOCKS) - 1)]
        bx = px[:, None] + steps * ux[:, None]
        by = py[:, None] + steps * uy[:, None]
        out = np.take(step, _flat(bx, by, w), mode="clip") < 0
        hit = out.any(axis=1)
        last = float(steps[-1])
        if hit.any():
            t_exit[idx[hit]] = t[hit] + steps[np.argmax(out[hit], axis=1)]
        t += last
        keep = ~hit & (t <= max_t_px)
        if not keep.all():
            idx, t, ux, uy = idx[keep], t[keep], ux[keep], uy[keep]
            px, py = px[keep] + last * ux, py[keep] + last * uy
        else:
            px += last * ux
            py += last * uy
    t_exit[t_exit > max_t_px] = np.inf
    return t_exit


def edge_crossing(
    dmap: DistanceMap,
    x: FloatArray,
    y: FloatArray,
    dx: FloatArray,
    dy: FloatArray,
    t_in: FloatArray,
    t_out: FloatArray,
) -> FloatArray:
    """Where each ray crosses the part's pixel edge between an inside and an outside sample.

    Bisects ``[t_in, t_out]`` (``t_in`` on the part, ``t_out`` off it) with nearest-pixel
    lookups, so the crossing of the boundary between the last inside pixel square and the first
    outside one is located to 1/16 of the bracket (1/32 px for a 0.5 px bracket).

    Parameters
    ----------
    dmap : DistanceMap
    x, y, dx, dy : numpy.ndarray
        (N,) float64 ray origins and unit directions.
    t_in, t_out : numpy.ndarray
        (N,) float64 bracket along each ray.

    Returns
    -------
    numpy.ndarray
        (N,) float64 ``t`` of the crossing (the middle of the final bracket).
    """
    w = dmap.step.shape[1]
    step = dmap.step.ravel()
    lo, hi = t_in.copy(), t_out.copy()
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        inside = np.take(step, _flat(x + mid * dx, y + mid * dy, w), mode="clip") >= 0
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    crossing: FloatArray = 0.5 * (lo + hi)
    return crossing


def first_exit_back(
    dmap: DistanceMap, x: FloatArray, y: FloatArray, dx: FloatArray, dy: FloatArray
) -> FloatArray:
    """Distance from boundary pixels back along ``-(dx, dy)`` to their first outside sample.

    Looks 0.5, 1.0, ..., 2.0 px out; ``nan`` where none of those is outside (the normal does
    not point out of the part there).
    """
    w = dmap.step.shape[1]
    steps = _BACK_STEPS
    bx = x[:, None] - steps * dx[:, None]
    by = y[:, None] - steps * dy[:, None]
    out = np.take(dmap.step.ravel(), _flat(bx, by, w), mode="clip") < 0
    t: FloatArray = np.where(out.any(axis=1), steps[np.argmax(out, axis=1)], np.nan)
    return t
