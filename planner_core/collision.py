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
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from planner_core.config import Gripper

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


def finger_reach_px(gripper: Gripper) -> int:
    """Farthest a finger sample lies from its contact, rounded up, plus a pixel of rounding."""
    return math.ceil(math.hypot(gripper.finger_thickness_px, gripper.finger_width_px / 2)) + 1


@dataclass(frozen=True)
class ObstacleMap:
    """The obstacle mask with a free margin as wide as a finger's reach, so that finger samples
    around any contact in the image need no bounds checks (outside the image is free).

    Attributes
    ----------
    padded : numpy.ndarray
        (H + 2*pad, W + 2*pad) uint8, nonzero where any part lies.
    pad : int
    """

    padded: NDArray[np.uint8]
    pad: int

    @staticmethod
    def of(obstacles: NDArray[np.uint8], gripper: Gripper) -> ObstacleMap:
        """Pad an HxW obstacle mask for ``gripper``."""
        pad = finger_reach_px(gripper)
        padded = cv2.copyMakeBorder(obstacles, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
        return ObstacleMap(cast(NDArray[np.uint8], padded), pad)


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
        Where any part lies (image coordinates), padded for ``gripper``.
    cx, cy : numpy.ndarray
        (N,) float64 contact points (inner-face centres), px, within the image.
    ox, oy : numpy.ndarray
        (N,) float64 unit axis direction pointing away from the jaw gap.
    gripper : Gripper

    Returns
    -------
    numpy.ndarray
        (N,) int64 counts of finger samples that fall on obstacle pixels.
    """
    u, v = finger_offsets(gripper)
    pad = obstacles.pad
    w = obstacles.padded.shape[1]
    # Sample = contact + u*outward + v*perp, with perp = (-oy, ox), in padded coordinates.
    sx = (cx + pad)[:, None] + u[None, :] * ox[:, None] - v[None, :] * oy[:, None]
    sy = (cy + pad)[:, None] + u[None, :] * oy[:, None] + v[None, :] * ox[:, None]
    flat = np.rint(sy).astype(np.int64) * w + np.rint(sx).astype(np.int64)
    hit = np.take(obstacles.padded, flat, mode="clip") != 0
    counts: NDArray[np.int64] = hit.sum(axis=1)
    return counts
