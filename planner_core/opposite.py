"""Opposite-contact search along the inward normal, with the concave validity rule.

From a first contact on boundary pixel ``c`` with inward unit normal ``n``, the opposite contact
is the FIRST interior-to-exterior transition along the ray ``c + t*n`` (t > 0), sampled every
0.5 px: sample ``k`` is the pixel nearest ``c + 0.5*k*n`` (rounding half to even). Taking the
first transition is the paper's validity check for concave parts: the segment between the two
contacts lies inside the part by construction, and a farther boundary across a gap (paper
fig. 4, the invalid point) is never returned.

The paper finds the transition by binary search over inside/outside. Here the samples of many
rays are looked up at once: the sample positions are one small matrix product (origin and
direction times ``[1, t]``) and the lookups one ``cv2.remap`` (nearest pixel, outside the array
= outside the part), so a batch of rays costs a handful of vectorised calls whatever their
length, and the answer is exactly the first outside sample of the 0.5 px march (positions are
float32; the answer and the sample before it are checked in float64). A lookup takes at most
:data:`MAX_LOOKUP_SAMPLES` samples: a typical batch is one lookup; a larger one is marched in
chunks of rays and, along them, in segments, only the rays not yet out going on to the next
segment (the same samples, so the same answer). Both contacts are then put on the part's pixel
edge by a second such lookup: 15 samples across the last 0.5 px bracket locate the crossing to
1/32 px, as four bisections would.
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
# Most samples (points) one lookup takes, in the ray search and in the finger check. A lookup
# holds ~9 bytes a sample (float32 x and y, the uint8 result), so this bounds a batch's memory
# (~40 MB) whatever the image, the part, the gripper or max_level; a typical 640x480 batch
# (~50-200 rays of a few hundred samples) is one lookup. (The one exception: the rare ray
# marched again in float64, see _checked, is looked up whole, at most ~4 samples a pixel of
# the image's diagonal.) A module constant, so tests can shrink it.
MAX_LOOKUP_SAMPLES = 1 << 22
# Once a batch needs several lookups, each ray's march is looked up this many samples at
# least at a time: fewer would cost more in per-call overhead than the samples saved.
_MIN_SEGMENT = 256
# Rows of points the numpy fallback of sample_nearest converts at a time (it holds ~40 bytes
# a point: int64 indices and their clipped copies).
_NUMPY_CHUNK = 1 << 20
# How far inside an encoded value is: background 0, boundary codes 1, interior 2.
_INSIDENESS = np.ones(256, np.int8)
_INSIDENESS[BACKGROUND], _INSIDENESS[INTERIOR] = 0, 2


@dataclass(frozen=True)
class InsideMap:
    """A part mask as the opposite search reads it.

    Attributes
    ----------
    inside : numpy.ndarray
        HxW uint8, 1 on the part's pixels and 0 elsewhere (a
        :class:`~planner_core.segmentation.PartRegion` mask is one as it is). Pixels outside
        the array count as outside.
    """

    inside: NDArray[np.uint8]


def sample_nearest(
    image: NDArray[np.uint8], mx: F32Array, my: F32Array, *, outside: int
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
    # Images too large for cv2.remap: the same lookup in numpy, in chunks of rows (its
    # temporaries are several times the points' size).
    values = np.empty((rows, cols), np.uint8)
    step = max(1, _NUMPY_CHUNK // max(cols, 1))
    for a in range(0, rows, step):
        ix = np.rint(mx[a : a + step]).astype(np.int64)
        iy = np.rint(my[a : a + step]).astype(np.int64)
        off = (ix < 0) | (ix >= w) | (iy < 0) | (iy >= h)
        chunk = image[np.clip(iy, 0, h - 1), np.clip(ix, 0, w - 1)]
        chunk[off] = outside
        values[a : a + step] = chunk
    return values


def lookup_points(
    image: NDArray[np.uint8], coefficients: F32Array, basis: F32Array, *, outside: int
) -> NDArray[np.uint8]:
    """:func:`sample_nearest` at the points ``coefficients[i] @ basis``, in lookups of at most
    :data:`MAX_LOOKUP_SAMPLES` points.

    Parameters
    ----------
    image : numpy.ndarray
        HxW uint8.
    coefficients : numpy.ndarray
        (2, N, K) float32: row ``j`` of ``coefficients[0]`` (``[1]``) times ``basis`` is the x
        (y) of the S points of item ``j`` (a ray, a finger).
    basis : numpy.ndarray
        (K, S) float32, C-contiguous.
    outside : int
        The value of points whose nearest pixel is off the array.

    Returns
    -------
    numpy.ndarray
        (N, S) uint8. Chunking the items changes nothing: each point is the same product.
    """
    _, n, k = coefficients.shape
    s = basis.shape[1]
    rows = max(1, MAX_LOOKUP_SAMPLES // max(s, 1))
    if n <= rows:
        p = coefficients.reshape(2 * n, k) @ basis
        return sample_nearest(image, p[:n], p[n:], outside=outside)
    out = np.empty((n, s), np.uint8)
    for a in range(0, n, rows):
        c = coefficients[:, a : a + rows]
        m = c.shape[1]
        p = c.reshape(2 * m, k) @ basis
        out[a : a + m] = sample_nearest(image, p[:m], p[m:], outside=outside)
    return out


def _basis(steps: FloatArray) -> F32Array:
    """(2, S) float32 rows ``[1, t]``: one matrix product with ``[[x, dx], [y, dy]]`` rows
    gives every point ``origin + t * direction`` of every ray."""
    b = np.ones((2, steps.size), np.float32)
    b[1] = steps
    b.setflags(write=False)
    return b


def _coefficients(origin: FloatArray, direction: FloatArray) -> F32Array:
    """(2, N, 2) float32 ``[[x, dx], [y, dy]]`` of (2, N) origins and directions: times a
    :func:`_basis` they give the rays' points (see :func:`lookup_points`)."""
    a = np.empty((2, origin.shape[1], 2), np.float32)
    a[:, :, 0], a[:, :, 1] = origin, direction
    return a


@functools.lru_cache(maxsize=16)
def _steps(k: int) -> tuple[FloatArray, F32Array]:
    """The first ``k`` sample distances of the 0.5 px march, with the basis for the 2 px
    behind the origin (``_BACK_STEPS``) followed by the march. (A few parts' lengths are
    kept: each is ~16 bytes a sample.)"""
    steps = np.arange(1, k + 1, dtype=np.float64) * MIN_STEP_PX
    steps.setflags(write=False)
    return steps, _basis(np.concatenate([-_BACK_STEPS, steps]))


def _march_length(dmap: InsideMap, max_t_px: float) -> int:
    """How many 0.5 px samples are worth examining: up to ``max_t_px``, and no farther than a
    ray from any pixel can stay on the array (beyond it every sample is outside)."""
    h, w = dmap.inside.shape
    return int(min(max_t_px, math.hypot(h, w) + 1.0) / MIN_STEP_PX) + 1


def _first_out(inside: NDArray[np.uint8], steps: FloatArray) -> FloatArray:
    """The first outside sample of each ray given its (N, S) inside lookups at ``steps``
    (inf: none)."""
    n = inside.shape[0]
    if inside.shape[1] == 0:
        return np.full(n, np.inf)
    # The first 0 of each row is the exit; a row without one never left.
    first = inside.argmin(axis=1)
    t: FloatArray = np.where(inside[np.arange(n), first] == 0, steps[first], np.inf)
    return t


def _checked(
    dmap: InsideMap, origin: FloatArray, direction: FloatArray, steps: FloatArray, t: FloatArray
) -> FloatArray:
    """Exits ``t`` of a float32 march, checked in float64.

    The bulk lookups use float32 positions, which can round to the other pixel when a sample
    sits within ~1e-5 px of a pixel border. The returned sample and its predecessor are
    therefore looked up again from float64 positions (as ``round(origin + t*direction)`` reads
    them), and the rare ray where they disagree is marched again in float64.
    """
    found = np.isfinite(t)
    # The exit and the sample before it (columns), rounded in float64 (exact integers in
    # float32), in chunks of rays.
    pair = np.where(found, t, MIN_STEP_PX)[:, None] - np.array([0.0, MIN_STEP_PX])
    check = np.empty(pair.shape, np.uint8)
    rows = max(1, MAX_LOOKUP_SAMPLES // 2)
    for a in range(0, t.size, rows):
        p = pair[a : a + rows]
        px = np.rint(origin[0, a : a + rows, None] + p * direction[0, a : a + rows, None])
        py = np.rint(origin[1, a : a + rows, None] + p * direction[1, a : a + rows, None])
        check[a : a + rows] = sample_nearest(
            dmap.inside, px.astype(np.float32), py.astype(np.float32), outside=0
        )
    sound = (check[:, 0] == 0) & ((pair[:, 1] <= 0) | (check[:, 1] != 0))
    bad = (found & ~sound).nonzero()[0]
    # In chunks of rays: the float64 positions take four times a float32 lookup's bytes.
    rows = max(1, MAX_LOOKUP_SAMPLES // (4 * max(steps.size, 1)))
    for a in range(0, bad.size, rows):
        b = bad[a : a + rows]
        bx = np.rint(origin[0, b, None] + steps * direction[0, b, None])
        by = np.rint(origin[1, b, None] + steps * direction[1, b, None])
        out = sample_nearest(dmap.inside, bx.astype(np.float32), by.astype(np.float32), outside=0)
        out = out == 0
        j = out.argmax(axis=1)
        t[b] = np.where(out[np.arange(b.size), j], steps[j], np.inf)
    return t


def _columns(basis: F32Array, a: int, b: int) -> F32Array:
    """Columns ``a:b`` of a basis, C-contiguous like a whole one (so that the matrix product
    takes the same path and gives the same float32 points)."""
    return np.ascontiguousarray(basis[:, a:b])


def _march_segments(
    dmap: InsideMap, coefficients: F32Array, steps: FloatArray, both: F32Array
) -> tuple[FloatArray, FloatArray]:
    """:func:`_march` of a chunk of rays (their (2, M, 2) coefficients) small enough that its
    first lookup fits in :data:`MAX_LOOKUP_SAMPLES`: the 2 px behind and the start of the
    march, then segment after segment, for the rays not yet out only. A segment is as long as
    the budget allows for the rays left, so few rays go far in few lookups."""
    nb, k = _BACK_STEPS.size, steps.size
    m = coefficients.shape[1]
    ahead = min(k, max(_MIN_SEGMENT, MAX_LOOKUP_SAMPLES // m - nb), _REMAP_MAX - 1 - nb)
    inside = lookup_points(dmap.inside, coefficients, _columns(both, 0, nb + ahead), outside=0)
    t_back = _back(inside[:, :nb])
    t = _first_out(inside[:, nb:], steps[:ahead])
    done = ahead
    alive = np.isinf(t).nonzero()[0]
    while alive.size and done < k:
        size = min(k - done, max(_MIN_SEGMENT, MAX_LOOKUP_SAMPLES // alive.size), _REMAP_MAX - 1)
        basis = _columns(both, nb + done, nb + done + size)
        inside = lookup_points(dmap.inside, coefficients[:, alive], basis, outside=0)
        t_seg = _first_out(inside, steps[done : done + size])
        t[alive] = t_seg
        alive = alive[np.isinf(t_seg)]
        done += size
    return t_back, t


def _march(
    dmap: InsideMap, origin: FloatArray, direction: FloatArray, k: int
) -> tuple[FloatArray, FloatArray]:
    """The part's edge behind each origin (see :func:`_back`) and the first outside sample of
    the march ``t = 0.5, 1, ..., 0.5*k`` ahead (inf: none).

    A batch whose samples fit in :data:`MAX_LOOKUP_SAMPLES` is one lookup of every sample;
    a larger one goes in chunks of rays, each marched in segments (:func:`_march_segments`).
    Either way the points are the same products, so the answer is the same. (A coarse-to-fine
    march on an eroded mask was tried: its extra calls cost more than the samples it saves, at
    any batch size.)
    """
    steps, both = _steps(k)
    nb = _BACK_STEPS.size
    n = origin.shape[1]
    coefficients = _coefficients(origin, direction)
    if n * (nb + k) <= MAX_LOOKUP_SAMPLES and nb + k < _REMAP_MAX:
        p = coefficients.reshape(2 * n, 2) @ both
        inside = sample_nearest(dmap.inside, p[:n], p[n:], outside=0)
        t_back, t = _back(inside[:, :nb]), _first_out(inside[:, nb:], steps)
    else:
        t_back, t = np.empty(n), np.empty(n)
        rows = max(1, MAX_LOOKUP_SAMPLES // (nb + min(k, _MIN_SEGMENT)))
        for a in range(0, n, rows):
            t_back[a : a + rows], t[a : a + rows] = _march_segments(
                dmap, coefficients[:, a : a + rows], steps, both
            )
    return t_back, _checked(dmap, origin, direction, steps, t)


_EDGE_BASIS = _basis(_EDGE_STEPS)


def _crossing(
    dmap: InsideMap,
    origin: FloatArray,
    direction: FloatArray,
    t_in: FloatArray,
    width: float | FloatArray,
) -> FloatArray:
    """Where each ray crosses the part's pixel edge in the bracket ``t_in + [0, width]`` (on
    the part at ``t_in``, off it at ``t_in + width``), for (2, N) origins and directions.

    15 nearest-pixel lookups 1/16 of the bracket apart; the crossing is the middle of the
    sub-bracket where the first outside point is: the boundary between the last inside pixel
    square and the first outside one, to 1/32 px for a 0.5 px bracket (four bisections).
    """
    coefficients = _coefficients(origin + t_in * direction, width * direction)
    inside = lookup_points(dmap.inside, coefficients, _EDGE_BASIS, outside=0)
    # Index of the first outside point, or the bracket's end (t_out) if all are inside.
    first = np.where(inside.all(axis=1), _EDGE_DIVISIONS - 1, inside.argmin(axis=1))
    crossing: FloatArray = t_in + width * ((first + 0.5) / _EDGE_DIVISIONS)
    return crossing


def _back(inside: NDArray[np.uint8]) -> FloatArray:
    """Distance back along the reversed normal to the part's pixel edge, from the lookups at
    ``_BACK_STEPS`` (1/32, 2/32, ... 2 px) behind each origin: the middle of the 1/32 px
    bracket before the first outside point; nan where none is (the normal does not point out
    of the part there)."""
    first = inside.argmin(axis=1)
    out = inside[np.arange(inside.shape[0]), first] == 0
    t: FloatArray = np.where(out, _BACK_STEPS[first] - EDGE_RESOLUTION_PX / 2, np.nan)
    return t


_PROBE_BASIS = _basis(np.array([_PROBE_PX, -_PROBE_PX]))


def inward_sign(
    encoded: NDArray[np.uint8], x: FloatArray, y: FloatArray, nx: FloatArray, ny: FloatArray
) -> NDArray[np.int8]:
    """+1 if ``(nx, ny)`` points into the part at each contact, -1 if it points out, 0 if unclear.

    The orientation is stored mod pi; the inward side is the one whose probe 1.5 px away is
    more inside (interior > boundary > background). Equal probes (a one-pixel spur, a corner
    the normal does not resolve) give 0: no opposite point is sought there. Probes off the
    array count as background.
    """
    coefficients = _coefficients(np.array([x, y]), np.array([nx, ny]))
    probes = lookup_points(encoded, coefficients, _PROBE_BASIS, outside=BACKGROUND)
    score = _INSIDENESS[probes]
    sign: NDArray[np.int8] = np.sign(score[:, 0] - score[:, 1]).astype(np.int8)
    return sign


def opposite_contacts(
    dmap: InsideMap, origin: FloatArray, direction: FloatArray, *, max_t_px: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Both contacts of every ray at once: the part's edge behind the origin, the first exit
    of the 0.5 px march and the edge crossing just before it, in lookups of at most
    :data:`MAX_LOOKUP_SAMPLES` samples (one for the 2 px behind and the march of a typical
    batch, one for the edge).

    Parameters
    ----------
    dmap : InsideMap
        The part. Pixels off the array count as outside.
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
        (N,) float64 ``t`` (a multiple of 0.5) of the first outside sample ``round(origin +
        t*direction)`` of the 0.5 px march; inf when none lies within ``max_t_px``.
    t_edge : numpy.ndarray
        (N,) float64 where the ray crosses the part's pixel edge in ``[t_exit - 0.5, t_exit]``,
        to 1/32 px; meaningless where ``t_exit`` is inf.
    """
    t_back, t_exit = _march(dmap, origin, direction, _march_length(dmap, max_t_px))
    t_exit[t_exit > max_t_px] = np.inf
    t_in = np.where(np.isfinite(t_exit), t_exit - MIN_STEP_PX, 0.0)
    return t_back, t_exit, _crossing(dmap, origin, direction, t_in, MIN_STEP_PX)
