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
    cells : numpy.ndarray
        (N, max_level) int64: the row-major cell index ``iy * 2^L + ix`` of every boundary
        pixel at level ``L`` (column ``L - 1``).
    """

    order: IntArray
    starts: IntArray
    cells: IntArray

    def window_counts(self, first: int, last: int) -> list[int]:
        """Number of kept windows (cells holding boundary) of levels ``first..last``."""
        return [
            int(distinct_cells(self.cells[:, level - 1], level).size)
            for level in range(first, last + 1)
        ]


@functools.lru_cache(maxsize=16)
def _grid_cells(max_level: int) -> tuple[IntArray, FloatArray, IntArray]:
    """All grid cells of levels 1..max_level along one axis, concatenated (level ``L`` at
    offset ``2^L - 2``): each one's index within its level, its level's cell count ``2^L``,
    and the offset of each level."""
    level = np.repeat(np.arange(1, max_level + 1), 1 << np.arange(1, max_level + 1))
    count = (1 << level).astype(np.float64)
    index = np.arange(level.size) - ((1 << level) - 2)
    offsets = (1 << np.arange(1, max_level + 1)) - 2
    for a in (index, count, offsets):
        a.setflags(write=False)
    return index, count, offsets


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
    index, count, offsets = _grid_cells(max_level)
    n = 2 << np.arange(max_level)
    # Both axes at once: row 0 is x (columns), row 1 is y (rows).
    origin = np.array([[root.x], [root.y]])
    pixels = np.array([xs, ys])
    # Every grid cell's bounds, as quadtree._bounds has them, and its midline pixel.
    step = root.side / count
    lo = np.ceil(origin + index * step - 0.5)
    hi = np.ceil(origin + (index + 1) * step - 0.5)
    size = np.array([[w], [h]])
    mid = (np.minimum(np.maximum(lo, 0), size) + np.minimum(np.maximum(hi, 0), size) - 1) // 2
    # The cell holding each pixel at each level: x0(ix) <= x < x1(ix) with x0(ix) =
    # ceil(root.x + ix*step - 0.5), i.e. ix = floor((x + 0.5 - root.x) / step); exact, as
    # every term is a dyadic fraction and the quotient is correctly rounded. Rows: pixels,
    # columns: levels.
    cell = np.floor((pixels[:, :, None] + (0.5 - origin[:, :, None])) / (root.side / n))
    cell = cell.astype(np.int64)
    # Flat lookups (numpy's multi-array fancy indexing is several times slower).
    on = (
        np.take(mid.ravel(), cell + (offsets + np.array([[[0]], [[index.size]]])))
        == (pixels[:, :, None])
    )
    on_h = on[1]
    on_any = on[0] | on_h
    first = on_any.argmax(axis=1)
    npx = xs.size
    at = np.arange(npx) * max_level + first
    pixel = on_any.ravel()[at].nonzero()[0]
    lv = first[pixel]
    at = at[pixel]
    cells = cell[1] * n + cell[0]
    # Sort key: level, cell (row-major), horizontal midline (centre pixel included) before
    # vertical, then x along a horizontal midline or y along a vertical one.
    vertical = ~on_h.ravel()[at]
    coord = np.where(vertical, ys[pixel], xs[pixel])
    key = ((lv << 21 | cells.ravel()[at]) << 1 | vertical) << 16 | coord
    order = pixel[np.argsort(key, kind="stable")]
    starts = np.zeros(max_level + 2, np.int64)
    np.cumsum(np.bincount(lv, minlength=max_level), out=starts[2:])
    return LevelPlan(order, starts, cells)
