"""Opposite-contact search along the inward normal, with the concave validity rule.

From a first contact on boundary pixel ``c`` with inward unit normal ``n``, the opposite contact
is the FIRST interior-to-exterior transition along the ray ``c + t*n`` (t > 0), sampled every
0.5 px: sample ``k`` is the pixel nearest ``c + 0.5*k*n`` (rounding half to even). Taking the
first transition is the paper's validity check for concave parts: the segment between the two
contacts lies inside the part by construction, and a farther boundary across a gap (paper
fig. 4, the invalid point) is never returned.

The paper finds the transition by binary search over inside/outside. Here every sample of every
ray is looked up at once: the sample positions are one small matrix product (origin and
direction times ``[1, t]``) and the lookups one ``cv2.remap`` (nearest pixel, outside the array
= outside the part), so a batch of rays costs a handful of vectorised calls whatever their
length, and the answer is exactly the first outside sample of the 0.5 px march (positions are
float32; the answer and the sample before it are checked in float64). Both contacts are then
put on the part's pixel edge by a second such lookup: 15 samples across the last 0.5 px bracket
locate the crossing to 1/32 px, as four bisections would.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from planner_core.encoding import BACKGROUND, INTERIOR

FloatArray = NDArray[np.float64]
F32Array = NDArray[np.float32]

MIN_STEP_PX = 0.5
# A 0.5 px bracket is cut into 16: the crossing is located to 1/32 px (four bisections).
_EDGE_DIVISIONS = 16
# Width of the bracket a crossing is located in (px); the crossing is its middle.
EDGE_RESOLUTION_PX = MIN_STEP_PX / _EDGE_DIVISIONS
_EDGE_STEPS = np.arange(1, _EDGE_DIVISIONS, dtype=np.float64) / _EDGE_DIVISIONS
# Behind the first contact, the part's edge is looked for within 2 px at 1/32 px.
_BACK_PX = 2.0
_BACK_STEPS = np.arange(1, int(_BACK_PX * 2 * _EDGE_DIVISIONS) + 1) / (2.0 * _EDGE_DIVISIONS)
_PROBE_PX = 1.5
# cv2.remap needs every side of the source and of the map below SHRT_MAX.
_REMAP_MAX = 32766
# Largest ratio of OpenCV's 5x5 chamfer distance (weights 1, 1.4, 2.1969) to the Euclidean
# distance (measured: 1.0192); tests/planner_core/test_opposite.py checks it.
CHAMFER5_MAX_RATIO = 1.02
# Slack of a safe jump of 2*d_coarse: sqrt(2) for the coarse-to-fine bound (see DistanceMap)
# plus sqrt(2) for the two samples' distances to their pixel centres.
_SAFETY_PX = 2.0 * math.sqrt(2.0) + 1e-6
_BLOCK = np.ones((2, 2), np.uint8)
# How far inside an encoded value is: background 0, boundary codes 1, interior 2.
_INSIDENESS = np.ones(256, np.int8)
_INSIDENESS[BACKGROUND], _INSIDENESS[INTERIOR] = 0, 2


@dataclass(frozen=True)
class DistanceMap:
    """A part mask as the opposite search reads it, with a lower bound of the distance out.

    Attributes
    ----------
    inside : numpy.ndarray
        HxW uint8, 1 on the part's pixels and 0 elsewhere: what the ray search samples. Pixels
        outside the array count as outside.
    step : numpy.ndarray
        HxW float32: from each part pixel, how far a ray may jump without meeting an outside
        pixel (px, >= 0), and -1 on every pixel outside the part. From a 2x-coarser grid (a
        quarter of the work): the Euclidean distance transform of the 2x2-block minimum of the
        mask (a coarse pixel is inside only when its four pixels are). For a pixel ``P`` in
        coarse pixel ``L`` and any outside pixel ``o``, ``|P - o| >= 2 * d(L) - sqrt(2)``; a
        jump of ``s`` from a sample whose pixel is ``P`` meets only pixels within
        ``s + sqrt(2)`` of ``P``, hence the safe jump ``2 * d(L) - 2*sqrt(2)``. Empty (0x0)
        unless built by :func:`inside_distance`: the ray search looks every sample up and
        does not need it (an earlier search jumped by it; the bound stays for callers).
    """

    inside: NDArray[np.uint8]
    step: NDArray[np.float32]

    @staticmethod
    def of(mask: NDArray[np.uint8]) -> DistanceMap:
        """The inside map of a mask (HxW uint8, nonzero on the part), without the distances."""
        inside = cast("NDArray[np.uint8]", np.minimum(mask, 1).astype(np.uint8, copy=False))
        return DistanceMap(inside, np.zeros((0, 0), np.float32))


def inside_distance(mask: NDArray[np.uint8]) -> DistanceMap:
    """Build the :class:`DistanceMap` of a part mask (HxW uint8, nonzero on the part), with
    its safe-jump distances."""
    inside = (mask != 0).astype(np.uint8)
    h, w = inside.shape
    # 2x2 block minimum: erode with a 2x2 kernel anchored top-left, keep every other pixel.
    # (Outside the array counts as outside, so an odd last row or column is handled too.)
    blocks = cv2.erode(
        inside, _BLOCK, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT, borderValue=0
    )[::2, ::2]
    # The 5x5 chamfer transform is deterministic (OpenCV's "precise" one varies in the last
    # bits between calls) and fast; it overestimates the Euclidean distance by at most
    # CHAMFER5_MAX_RATIO, which we divide out.
    chamfer = cv2.distanceTransform(np.ascontiguousarray(blocks), cv2.DIST_L2, 5)
    coarse = chamfer * np.float32(2.0 / CHAMFER5_MAX_RATIO) - np.float32(_SAFETY_PX)
    fine = cv2.resize(
        coarse, (2 * coarse.shape[1], 2 * coarse.shape[0]), interpolation=cv2.INTER_NEAREST
    )[:h, :w]
    step = np.where(inside != 0, np.maximum(fine, np.float32(0.0)), np.float32(-1.0))
    return DistanceMap(inside, step.astype(np.float32))


def sample_nearest(
    image: NDArray[np.uint8], mx: F32Array, my: F32Array, outside: int
) -> NDArray[np.uint8]:
    """Values of the pixels nearest to points (x = ``mx``, y = ``my``), ``outside`` off the array.

    Parameters
    ----------
    image : numpy.ndarray
        HxW uint8.
    mx, my : numpy.ndarray
        (R, S) float32 point coordinates, px. Rounding is half to even (``np.rint``).
    outside : int
        The value of points whose nearest pixel is off the array.

    Returns
    -------
    numpy.ndarray
        (R, S) uint8.
    """
    h, w = image.shape
    rows, cols = mx.shape
    if max(h, w, cols, rows) < _REMAP_MAX and rows > 0 and cols > 0:
        # cv2.remap does every lookup in one call (nearest pixel: cvRound, half to even).
        one = cv2.remap(
            image, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=outside
        )
        return cast("NDArray[np.uint8]", one.reshape(rows, cols))
    if max(h, w, cols) < _REMAP_MAX and rows > 0 and cols > 0:
        # In chunks of rows below its size limit.
        out = [
            cv2.remap(
                image,
                mx[a : a + _REMAP_MAX],
                my[a : a + _REMAP_MAX],
                cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=outside,
            ).reshape(-1, cols)
            for a in range(0, rows, _REMAP_MAX)
        ]
        return cast("NDArray[np.uint8]", out[0] if len(out) == 1 else np.concatenate(out))
    # Images too large for cv2.remap: the same lookup in numpy.
    ix = np.rint(mx).astype(np.int64)
    iy = np.rint(my).astype(np.int64)
    off = (ix < 0) | (ix >= w) | (iy < 0) | (iy >= h)
    values = image[np.clip(iy, 0, h - 1), np.clip(ix, 0, w - 1)]
    values[off] = outside
    return values


@functools.lru_cache(maxsize=64)
def _basis(steps: tuple[float, ...]) -> F32Array:
    """(2, S) float32 rows ``[1, t]``: one matrix product with ``[[x, dx], [y, dy]]`` rows
    gives every point ``origin + t * direction`` of every ray."""
    b = np.ones((2, len(steps)), np.float32)
    b[1] = steps
    b.setflags(write=False)
    return b


def _points(
    origin: FloatArray, direction: FloatArray, basis: F32Array
) -> tuple[F32Array, F32Array]:
    """(N, S) float32 x and y of ``origin + t * direction`` for (2, N) origins and directions
    and the t of ``basis`` (see :func:`_basis`)."""
    n = origin.shape[1]
    a = np.empty((2, n, 2), np.float32)
    a[:, :, 0], a[:, :, 1] = origin, direction
    p = a.reshape(2 * n, 2) @ basis
    return p[:n], p[n:]


@functools.lru_cache(maxsize=64)
def _steps(k: int) -> tuple[FloatArray, F32Array]:
    """The first ``k`` sample distances of the 0.5 px march, with the basis for the 2 px
    behind the origin (``_BACK_STEPS``) followed by the march."""
    steps = np.arange(1, k + 1, dtype=np.float64) * MIN_STEP_PX
    steps.setflags(write=False)
    return steps, _basis(tuple(np.concatenate([-_BACK_STEPS, steps]).tolist()))


def _march_length(dmap: DistanceMap, max_t_px: float) -> int:
    """How many 0.5 px samples are worth examining: up to ``max_t_px``, and no farther than a
    ray from any pixel can stay on the array (beyond it every sample is outside)."""
    h, w = dmap.inside.shape
    return int(min(max_t_px, math.hypot(h, w) + 1.0) / MIN_STEP_PX) + 1


def _exits(
    dmap: DistanceMap,
    origin: FloatArray,
    direction: FloatArray,
    steps: FloatArray,
    inside: NDArray[np.uint8],
) -> FloatArray:
    """The first outside sample of each ray given its (N, S) inside lookups at ``steps``
    (see :func:`_checked`)."""
    n = origin.shape[1]
    if inside.shape[1] == 0:
        return np.full(n, np.inf)
    # The first 0 of each row is the exit; a row without one never left.
    first = inside.argmin(axis=1)
    t: FloatArray = np.where(inside[np.arange(n), first] == 0, steps[first], np.inf)
    return _checked(dmap, origin, direction, steps, t)


def _checked(
    dmap: DistanceMap, origin: FloatArray, direction: FloatArray, steps: FloatArray, t: FloatArray
) -> FloatArray:
    """Exits ``t`` of a float32 march, checked in float64.

    The bulk lookups use float32 positions, which can round to the other pixel when a sample
    sits within ~1e-5 px of a pixel border. The returned sample and its predecessor are
    therefore looked up again from float64 positions (as ``round(origin + t*direction)`` reads
    them), and the rare ray where they disagree is marched again in float64.
    """
    found = np.isfinite(t)
    # The exit and the sample before it, rounded in float64 (exact integers in float32).
    pair = np.where(found, t, MIN_STEP_PX) - np.array([[0.0], [MIN_STEP_PX]])
    pos = np.rint(origin[:, None, :] + pair * direction[:, None, :]).astype(np.float32)
    check = sample_nearest(dmap.inside, pos[0], pos[1], 0)
    sound = (check[0] == 0) & ((pair[1] <= 0) | (check[1] != 0))
    bad = (found & ~sound).nonzero()[0]
    if bad.size:
        bx = np.rint(origin[0, bad, None] + steps * direction[0, bad, None])
        by = np.rint(origin[1, bad, None] + steps * direction[1, bad, None])
        out = sample_nearest(dmap.inside, bx.astype(np.float32), by.astype(np.float32), 0) == 0
        j = out.argmax(axis=1)
        t[bad] = np.where(out[np.arange(bad.size), j], steps[j], np.inf)
    return t


def _march(
    dmap: DistanceMap, origin: FloatArray, direction: FloatArray, k: int
) -> tuple[NDArray[np.uint8], FloatArray]:
    """The inside lookups at ``_BACK_STEPS`` behind each origin, and the first outside sample
    of the march ``t = 0.5, 1, ..., 0.5*k`` ahead (inf: none), from one lookup of every
    sample. (A coarse-to-fine march on an eroded mask was tried: its extra calls cost more
    than the samples it saves, at any batch size.)"""
    steps, both = _steps(k)
    nb = _BACK_STEPS.size
    mx, my = _points(origin, direction, both)
    inside = sample_nearest(dmap.inside, mx, my, 0)
    return inside[:, :nb], _exits(dmap, origin, direction, steps, inside[:, nb:])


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
        The part (see :func:`inside_distance` or :meth:`DistanceMap.of`). Pixels off the array
        count as outside.
    x, y : numpy.ndarray
        (N,) float64 ray origins (px), on part pixels.
    dx, dy : numpy.ndarray
        (N,) float64 unit directions.
    max_t_px : float
        Give up beyond this distance.

    Returns
    -------
    numpy.ndarray
        (N,) float64 ``t`` (a multiple of 0.5) of the first outside sample ``round(origin +
        t*direction)`` of the 0.5 px march, or ``inf`` when none lies within ``max_t_px``.
    """
    origin, direction = np.array([x, y]), np.array([dx, dy])
    t = _march(dmap, origin, direction, _march_length(dmap, max_t_px))[1]
    t[t > max_t_px] = np.inf
    return t


_EDGE_BASIS = _basis(tuple(_EDGE_STEPS.tolist()))


def _crossing(
    dmap: DistanceMap,
    origin: FloatArray,
    direction: FloatArray,
    t_in: FloatArray,
    width: float | FloatArray,
) -> FloatArray:
    """:func:`edge_crossing` for (2, N) origins and directions, brackets ``t_in + [0, width]``."""
    mx, my = _points(origin + t_in * direction, width * direction, _EDGE_BASIS)
    inside = sample_nearest(dmap.inside, mx, my, 0)
    # Index of the first outside point, or the bracket's end (t_out) if all are inside.
    first = np.where(inside.all(axis=1), _EDGE_DIVISIONS - 1, inside.argmin(axis=1))
    crossing: FloatArray = t_in + width * ((first + 0.5) / _EDGE_DIVISIONS)
    return crossing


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

    Samples ``[t_in, t_out]`` (``t_in`` on the part, ``t_out`` off it) at 15 points 1/16 of the
    bracket apart with nearest-pixel lookups and takes the middle of the sub-bracket where the
    first outside point is: the crossing of the boundary between the last inside pixel square
    and the first outside one, to 1/32 px for a 0.5 px bracket (what four bisections give).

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
        (N,) float64 ``t`` of the crossing.
    """
    return _crossing(dmap, np.array([x, y]), np.array([dx, dy]), t_in, t_out - t_in)


def _back(inside: NDArray[np.uint8]) -> FloatArray:
    """Distance back along the reversed normal to the part's pixel edge, from the lookups at
    ``_BACK_STEPS`` (1/32, 2/32, ... 2 px) behind each origin: the middle of the 1/32 px
    bracket before the first outside point; nan where none is (the normal does not point out
    of the part there)."""
    first = inside.argmin(axis=1)
    out = inside[np.arange(inside.shape[0]), first] == 0
    t: FloatArray = np.where(out, _BACK_STEPS[first] - EDGE_RESOLUTION_PX / 2, np.nan)
    return t


def inward_sign(
    encoded: NDArray[np.uint8], x: FloatArray, y: FloatArray, nx: FloatArray, ny: FloatArray
) -> NDArray[np.int8]:
    """+1 if ``(nx, ny)`` points into the part at each contact, -1 if it points out, 0 if unclear.

    The orientation is stored mod pi; the inward side is the one whose probe 1.5 px away is
    more inside (interior > boundary > background). Equal probes (a one-pixel spur, a corner
    the normal does not resolve) give 0: no opposite point is sought there. Probes off the
    array count as background.
    """
    mx, my = _points(np.array([x, y]), np.array([nx, ny]), _PROBE_BASIS)
    score = _INSIDENESS[sample_nearest(encoded, mx, my, BACKGROUND)]
    sign: NDArray[np.int8] = np.sign(score[:, 0] - score[:, 1]).astype(np.int8)
    return sign


_PROBE_BASIS = _basis((_PROBE_PX, -_PROBE_PX))


def opposite_contacts(
    dmap: DistanceMap, origin: FloatArray, direction: FloatArray, *, max_t_px: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Both contacts of every ray at once: the part's edge behind the origin, :func:`first_exit`
    and the :func:`edge_crossing` after the exit, from one lookup for the 2 px behind and the
    march ahead and one for the edge.

    Parameters
    ----------
    dmap : DistanceMap
    origin : numpy.ndarray
        (2, N) float64 first contacts (boundary pixel centres; rows x, y), px.
    direction : numpy.ndarray
        (2, N) float64 unit inward normals.
    max_t_px : float
        Give up beyond this distance.

    Returns
    -------
    t_back : numpy.ndarray
        (N,) float64 distance back along ``-direction`` to the part's edge; nan if not within
        2 px.
    t_exit : numpy.ndarray
        (N,) float64 first outside sample of the 0.5 px march (inf: none within max_t_px).
    t_edge : numpy.ndarray
        (N,) float64 the edge crossing in ``[t_exit - 0.5, t_exit]``; meaningless where
        ``t_exit`` is inf.
    """
    back, t_exit = _march(dmap, origin, direction, _march_length(dmap, max_t_px))
    t_back = _back(back)
    t_exit[t_exit > max_t_px] = np.inf
    t_in = np.where(np.isfinite(t_exit), t_exit - MIN_STEP_PX, 0.0)
    return t_back, t_exit, _crossing(dmap, origin, direction, t_in, MIN_STEP_PX)
