"""Midline sampling: the first-contact candidates of a quadtree level.

In every kept window, the boundary pixels on its horizontal and on its vertical midline (the
middle pixel row and column of the window) are candidate first contacts (paper section II).
A pixel already examined at a shallower level is not examined again.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner_core.encoding import BACKGROUND, INTERIOR
from planner_core.quadtree import IntArray, Root, Windows, distinct_cells

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Samples:
    """Candidate first contacts of one level (crop pixel coordinates).

    ``window`` is the index into the level's :class:`~planner_core.quadtree.Windows` of the
    window whose midline produced the pixel.
    """

    x: IntArray
    y: IntArray
    window: IntArray

    def __len__(self) -> int:
        return int(self.x.size)


def _line_pixels(
    start: IntArray, stop: IntArray, fixed: IntArray
) -> tuple[IntArray, IntArray, IntArray]:
    """All (run, fixed, window) triples for runs ``start..stop-1`` at coordinate ``fixed``."""
    length = stop - start
    if length.size == 0 or int(length.max()) <= 0:
        empty = np.zeros(0, np.int64)
        return empty, empty, empty
    offsets = np.arange(int(length.max()), dtype=np.int64)
    run = start[:, None] + offsets[None, :]
    valid = offsets[None, :] < length[:, None]
    window = np.broadcast_to(np.arange(start.size, dtype=np.int64)[:, None], run.shape)
    fixed2 = np.broadcast_to(fixed[:, None], run.shape)
    return run[valid], fixed2[valid], window[valid]


def midline_samples(
    encoded: NDArray[np.uint8], windows: Windows, seen: NDArray[np.bool_]
) -> Samples:
    """Boundary pixels on the midlines of ``windows`` not yet in ``seen``.

    The reference implementation of midline sampling, one level at a time: the planner takes
    every level's samples at once from :func:`level_plan`, and the tests check that the two
    agree (with :func:`~planner_core.quadtree.expand` for the windows).

    Parameters
    ----------
    encoded : numpy.ndarray
        HxW uint8 boundary image of the crop.
    windows : Windows
        Kept windows of the level.
    seen : numpy.ndarray
        HxW bool, updated in place: pixels returned here are marked.

    Returns
    -------
    Samples
        In window order, horizontal midline first, each line left-to-right / top-to-bottom.
    """
    ym = (windows.y0 + windows.y1 - 1) // 2
    xm = (windows.x0 + windows.x1 - 1) // 2
    hx, hy, hw = _line_pixels(windows.x0, windows.x1, ym)
    vy, vx, vw = _line_pixels(windows.y0, windows.y1, xm)
    xs = np.concatenate([hx, vx])
    ys = np.concatenate([hy, vy])
    ws = np.concatenate([hw, vw])
    order = np.argsort(ws, kind="stable")
    xs, ys, ws = xs[order], ys[order], ws[order]
    codes = encoded[ys, xs]
    keep = (codes != BACKGROUND) & (codes != INTERIOR) & ~seen[ys, xs]
    xs, ys, ws = xs[keep], ys[keep], ws[keep]
    # A pixel on both midlines of one window (the centre) must be examined once.
    flat = ys * encoded.shape[1] + xs
    _, first = np.unique(flat, return_index=True)
    first.sort()
    xs, ys, ws = xs[first], ys[first], ws[first]
    seen[ys, xs] = True
    return Samples(xs, ys, ws)


@dataclass(frozen=True)
class LevelPlan:
    """Every level's first contacts of one part at once, from its boundary pixels.

    The windows kept at level ``L`` are exactly the cells of the ``2^L x 2^L`` grid that hold a
    boundary pixel (pruning only drops empty windows, whose children are empty too), and a
    boundary pixel is a first contact at the first level where it lies on a midline of its
    cell. So one pass over the boundary pixels gives what :func:`~planner_core.quadtree.expand`
    and :func:`midline_samples` give level by level, in the same order (tested against them).

    Attributes
    ----------
    order : numpy.ndarray
        (M,) int64 indices into the boundary pixels: every level's first contacts, level by
        level, each level in :func:`midline_samples` order (windows row-major, horizontal
        midline left to right, then vertical midline top to bottom).
    starts : numpy.ndarray
        (max_level + 2,) int64: level ``L``'s contacts are ``order[starts[L]:starts[L + 1]]``.
    fine_x, fine_y : numpy.ndarray
        (N,) int64 the column and row of every boundary pixel's cell in the grid of level
        ``max_level`` (see :meth:`cells`).
    max_level : int
        The deepest level planned.
    """

    order: IntArray
    starts: IntArray
    fine_x: IntArray
    fine_y: IntArray
    max_level: int

    def cells(self, level: int) -> IntArray:
        """(N,) int64 the row-major cell index ``iy * 2^level + ix`` of every boundary pixel
        at ``level`` (1..max_level)."""
        shift = self.max_level - level
        cells: IntArray = (self.fine_y >> shift << level) + (self.fine_x >> shift)
        return cells

    def window_counts(self, first: int, last: int) -> list[int]:
        """Number of kept windows (cells holding boundary) of levels ``first..last``."""
        return [
            int(distinct_cells(self.cells(level), level).size) for level in range(first, last + 1)
        ]


@functools.lru_cache(maxsize=16)
def _grid_cells(max_level: int) -> tuple[FloatArray, FloatArray]:
    """All grid cells of levels 1..max_level along one axis, concatenated: each one's index
    within its level, and its level's cell count ``2^L``."""
    level = np.repeat(np.arange(1, max_level + 1), 1 << np.arange(1, max_level + 1))
    count = (1 << level).astype(np.float64)
    index = (np.arange(level.size) - ((1 << level) - 2)).astype(np.float64)
    for a in (index, count):
        a.setflags(write=False)
    return index, count


@functools.lru_cache(maxsize=16)
def _lowest_bit(max_level: int) -> IntArray:
    """Per bit set 0 .. 2^max_level - 1: the index of its lowest set bit (max_level for 0)."""
    bits = np.arange(1 << max_level)
    low = np.full(bits.size, max_level, np.int64)
    for level in reversed(range(max_level)):
        low[(bits >> level) & 1 == 1] = level
    low.setflags(write=False)
    return low


def _midline_bits(origin: float, side: float, size: int, max_level: int) -> IntArray:
    """(size,) int64: for every coordinate 0..size-1 along one axis, the levels whose grid
    cell it is the midline of, as bits (bit ``L - 1``).

    A cell's bounds are as quadtree._bounds has them, ``ceil(origin + i*step - 0.5)`` to the
    next, clipped to the crop; its midline is their middle pixel. Cells the crop clips away
    entirely have none. (The cells of one level are disjoint, so their midlines are distinct,
    and a sum of the levels' bits is their union.)
    """
    index, count = _grid_cells(max_level)
    step = side / count
    lo = np.minimum(np.maximum(np.ceil(origin + index * step - 0.5), 0), size)
    hi = np.minimum(np.maximum(np.ceil(origin + (index + 1) * step - 0.5), 0), size)
    real = lo < hi
    mid = ((lo + hi - 1) // 2)[real].astype(np.int64)
    return np.bincount(mid, weights=(count / 2)[real], minlength=size).astype(np.int64)


def level_plan(
    xs: IntArray, ys: IntArray, *, root: Root, shape: tuple[int, int], max_level: int
) -> LevelPlan:
    """The :class:`LevelPlan` of a part's boundary pixels.

    Parameters
    ----------
    xs, ys : numpy.ndarray
        (N,) int64 boundary pixels in raster order (as :class:`~planner_core.encoding.
        BoundaryImage` has them), crop coordinates.
    root : Root
        The quadtree's level-0 window (it contains every boundary pixel).
    shape : tuple of int
        (H, W) of the crop.
    max_level : int
        Deepest level planned.

    Returns
    -------
    LevelPlan
    """
    h, w = shape
    # Whether a pixel is on a midline of its cell depends on its column alone (vertical
    # midlines) or its row alone (horizontal ones): tabulated per column and per row.
    on_h = _midline_bits(root.y, root.side, h, max_level)[ys]
    on_v = _midline_bits(root.x, root.side, w, max_level)[xs]
    # A pixel is a first contact at the first level where it is on a midline.
    first = _lowest_bit(max_level)[on_h | on_v]
    pixel = (first < max_level).nonzero()[0]
    lv = first[pixel]
    # The cell holding each pixel at each level: x0(ix) <= x < x1(ix) with x0(ix) =
    # ceil(root.x + ix*step - 0.5), i.e. ix = floor((x + 0.5 - root.x) / step). Taken at the
    # deepest level and shifted: the quotients of the levels differ by powers of 2 exactly
    # (every term is a dyadic fraction), and floor(q / 2^k) = floor(q) >> k.
    finest = root.side / (1 << max_level)
    fx = np.floor((xs + (0.5 - root.x)) / finest).astype(np.int64)
    fy = np.floor((ys + (0.5 - root.y)) / finest).astype(np.int64)
    # lv is the level less 1 (bit lv of the midline bits).
    shift = max_level - 1 - lv
    cell = (fy[pixel] >> shift << (lv + 1)) + (fx[pixel] >> shift)
    # Sort key: level, cell (row-major), horizontal midline (centre pixel included) before
    # vertical, then x along a horizontal midline or y along a vertical one.
    vertical = (on_h[pixel] >> lv) & 1 == 0
    coord = np.where(vertical, ys[pixel], xs[pixel])
    key = ((lv << 21 | cell) << 1 | vertical) << 16 | coord
    order = pixel[np.argsort(key, kind="stable")]
    starts = np.zeros(max_level + 2, np.int64)
    np.cumsum(np.bincount(lv, minlength=max_level), out=starts[2:])
    return LevelPlan(order, starts, fx, fy, max_level)
