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
# at most 48 px on the long side is plenty and keeps the fit to a fraction of a millisecond.
_FIT_SIDE_PX = 48
_FIT_ITERATIONS = 2
# Residuals are shifted by this before the uint8 Otsu so background noise below the surface is
# not all clipped onto one histogram bin.
_RESIDUAL_OFFSET = 32.0
# A fitted surface that varies by at most this many grey levels over the image is taken as
# flat: one threshold for every pixel (its rounded mean), no full-size threshold image.
_FLAT_LEVELS = 1
_CELL_KERNEL = np.ones((3, 3), np.uint8)

U8Array = NDArray[np.uint8]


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
        Also every component whose bounding box covers ``min_part_area_px`` though its pixels
        do not (a thin rod or cable across the box): too small to plan on, not too small to
        hit; only components in a smaller box are left out as noise.
    parts : tuple of PartRegion
        Parts of at least ``min_part_area_px``, in index order; clipped ones excluded when the
        config says ``on_clipped_part="skip"``.
    bright_parts : bool
        True when parts are brighter than the background.
    """

    obstacles: NDArray[np.uint8]
    parts: tuple[PartRegion, ...]
    bright_parts: bool


def _u8(a: object) -> U8Array:
    """The uint8 array an OpenCV call returned, typed as such."""
    return cast(U8Array, a)


def _otsu(values: U8Array) -> float:
    """Otsu threshold of a uint8 array (any shape)."""
    flat = np.ascontiguousarray(values.reshape(1, -1))
    t, _ = cv2.threshold(flat, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    return float(t)


def _median_u8(values: U8Array) -> float:
    """Median of uint8 values through their histogram (np.median sorts: ~10x slower here)."""
    cdf = np.cumsum(np.bincount(values.ravel(), minlength=256))
    return float(np.searchsorted(cdf, (cdf[-1] + 1) // 2))


def _border(grey: U8Array) -> U8Array:
    """The one-pixel frame of the image, flattened."""
    return np.concatenate([grey[0], grey[-1], grey[1:-1, 0], grey[1:-1, -1]])


def _downscale(grey: U8Array) -> tuple[U8Array, int]:
    """Block means of ``grey`` over ``f x f`` blocks (``f`` a power of 2), at most
    ``_FIT_SIDE_PX`` on the long side (or as far as the short side allows), and ``f``.

    Halved repeatedly with INTER_AREA on an even crop: OpenCV's exact 2x area path is ~5x
    faster than one large integer ratio; the few dropped edge pixels do not matter to the fit.
    """
    small, f = grey, 1
    while max(small.shape) > _FIT_SIDE_PX and min(small.shape) >= 4:
        h, w = small.shape[0] // 2, small.shape[1] // 2
        small = _u8(cv2.resize(small[: 2 * h, : 2 * w], (w, h), interpolation=cv2.INTER_AREA))
        f *= 2
    return small, f


@functools.lru_cache(maxsize=16)
def _poly_terms(sh: int, sw: int, degree: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(sh*sw, n_terms) monomials x**i * y**j, i + j <= degree, on [-0.5, 0.5) coordinates,
    and (sh*sw, n_terms**2) their pairwise products per cell (a weighted sum of those rows is
    the left side of the weighted normal equations)."""
    yy, xx = np.mgrid[0:sh, 0:sw]
    xs, ys = xx.ravel() / sw - 0.5, yy.ravel() / sh - 0.5
    terms = np.stack(
        [xs**i * ys**j for i in range(degree + 1) for j in range(degree + 1 - i)], axis=-1
    )
    products = (terms[:, :, None] * terms[:, None, :]).reshape(terms.shape[0], -1)
    for a in (terms, products):
        a.setflags(write=False)
    return terms, products


def _contrast(values: NDArray[np.float64], threshold: float) -> float:
    """Difference of the class means either side of ``threshold`` (0 if a class is empty)."""
    hi = values > threshold
    n_hi = int(hi.sum())
    if n_hi == 0 or n_hi == values.size:
        return 0.0
    return float(values[hi].mean() - values[~hi].mean())


def _threshold_surface(
    small: U8Array, bright: bool, degree: int, t0: float | None = None
) -> tuple[NDArray[np.float64], float]:
    """Per-pixel threshold over a low-res image: illumination surface plus an Otsu offset.

    The surface is a least-squares polynomial fitted to the pixels currently classed as
    background; re-classifying against it a few times converges even where the first global
    split put a dim corner of parts into the background. Also returns the contrast of the final
    split: the difference of the class medians (grey levels). ``t0`` is the Otsu threshold of
    ``small`` when the caller has it.
    """
    sh, sw = small.shape
    terms, products = _poly_terms(sh, sw, degree)
    m = terms.shape[1]
    values = small.ravel().astype(np.float64)
    sign = 1.0 if bright else -1.0
    # Otsu's classes are "<= t" and "> t"; the parts are the upper class (lower if dark).
    t0 = _otsu(small) if t0 is None else t0
    background = (values <= t0) if bright else (values > t0)
    # The residual is sign*(values - surface) + offset: with the sign folded into the surface,
    # one subtraction from the shifted values.
    shifted = sign * values + _RESIDUAL_OFFSET
    signed = np.full(values.size, sign * t0)
    levels = np.zeros(values.size, np.uint8)
    threshold = _RESIDUAL_OFFSET
    for _ in range(_FIT_ITERATIONS):
        # Fit to the background cells that do not touch a part cell: a cell a part's edge
        # crosses reads brighter (darker) than the background and would pull the surface, and
        # with it the threshold, towards the part all round its outline.
        part = (~background).reshape(sh, sw).view(np.uint8)
        fit = cv2.dilate(part, _CELL_KERNEL).ravel() == 0
        if np.count_nonzero(fit) <= m:
            fit = background
        if np.count_nonzero(fit) > m:
            # Normal equations (6x6 for degree 2, well conditioned on [-0.5, 0.5]
            # coordinates, and far cheaper than an SVD least squares on this hot path), the
            # left side from the cells' tabulated products of terms.
            weight = fit.astype(np.float64)
            lhs = (weight @ products).reshape(m, m)
            rhs = (terms.T @ (weight * values))[:, None]
            ok, coef = cv2.solve(lhs, rhs, flags=cv2.DECOMP_CHOLESKY)
            if not ok:
                coef = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
            signed = terms @ (sign * coef.ravel())
        # Residuals above the surface (below it for dark parts), offset and clipped to uint8.
        residual = np.minimum(np.maximum(shifted - signed, 0.0), 255.0)
        levels = residual.astype(np.uint8)
        threshold = _otsu(levels)
        classes = levels <= threshold
        # Unchanged classes would give the same fit again: converged.
        converged = bool((classes == background).all())
        background = classes
        if converged:
            break
    # Otsu separates the classes; the edge itself sits where the intensity is halfway between
    # the part and background levels (a symmetric blur keeps the edge there), so threshold at
    # the midpoint of the class medians. Otsu's own value drifts towards the larger class and
    # would grow or shrink parts by up to a pixel.
    contrast = 0.0
    # Both classes' histograms in one count: background levels 0..255, part 256..511.
    hist = np.bincount(levels + np.where(background, 0, 256), minlength=512).reshape(2, 256)
    n_bg = int(hist[0].sum())
    if 0 < n_bg < values.size:
        cdf = np.cumsum(hist, axis=1)
        lo = float(np.searchsorted(cdf[0], (cdf[0, -1] + 1) // 2))
        hi = float(np.searchsorted(cdf[1], (cdf[1, -1] + 1) // 2))
        threshold, contrast = 0.5 * (lo + hi), hi - lo
    out: NDArray[np.float64] = (sign * (signed + threshold - _RESIDUAL_OFFSET)).reshape(sh, sw)
    return out, contrast


def _beyond(grey: U8Array, t: int, bright: bool) -> U8Array:
    """255 where ``grey > t`` (bright parts) or ``grey < t`` (dark parts), else 0."""
    if bright:
        return _u8(cv2.threshold(grey, t, 255, cv2.THRESH_BINARY)[1])
    return _u8(cv2.threshold(grey, t - 1, 255, cv2.THRESH_BINARY_INV)[1])


def _blur(grey: U8Array, config: PlannerConfig) -> U8Array:
    """The noise-suppressing Gaussian blur of ``config`` (none at sigma 0)."""
    if config.smoothing_sigma_px <= 0:
        return grey
    k = 2 * math.ceil(2.0 * config.smoothing_sigma_px) + 1
    return _u8(cv2.GaussianBlur(grey, (k, k), config.smoothing_sigma_px))


def _blur_radius(config: PlannerConfig) -> int:
    """Half the side of the blur kernel (0 without blur)."""
    if config.smoothing_sigma_px <= 0:
        return 0
    return math.ceil(2.0 * config.smoothing_sigma_px)


def _background_foreground(
    grey: U8Array, small: U8Array, f: int, t: float, bright: bool, config: PlannerConfig
) -> tuple[U8Array, tuple[int, int]] | None:
    """The ``"background"`` foreground: the blurred image against the illumination surface.

    Only the rectangle that can hold foreground is blurred and thresholded: a blurred pixel is
    a weighted mean of the pixels within the kernel radius, so it can pass the threshold only
    if one of those raw pixels does. The raw pixels that pass (against the threshold lowered by
    the most it changes within a kernel radius) bound that rectangle, and inside it the result
    is exactly that of blurring and thresholding the whole image.
    """
    h, w = grey.shape
    surface, contrast = _threshold_surface(small, bright, config.background_degree, t)
    if contrast < config.min_contrast:
        return None
    levels = np.minimum(np.maximum(np.rint(surface), 0), 255).astype(np.uint8)
    r = _blur_radius(config)
    cmp = cv2.CMP_GT if bright else cv2.CMP_LT
    threshold: U8Array | None = None
    level = 0
    if int(levels.max()) - int(levels.min()) <= _FLAT_LEVELS:
        # Even light: one threshold (raw > t, or raw < t for dark parts).
        level = min(max(round(float(surface.mean())), 0), 255)
        raw = _beyond(grey, level, bright)
    else:
        sh, sw = levels.shape
        up = cv2.resize(levels, (sw * f, sh * f), interpolation=cv2.INTER_LINEAR)
        threshold = _u8(cv2.copyMakeBorder(up, 0, h - sh * f, 0, w - sw * f, cv2.BORDER_REPLICATE))
        # Within a kernel radius the bilinear surface moves by at most its steepest step
        # between grid cells times 2r/f (x and y), plus one level of rounding.
        steep = max(
            int(np.abs(np.diff(levels.astype(np.int16), axis=0)).max(initial=0)),
            int(np.abs(np.diff(levels.astype(np.int16), axis=1)).max(initial=0)),
        )
        slack = math.ceil(2 * r * steep / f) + 1
        shift = np.full_like(threshold, min(slack, 255))
        loose = cv2.subtract(threshold, shift) if bright else cv2.add(threshold, shift)
        raw = _u8(cv2.compare(grey, loose, cmp))
    x, y, bw, bh = cv2.boundingRect(raw)
    if bw == 0 or bh == 0:
        return np.zeros((1, 1), np.uint8), (0, 0)
    # The rectangle that can hold foreground, and the window its blur needs.
    x0, y0 = max(x - r, 0), max(y - r, 0)
    x1, y1 = min(x + bw + r, w), min(y + bh + r, h)
    wx0, wy0 = max(x0 - r, 0), max(y0 - r, 0)
    wx1, wy1 = min(x1 + r, w), min(y1 + r, h)
    if r:
        blurred = _blur(grey[wy0:wy1, wx0:wx1], config)[y0 - wy0 : y1 - wy0, x0 - wx0 : x1 - wx0]
    else:
        blurred = grey[y0:y1, x0:x1]
    blurred = np.ascontiguousarray(blurred)
    if threshold is None:
        fg = _beyond(blurred, level, bright)
    else:
        fg = _u8(cv2.compare(blurred, np.ascontiguousarray(threshold[y0:y1, x0:x1]), cmp))
    return fg, (x0, y0)


def _foreground(
    grey: U8Array, config: PlannerConfig
) -> tuple[U8Array | None, tuple[int, int], bool]:
    """Foreground mask (nonzero on parts, holes not yet filled; None: too little contrast for
    any part) of the rectangle at the returned origin (the rest of the image is background),
    and the polarity."""
    small, f = _downscale(grey)
    t = _otsu(small)
    # Otsu's classes are "<= t" and "> t": the parts are bright when the border (background)
    # is in the lower one.
    bright = _median_u8(_border(grey)) <= t
    if config.segmentation == "background":
        found = _background_foreground(grey, small, f, t, bright, config)
        if found is None:
            return None, (0, 0), bright
        return found[0], found[1], bright
    if _contrast(small.ravel().astype(np.float64), t) < config.min_contrast:
        return None, (0, 0), bright
    blurred = _blur(grey, config)
    if config.segmentation == "otsu":
        return _beyond(blurred, round(t), bright), (0, 0), bright
    # "local". Offset: a fifth of the global contrast, so flat regions (inside parts or
    # background) do not fire on noise.
    offset = max(2.0, 0.2 * _contrast(small.ravel().astype(np.float64), t))
    mode = cv2.THRESH_BINARY if bright else cv2.THRESH_BINARY_INV
    fg = cv2.adaptiveThreshold(
        blurred,
        255,
        cv2.ADAPTIVE_THRESH_MEAN_C,
        mode,
        config.local_block_px,
        -offset if bright else offset,
    )
    return _u8(fg), (0, 0), bright


def segment(grey: NDArray[np.uint8], config: PlannerConfig) -> Segmentation:
    """Find the parts in a grey image.

    Parameters
    ----------
    grey : numpy.ndarray
        HxW uint8 image (see :func:`planner_core.image.as_grey`).
    config : PlannerConfig
        Uses ``segmentation``, ``smoothing_sigma_px``, ``min_contrast``, ``local_block_px``,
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
    fg, fg_origin, bright = _foreground(grey, config)
    if fg is None:
        return Segmentation(np.zeros((h, w), np.uint8), (), bright)
    contours, _ = cv2.findContours(fg, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE, offset=fg_origin)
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
        regions.append(((y, x), cast("NDArray[np.int32]", contour), (x, y, bw, bh), bool(clipped)))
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
