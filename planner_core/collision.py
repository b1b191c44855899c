"""Finger collision and gripper opening (paper section III).

Each finger is a rectangle ``finger_width_px`` across the grasp axis by ``finger_thickness_px``
along it, its inner face centred on its contact, lying outside the jaw gap (see
:class:`~planner_core.Gripper`). The rectangle is sampled on a one-pixel grid of points and the
samples that fall on any part's pixels (the obstacle mask, so neighbouring parts count too) are
counted; more than ``collision_tolerance_px`` is a collision. The tolerance absorbs the
quantisation at the contact itself, as in the paper.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner_core.config import Gripper
from planner_core.opposite import sample_nearest

FloatArray = NDArray[np.float64]


@functools.lru_cache(maxsize=32)
def finger_offsets(gripper: Gripper) -> tuple[FloatArray, FloatArray]:
    """Sample offsets (along, across) in px covering one finger rectangle, pixel-centre spaced."""
    nu = max(1, math.ceil(gripper.finger_thickness_px))
    nv = max(1, math.ceil(gripper.finger_width_px))
    u = (np.arange(nu) + 0.5) * (gripper.finger_thickness_px / nu)
    v = ((np.arange(nv) + 0.5) / nv - 0.5) * gripper.finger_width_px
    uu, vv = np.meshgrid(u, v, indexing="ij")
    out = (uu.ravel(), vv.ravel())
    for a in out:
        a.setflags(write=False)
    return out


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
    def of(obstacles: NDArray[np.uint8], gripper: Gripper | None = None) -> ObstacleMap:
        """The map of an HxW obstacle mask (0 free, 1 part).

        ``gripper`` is not needed (lookups off the mask count as free, so no margin is added);
        it is accepted so that a map can be built for a given gripper as before.
        """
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


def finger_hits(
    obstacles: ObstacleMap,
    cx: FloatArray,
    cy: FloatArray,
    ox: FloatArray,
    oy: FloatArray,
    gripper: Gripper,
) -> NDArray[np.int64]:
    """Number of obstacle pixels under each finger.

    Parameters
    ----------
    obstacles : ObstacleMap
        Where any part lies (image coordinates).
    cx, cy : numpy.ndarray
        (N,) float64 contact points (inner-face centres), px.
    ox, oy : numpy.ndarray
        (N,) float64 unit axis direction pointing away from the jaw gap.
    gripper : Gripper

    Returns
    -------
    numpy.ndarray
        (N,) int64 counts of finger samples whose nearest pixel is an obstacle pixel.
    """
    return finger_hits_at(obstacles, np.array([cx, cy]), np.array([ox, oy]), gripper)


def finger_hits_at(
    obstacles: ObstacleMap, contact: FloatArray, outward: FloatArray, gripper: Gripper
) -> NDArray[np.int64]:
    """Number of obstacle pixels under each finger, for stacked contacts and directions.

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
        (N,) int64 counts of finger samples whose nearest pixel is an obstacle pixel.
    """
    n = contact.shape[1]
    if n == 0:
        return np.zeros(0, np.int64)
    # Sample = contact + u*outward + v*perp with perp = (-oy, ox): every sample of every finger
    # is one matrix product [[cx, ox, -oy], [cy, oy, ox]] @ [1, u, v], and one lookup.
    a = np.empty((2, n, 3), np.float32)
    a[:, :, 0], a[:, :, 1] = contact, outward
    a[0, :, 2], a[1, :, 2] = -outward[1], outward[0]
    p = a.reshape(2 * n, 3) @ _finger_basis(gripper)
    hit = sample_nearest(obstacles.mask, p[:n], p[n:], 0)
    counts: NDArray[np.int64] = (hit != 0).sum(axis=1, dtype=np.int64)
    return counts
