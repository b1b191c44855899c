"""Finger collision and gripper opening (paper section III).

Each finger is a rectangle ``finger_width_px`` across the grasp axis by ``finger_thickness_px``
along it, its inner face centred on its contact, lying outside the jaw gap (see
:class:`~planner_core.Gripper`). The rectangle is sampled on a one-pixel grid of points and the
samples that fall on any part's pixels (the obstacle mask, so neighbouring parts count too) are
counted; more than ``collision_tolerance_px`` is a collision. The tolerance absorbs the
quantisation at the contact itself, as in the paper.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from planner_core.config import Gripper

FloatArray = NDArray[np.float64]


def finger_offsets(gripper: Gripper) -> tuple[FloatArray, FloatArray]:
    """Sample offsets (along, across) in px covering one finger rectangle, pixel-centre spaced."""
    nu = max(1, math.ceil(gripper.finger_thickness_px))
    nv = max(1, math.ceil(gripper.finger_width_px))
    u = (np.arange(nu) + 0.5) * (gripper.finger_thickness_px / nu)
    v = ((np.arange(nv) + 0.5) / nv - 0.5) * gripper.finger_width_px
    uu, vv = np.meshgrid(u, v, indexing="ij")
    return uu.ravel(), vv.ravel()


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


def finger_hits(
    obstacles: NDArray[np.uint8],
    cx: FloatArray,
    cy: FloatArray,
    ox: FloatArray,
    oy: FloatArray,
    gripper: Gripper,
) -> NDArray[np.int64]:
    """Number of obstacle pixels under each finger.

    Parameters
    ----------
    obstacles : numpy.ndarray
        HxW uint8, nonzero where any part lies (image coordinates). Outside it is free.
    cx, cy : numpy.ndarray
        (N,) float64 contact points (inner-face centres), px.
    ox, oy : numpy.ndarray
        (N,) float64 unit axis direction pointing away from the jaw gap.
    gripper : Gripper

    Returns
    -------
    numpy.ndarray
        (N,) int64 counts of finger samples that fall on obstacle pixels.
    """
    u, v = finger_offsets(gripper)
    # Sample = contact + u*outward + v*perp, with perp = (-oy, ox).
    sx = cx[:, None] + u[None, :] * ox[:, None] - v[None, :] * oy[:, None]
    sy = cy[:, None] + u[None, :] * oy[:, None] + v[None, :] * ox[:, None]
    h, w = obstacles.shape
    ix = np.rint(sx).astype(np.int64)
    iy = np.rint(sy).astype(np.int64)
    ok = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    hit = np.zeros(ix.shape, bool)
    hit[ok] = obstacles[iy[ok], ix[ok]] != 0
    counts: NDArray[np.int64] = hit.sum(axis=1)
    return counts
