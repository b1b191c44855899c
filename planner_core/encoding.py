"""The paper's boundary image: background 0, interior 255, boundary = normal orientation 1..254.

Boundary pixels are the part's pixels with at least one of their 8 neighbours outside, so any
step of at most one pixel in x and y from the inside to the outside starts on a boundary pixel.
The orientation is that of the gradient of the Gaussian-blurred part mask (the surface normal),
taken mod pi and quantised to 254 codes: code ``k`` stands for ``(k - 1 + 0.5) * pi / 254``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

BACKGROUND = 0
INTERIOR = 255
N_CODES = 254
_CODE_TO_THETA = np.concatenate(
    [[np.nan], (np.arange(N_CODES) + 0.5) * (math.pi / N_CODES), [np.nan]]
).astype(np.float64)
_KERNEL = np.ones((3, 3), np.uint8)


def code_to_theta(codes: NDArray[np.uint8]) -> NDArray[np.float64]:
    """Axial normal angle in [0, pi) rad of boundary codes (NaN for 0 and 255).

    Parameters
    ----------
    codes : numpy.ndarray
        uint8 values of an encoded image, any shape.

    Returns
    -------
    numpy.ndarray
        float64 angles, same shape.
    """
    return _CODE_TO_THETA[codes]


def theta_to_code(theta: NDArray[np.float64]) -> NDArray[np.uint8]:
    """Quantise angles (rad, any value; taken mod pi) to boundary codes 1..254."""
    # mod pi lands in [0, pi), so truncation is the floor; the minimum guards the rounding
    # of values a hair below pi.
    k = (np.mod(theta, math.pi) * (N_CODES / math.pi)).astype(np.int64)
    return (np.minimum(k, N_CODES - 1) + 1).astype(np.uint8)


@dataclass(frozen=True)
class BoundaryImage:
    """An encoded boundary image together with its boundary pixels.

    Attributes
    ----------
    encoded : numpy.ndarray
        HxW uint8: 0 background, 255 interior, 1..254 boundary orientation codes.
    xs, ys : numpy.ndarray
        (N,) int64 columns and rows of the boundary pixels, in raster order.
    codes : numpy.ndarray
        (N,) uint8 their codes (``encoded[ys, xs]``).
    """

    encoded: NDArray[np.uint8]
    xs: NDArray[np.int64]
    ys: NDArray[np.int64]
    codes: NDArray[np.uint8]


def encode_part(mask: NDArray[np.uint8], *, normal_sigma_px: float = 2.0) -> BoundaryImage:
    """Encode a filled part mask as the paper's boundary image; see :func:`encode_boundary`."""
    inside = cv2.threshold(mask, 0, INTERIOR, cv2.THRESH_BINARY)[1]  # 255 on the part
    eroded = cv2.erode(inside, _KERNEL, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    out = cast("NDArray[np.uint8]", inside)
    # cv2.findNonZero is ~10x faster than np.nonzero here; it returns int32 (x, y) points in
    # raster order ((N, 1, 2) or (N, 2) depending on the OpenCV version), or None.
    found = cv2.findNonZero(cv2.subtract(inside, eroded))
    if found is None:
        empty = np.zeros(0, np.int64)
        return BoundaryImage(out, empty, empty, np.zeros(0, np.uint8))
    points = found.reshape(-1, 2).astype(np.int64)
    xs, ys = points[:, 0], points[:, 1]
    # Blur the 0/255 mask in 8 bits (fast; ample precision for the angle) with a 2-sigma
    # kernel and take the 3x3 Sobel gradient (zero outside the crop, exact in 16 bits); only
    # the boundary pixels' values are kept.
    k = 2 * math.ceil(2.0 * normal_sigma_px) + 1
    smooth = cv2.GaussianBlur(out, (k, k), normal_sigma_px, borderType=cv2.BORDER_CONSTANT)
    i = ys * out.shape[1] + xs
    gx = cv2.Sobel(smooth, cv2.CV_16S, 1, 0, ksize=3, borderType=cv2.BORDER_CONSTANT)
    gy = cv2.Sobel(smooth, cv2.CV_16S, 0, 1, ksize=3, borderType=cv2.BORDER_CONSTANT)
    theta = np.arctan2(gy.ravel()[i], gx.ravel()[i].astype(np.float64))
    codes = theta_to_code(theta)
    out.ravel()[i] = codes
    return BoundaryImage(out, xs, ys, codes)


def encode_boundary(mask: NDArray[np.uint8], *, normal_sigma_px: float = 2.0) -> NDArray[np.uint8]:
    """Encode a filled part mask as the paper's boundary image.

    Parameters
    ----------
    mask : numpy.ndarray
        HxW uint8, nonzero on the part. Pixels outside the array count as background, so leave
        a margin of a couple of pixels around the part for a faithful orientation there.
    normal_sigma_px : float
        Standard deviation (px) of the Gaussian applied to the mask before the gradient.

    Returns
    -------
    numpy.ndarray
        HxW uint8: 0 background, 255 interior, 1..254 boundary orientation codes
        (see :func:`code_to_theta`).
    """
    return encode_part(mask, normal_sigma_px=normal_sigma_px).encoded
