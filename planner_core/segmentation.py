"""Segmentation: grey image -> hole-filled part regions and an obstacle mask.

Polarity (bright or dark parts) is decided from the image border, where by assumption 5 of the
paper only background is seen. Holes are filled (only external grasps are planned) by taking
the outer contours only.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from planner_core.config import PlannerConfig
from planner_core.errors import PartClippedError

# Low-resolution grid on which the illumination surface is fitted: illumination is smooth, so
# ~48 px on the long side is plenty and keeps the fit to a fraction of a millisecond.
_FIT_SIDE_PX = 48
_FIT_ITERATIONS = 2
# Residuals are shifted by this before the uint8 Otsu so background noise below the surface is
# not all clipped onto one histogram bin.
_RESIDUAL_OFFSET = 32.0


# Background margin around each part's mask crop: the boundary encoding's blur and its
# 8-neighbour test, and the opposite search's exit, need a few pixels outside the part.
CROP_PAD_PX = 4


@dataclass(frozen=True)
class PartRegion:
    """One segmented part (holes filled), in full-image pixel coordinates.

    Attributes
    ----------
    index : int
        Stable index: parts are numbered in raster order of their bounding box's top-left corner.
    contour : numpy.ndarray
        (N, 1, 2) int32 outer contour (x, y) as from ``cv2.findContours``.
    bbox : tuple of int
        (x, y, w, h) of the pixels of the part.
    area_px : float
        Number of pixels of the filled part.
    centroid_xy : tuple of float
        Centre of area (x, y) of the part's outline polygon.
    mask : numpy.ndarray
        (h + 2*CROP_PAD_PX, w + 2*CROP_PAD_PX) uint8, 1 on this part alone (holes filled).
    origin_xy : tuple of int
        Image coordinates of ``mask``'s top-left pixel.
    """

    index: int
    contour: NDArray[np.int32]
    bbox: tuple[int, int, int, int]
    area_px: float
    centroid_xy: tuple[float, float]
    mask: NDArray[np.uint8]
    origin_xy: tuple[int, int]


@dataclass(frozen=True)
class Segmentation:
    """Output of :func:`segment`.

    Attributes
    ----------
    obstacles : numpy.ndarray
        HxW uint8, 1 where any part (clipped or not, holes filled) lies: what fingers must avoid.
    parts : tuple of PartRegion
        Parts of at least ``min_part_area_px``, in index order; clipped ones excluded when the
        config says ``on_clipped_part="skip"``.
    bright_parts : bool
        True when parts are brighter than the background.
    """

    obstacles: NDArray[np.uint8]
    parts: tuple[PartRegion, ...]
    bright_parts: bool


def _u8(a: object) -> NDArray[np.uint8]:
    """The uint8 array an OpenCV call returned, typed as such."""
    return cast(NDArray[np.uint8], a)


def _otsu(values: NDArray[np.uint8]) -> float:
    """Otsu threshold of a uint8 array (any shape)."""
    flat = np.ascontiguousarray(values.reshape(1, -1))
    t, _ = cv2.threshold(flat, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    return float(t)


def _median_u8(values: NDArray[np.uint8]) -> float:
    """Median of uint8 values through their histogram (np.median sorts: ~10x slower here)."""
    cdf = np.cumsum(np.bincount(values.ravel(), minlength=256))
    return float(np.searchsorted(cdf, (cdf[-1] + 1) // 2))


def _border(grey: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The one-pixel frame of the image, flattened."""
    return np.concatenate([grey[0], grey[-1], grey[1:-1, 0], grey[1:-1, -1]])


@functools.lru_cache(maxsize=16)
def _poly_terms(sh: int, sw: int, degree: int) -> NDArray[np.float64]:
    """(sh*sw, n_terms) monomials x**i * y**j, i + j <= degree, on [-0.5, 0.5) coordinates."""
    yy, xx = np.mgrid[0:sh, 0:sw]
    xs, ys = xx.ravel() / sw - 0.5, yy.ravel() / sh - 0.5
    terms = np.stack(
        [xs**i * ys**j for i in range(degree + 1) for j in range(degree + 1 - i)], axis=-1
    )
    terms.setflags(write=False)
    return terms


def _contrast(values: NDArray[np.float64], threshold: float) -> float:
    """Difference of the class means either side of ``threshold`` (0 if a class is empty)."""
    hi = values > threshold
    n_hi = int(hi.sum())
    if n_hi == 0 or n_hi == values.size:
        return 0.0
    return float(values[hi].mean() - values[~hi].mean())


def _threshold_surface(
    small: NDArray[np.float64], bright: bool, degree: int
) -> tuple[NDArray[np.float64], float]:
    """Per-pixel threshold over a low-res image: illumination surface plus an Otsu offset.

    The surface is a least-squares polynomial fitted to the pixels currently classed as
    background; re-classifying against it a few times converges even where the first global
    split put a dim corner of parts into the background. Also returns the contrast of the final
    split: the difference of the class medians (grey levels).
    """
    sh, sw = small.shape
    terms = _poly_terms(sh, sw, degree)
    values = small.ravel()
    sign = 1.0 if bright else -1.0
    t0 = _otsu(small.astype(np.uint8))
    background = (values < t0) if bright else (values > t0)
    surface = np.full(values.size, t0)
    threshold = _RESIDUAL_OFFSET
    for _ in range(_FIT_ITERATIONS):
        if background.sum() > terms.shape[1]:
            # Normal equations: 6x6 for degree 2, well conditioned on [-0.5, 0.5] coordinates,
            # and far cheaper than an SVD least squares on this hot path.
            a = terms[background]
            surface = terms @ np.linalg.solve(a.T @ a, a.T @ values[background])
        residual = np.clip(sign * (values - surface) + _RESIDUAL_OFFSET, 0, 255)
        threshold = _otsu(residual.astype(np.uint8))
        background = residual < threshold
    # Otsu separates the classes; the edge itself sits where the intensity is halfway between
    # the part and background levels (a symmetric blur keeps the edge there), so threshold at
    # the midpoint of the class medians. Otsu's own value drifts towards the larger class and
    # would grow or shrink parts by up to a pixel.
    contrast = 0.0
    if background.any() and not background.all():
        levels = residual.astype(np.uint8)
        lo, hi = _median_u8(levels[background]), _median_u8(levels[~background])
        threshold, contrast = 0.5 * (lo + hi), hi - lo
    out: NDArray[np.float64] = (surface + sign * (threshold - _RESIDUAL_OFFSET)).reshape(sh, sw)
    return out, contrast


def _foreground(
    grey: NDArray[np.uint8], config: PlannerConfig
) -> tuple[NDArray[np.uint8] | None, bool]:
    """Foreground mask (nonzero on parts, holes not yet filled; None: too little contrast for
    any part) and the polarity."""
    if config.smoothing_sigma_px > 0:
        k = 2 * math.ceil(2.0 * config.smoothing_sigma_px) + 1
        grey = _u8(cv2.GaussianBlur(grey, (k, k), config.smoothing_sigma_px))
    h, w = grey.shape
    # An integer factor over a crop that is a multiple of it: OpenCV's INTER_AREA is 4x faster
    # on exact integer ratios, and the few dropped edge pixels do not matter to the fit.
    f = min(math.ceil(max(h, w) / _FIT_SIDE_PX), min(h, w) // 2)
    small = _u8(
        cv2.resize(grey[: h // f * f, : w // f * f], (w // f, h // f), interpolation=cv2.INTER_AREA)
    )
    t = _otsu(small)
    bright = _median_u8(_border(grey)) < t
    cmp = cv2.CMP_GT if bright else cv2.CMP_LT
    if (
        config.segmentation != "background"
        and _contrast(small.ravel().astype(np.float64), t) < config.min_contrast
    ):
        return None, bright
    if config.segmentation == "otsu":
        return _u8(cv2.compare(grey, np.full_like(grey, round(t)), cmp)), bright
    if config.segmentation == "local":
        # Offset: a fifth of the global contrast, so flat regions (inside parts or background)
        # do not fire on noise.
        offset = max(2.0, 0.2 * _contrast(small.ravel().astype(np.float64), t))
        mode = cv2.THRESH_BINARY if bright else cv2.THRESH_BINARY_INV
        fg = cv2.adaptiveThreshold(
            grey,
            255,
            cv2.ADAPTIVE_THRESH_MEAN_C,
            mode,
            config.local_block_px,
            -offset if bright else offset,
        )
        return _u8(fg), bright
    surface, contrast = _threshold_surface(
        small.astype(np.float64), bright, config.background_degree
    )
    if contrast < config.min_contrast:
        return None, bright
    sh, sw = small.shape
    threshold = cv2.resize(
        np.clip(np.rint(surface), 0, 255).astype(np.uint8),
        (sw * f, sh * f),
        interpolation=cv2.INTER_LINEAR,
    )
    threshold = cv2.copyMakeBorder(threshold, 0, h - sh * f, 0, w - sw * f, cv2.BORDER_REPLICATE)
    return _u8(cv2.compare(grey, threshold, cmp)), bright


def segment(grey: NDArray[np.uint8], config: PlannerConfig) -> Segmentation:
    """Find the parts in a grey image.

    Parameters
    ----------
    grey : numpy.ndarray
        HxW uint8 image (see :func:`planner_core.image.as_grey`).
    config : PlannerConfig
        Uses ``segmentation``, ``smoothing_sigma_px``, ``local_block_px``,
        ``background_degree``, ``min_part_area_px`` and ``on_clipped_part``.

    Returns
    -------
    Segmentation

    Raises
    ------
    PartClippedError
        A part touches the image border and ``config.on_clipped_part == "error"``.
    """
    h, w = grey.shape
    fg, bright = _foreground(grey, config)
    if fg is None:
        return Segmentation(np.zeros((h, w), np.uint8), (), bright)
    contours, _ = cv2.findContours(fg, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    obstacles = np.zeros((h, w), np.uint8)
    regions: list[tuple[tuple[int, int], NDArray[np.int32], tuple[int, int, int, int], bool]] = []
    kept = []
    for contour in contours:
        x, y, bw, bh = (int(v) for v in cv2.boundingRect(contour))
        # Cheap upper bound first: most noise specks are tiny boxes.
        if bw * bh < config.min_part_area_px:
            continue
        kept.append(contour)
        clipped = x == 0 or y == 0 or x + bw == w or y + bh == h
        regions.append(((y, x), cast(NDArray[np.int32], contour), (x, y, bw, bh), bool(clipped)))
    cv2.drawContours(obstacles, kept, -1, 1, thickness=cv2.FILLED)
    regions.sort(key=lambda r: r[0])
    parts: list[PartRegion] = []
    pad = CROP_PAD_PX
    for _, contour, bbox, clipped in regions:
        x, y, bw, bh = bbox
        crop = np.zeros((bh + 2 * pad, bw + 2 * pad), np.uint8)
        cv2.drawContours(crop, [contour], -1, 1, thickness=cv2.FILLED, offset=(pad - x, pad - y))
        area = float(cv2.countNonZero(crop))
        if area < config.min_part_area_px:
            continue
        if clipped and config.on_clipped_part == "error":
            raise PartClippedError(bbox, (h, w))
        if clipped:
            continue
        origin = (x - pad, y - pad)
        # Centre of area of the outline polygon (through the boundary pixel centres): within a
        # small fraction of a pixel of the pixels' centroid, and ~10x cheaper.
        m = cv2.moments(contour)
        centroid = (
            (m["m10"] / m["m00"], m["m01"] / m["m00"])
            if m["m00"] > 0
            else (x + (bw - 1) / 2.0, y + (bh - 1) / 2.0)
        )
        parts.append(PartRegion(len(parts), contour, bbox, area, centroid, crop, origin))
    return Segmentation(obstacles=obstacles, parts=tuple(parts), bright_parts=bright)
