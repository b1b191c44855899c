"""Finger collision and gripper opening (paper section III).

Each finger is a rectangle ``finger_width_px`` across the grasp axis by ``finger_thickness_px``
along it, its inner face centred on its contact, lying outside the jaw gap (see
:class:`~planner_core.Gripper`). The rectangle is sampled on a one-pixel grid of points and the
samples that fall on any part's pixels (the obstacle mask, so neighbouring parts count too) are
counted; more than ``collision_tolerance_px`` is a collision. The tolerance absorbs the
quantisation at the contact itself, as in the paper. A finger of more than
:data:`MAX_FINGER_SAMPLES` grid points (a finger over 16384 px^2, up to the 1024 x 1024 px a
:class:`~planner_core.Gripper` allows) is sampled on a coarser grid of at most that many points,
each counting for the one-pixel-grid points it stands for, so that the check's cost and memory
stay bounded.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner_core.config import Gripper
from planner_core.opposite import lookup_points

FloatArray = NDArray[np.float64]

# Most points one finger rectangle is sampled at: every pixel of a finger up to 16384 px^2
# (128 x 128, or 16 x 1024), a coarser grid beyond. A batch checks 2 fingers a candidate, and
# the grid of each gripper is cached, so this bounds both.
MAX_FINGER_SAMPLES = 1 << 14


def _grid(gripper: Gripper) -> tuple[int, int, float]:
    """Points along and across the finger, and how many one-pixel-grid points each stands for
    (1.0 unless the one-pixel grid has more than MAX_FINGER_SAMPLES points)."""
    nu = max(1, math.ceil(gripper.finger_thickness_px))
    nv = max(1, math.ceil(gripper.finger_width_px))
    if nu * nv <= MAX_FINGER_SAMPLES:
        return nu, nv, 1.0
    # The same factor on both sides keeps the cells as square as the one-pixel grid's.
    s = math.sqrt(nu * nv / MAX_FINGER_SAMPLES)
    gu = max(1, math.floor(nu / s))
    gv = max(1, min(math.floor(nv / s), MAX_FINGER_SAMPLES // gu))
    return gu, gv, nu * nv / (gu * gv)


@functools.lru_cache(maxsize=32)
def finger_offsets(gripper: Gripper) -> tuple[FloatArray, FloatArray]:
    """Sample offsets (along, across) in px covering one finger rectangle, at the centres of a
    grid of equal cells: pixel-sized cells (at most 1 px a side), or at most
    :data:`MAX_FINGER_SAMPLES` cells for a larger finger (see :func:`pixels_per_sample`)."""
    nu, nv, _ = _grid(gripper)
    u = (np.arange(nu) + 0.5) * (gripper.finger_thickness_px / nu)
    v = ((np.arange(nv) + 0.5) / nv - 0.5) * gripper.finger_width_px
    uu, vv = np.meshgrid(u, v, indexing="ij")
    out = (uu.ravel(), vv.ravel())
    for a in out:
        a.setflags(write=False)
    return out


def pixels_per_sample(gripper: Gripper) -> float:
    """How many points of the one-pixel grid each of :func:`finger_offsets`'s stands for: 1.0
    unless the finger is larger than :data:`MAX_FINGER_SAMPLES` px^2."""
    return _grid(gripper)[2]


@functools.lru_cache(maxsize=32)
def _finger_basis(gripper: Gripper) -> NDArray[np.float32]:
    """(3, S) float32 rows [1, along, across] of the finger samples, for one matrix product."""
    u, v = finger_offsets(gripper)
    basis = np.stack([np.ones_like(u), u, v]).astype(np.float32)
    basis.setflags(write=False)
    return basis


@dataclass(frozen=True)
class ObstacleMap:
    """Where any part lies, as the finger check reads it. Samples off the image are free.

    Attributes
    ----------
    mask : numpy.ndarray
        HxW uint8, 1 where any part lies, 0 elsewhere.
    """

    mask: NDArray[np.uint8]

    @staticmethod
    def of(obstacles: NDArray[np.uint8]) -> ObstacleMap:
        """The map of an HxW obstacle mask (0 free, 1 part); one serves every gripper (lookups
        off the mask count as free, so no margin is added)."""
        return ObstacleMap(np.ascontiguousarray(obstacles, dtype=np.uint8))


def finger_corners(
    contact: tuple[float, float], outward: tuple[float, float], gripper: Gripper
) -> NDArray[np.float64]:
    """(4, 2) corners (x, y) of the finger whose inner face is centred on ``contact``.

    ``outward`` is the unit axis direction pointing away from the jaw gap.
    """
    cx, cy = contact
    ox, oy = outward
    px, py = -oy, ox
    half = gripper.finger_width_px / 2.0
    t = gripper.finger_thickness_px
    return np.array(
        [
            [cx + half * px, cy + half * py],
            [cx + t * ox + half * px, cy + t * oy + half * py],
            [cx + t * ox - half * px, cy + t * oy - half * py],
            [cx - half * px, cy - half * py],
        ]
    )


def finger_hits_at(
    obstacles: ObstacleMap, contact: FloatArray, outward: FloatArray, *, gripper: Gripper
) -> FloatArray:
    """How much obstacle lies under each finger, for stacked contacts and directions.

    Parameters
    ----------
    obstacles : ObstacleMap
        Where any part lies (image coordinates).
    contact : numpy.ndarray
        (2, N) float64 contact points (inner-face centres), rows x and y, px.
    outward : numpy.ndarray
        (2, N) float64 unit axis directions pointing away from the jaw gap.
    gripper : Gripper

    Returns
    -------
    numpy.ndarray
        (N,) float64: the finger samples whose nearest pixel is an obstacle pixel, times
        :func:`pixels_per_sample` (so the count of one-pixel-grid samples; a whole number
        unless the finger is larger than :data:`MAX_FINGER_SAMPLES` px^2).
    """
    n = contact.shape[1]
    if n == 0:
        return np.zeros(0)
    # Sample = contact + u*outward + v*perp with perp = (-oy, ox): every sample of every finger
    # is one matrix product [[cx, ox, -oy], [cy, oy, ox]] @ [1, u, v], and one lookup (or a
    # few, for a batch larger than MAX_LOOKUP_SAMPLES samples).
    a = np.empty((2, n, 3), np.float32)
    a[:, :, 0], a[:, :, 1] = contact, outward
    a[0, :, 2], a[1, :, 2] = -outward[1], outward[0]
    hit = lookup_points(obstacles.mask, a, _finger_basis(gripper), outside=0)
    counts = (hit != 0).sum(axis=1, dtype=np.int64)
    weight = pixels_per_sample(gripper)
    hits: FloatArray = counts.astype(np.float64) if weight == 1.0 else counts * weight
    return hits
