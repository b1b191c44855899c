"""The paper's boundary image: background 0, interior 255, boundary = normal orientation 1..254.

Boundary pixels are the part's pixels with at least one of their 8 neighbours outside, so any
step of at most one pixel in x and y from the inside to the outside starts on a boundary pixel.
The orientation is that of the gradient of the Gaussian-blurred part mask (the surface normal),
taken mod pi and quantised to 254 codes: code ``k`` stands for ``(k - 1 + 0.5) * pi / 254``.
"""

from __future__ import annotations

import math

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
    k = np.floor(np.mod(theta, math.pi) * (N_CODES / math.pi)).astype(np.int64)
    return (np.clip(k, 0, N_CODES - 1) + 1).astype(np.uint8)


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
    inside = (mask != 0).astype(np.uint8)
    eroded = cv2.erode(inside, _KERNEL, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    boundary = (inside != 0) & (eroded == 0)
    smooth = cv2.GaussianBlur(inside.astype(np.float32), (0, 0), normal_sigma_px)
    ys, xs = np.nonzero(boundary)
    out: NDArray[np.uint8] = inside * np.uint8(INTERIOR)
    if ys.size:
        gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)
        theta = np.arctan2(gy[ys, xs], gx[ys, xs]).astype(np.float64)
        out[ys, xs] = theta_to_code(theta)
    return out
