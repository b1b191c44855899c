"""Quadtree expansion over a part's boundary windows, with histogram pruning.

The root window is the part's bounding box made square (so windows are square at every level).
Level ``L`` divides it into a ``2**L x 2**L`` grid; a window is kept when it contains boundary
pixels (a "mixed" histogram), and only kept windows are split further. Counting uses a summed-area
table of the boundary indicator, so every window test is four lookups.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Root:
    """The square root window in crop pixel coordinates: pixel centres in [x, x+side)."""

    x: float
    y: float
    side: float

    @staticmethod
    def around(bbox_in_crop: tuple[int, int, int, int]) -> Root:
        """Square of side max(w, h) centred on a bbox (x, y, w, h) given in crop coordinates."""
        x, y, w, h = bbox_in_crop
        side = float(max(w, h))
        return Root(x + (w - side) / 2.0, y + (h - side) / 2.0, side)


@dataclass(frozen=True)
class Windows:
    """The kept windows of one level: grid indices and pixel bounds (crop coordinates).

    ``x0:x1`` and ``y0:y1`` are half-open pixel ranges, clipped to the crop.
    """

    level: int
    ix: IntArray
    iy: IntArray
    x0: IntArray
    y0: IntArray
    x1: IntArray
    y1: IntArray
    size_px: float

    def __len__(self) -> int:
        return int(self.ix.size)

    @staticmethod
    def of_cells(level: int, cells: IntArray, *, root: Root, shape: tuple[int, int]) -> Windows:
        """The windows of ``level`` whose row-major cell indices ``iy * 2^level + ix`` are
        ``cells`` (made unique and sorted, i.e. row-major like :func:`expand`)."""
        cells = distinct_cells(cells, level)
        n = 1 << level
        ix, iy = cells % n, cells // n
        x0, y0, x1, y1 = _bounds(ix, iy, level, root, shape)
        return Windows(level, ix, iy, x0, y0, x1, y1, root.side / n)


# Levels whose grid has at most this many cells find their distinct cells with a flag per cell.
_MARK_CELLS = 1 << 16


def distinct_cells(cells: IntArray, level: int) -> IntArray:
    """The distinct row-major cell indices of ``level`` among ``cells``, sorted."""
    if 4**level <= _MARK_CELLS:
        # A flag per grid cell: cheaper than sorting.
        marks = np.zeros(4**level, bool)
        marks[cells] = True
        return marks.nonzero()[0].astype(np.int64)
    return np.unique(cells)


def summed_area(values: NDArray[np.float32]) -> NDArray[np.float32]:
    """(H+1)x(W+1) float32 summed-area table of an HxW float32 array.

    float32 is exact for counts below 2**24 and ample for the sums of unit vectors taken
    here (only boundary pixels are nonzero), at a third of the cost of float64.
    """
    return cast("NDArray[np.float32]", cv2.integral(values, sdepth=cv2.CV_32F))


def box_sum(
    table: NDArray[np.float32], x0: IntArray, y0: IntArray, x1: IntArray, y1: IntArray
) -> NDArray[np.float32]:
    """Sums over boxes [y0:y1, x0:x1] from a summed-area table (indices already clipped)."""
    return table[y1, x1] - table[y0, x1] - table[y1, x0] + table[y0, x0]


def _bounds(
    ix: IntArray, iy: IntArray, level: int, root: Root, shape: tuple[int, int]
) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """Half-open pixel bounds of grid cells, clipped to the crop."""
    step = root.side / (1 << level)
    h, w = shape
    x0 = np.clip(np.ceil(root.x + ix * step - 0.5), 0, w).astype(np.int64)
    x1 = np.clip(np.ceil(root.x + (ix + 1) * step - 0.5), 0, w).astype(np.int64)
    y0 = np.clip(np.ceil(root.y + iy * step - 0.5), 0, h).astype(np.int64)
    y1 = np.clip(np.ceil(root.y + (iy + 1) * step - 0.5), 0, h).astype(np.int64)
    return x0, y0, x1, y1


def expand(
    parent: Windows | None, *, root: Root, count_table: NDArray[np.float32], shape: tuple[int, int]
) -> Windows:
    """Split every kept window of ``parent`` (or the root, if None) into four; keep mixed ones.

    The reference implementation of the expansion, level by level as the paper describes it:
    the planner finds every level's kept windows at once from the boundary pixels
    (:func:`~planner_core.sampling.level_plan`), and the tests check that the two agree.

    Parameters
    ----------
    parent : Windows or None
        The previous level's kept windows; None expands the root into level 1.
    root : Root
        The level-0 window.
    count_table : numpy.ndarray
        Summed-area table of the boundary indicator (1 on codes 1..254), (H+1)x(W+1).
    shape : tuple of int
        (H, W) of the crop.

    Returns
    -------
    Windows
        The kept windows of the next level, in row-major order of their grid index (so the
        sampling order, and hence tie-breaking between equal costs, is deterministic).
    """
    if parent is None:
        level, pix, piy = 1, np.zeros(1, np.int64), np.zeros(1, np.int64)
    else:
        level, pix, piy = parent.level + 1, parent.ix, parent.iy
    ix = (2 * pix[:, None] + np.array([0, 1, 0, 1])).ravel()
    iy = (2 * piy[:, None] + np.array([0, 0, 1, 1])).ravel()
    order = np.lexsort((ix, iy))
    ix, iy = ix[order], iy[order]
    x0, y0, x1, y1 = _bounds(ix, iy, level, root, shape)
    keep = box_sum(count_table, x0, y0, x1, y1) > 0
    return Windows(
        level,
        ix[keep],
        iy[keep],
        x0[keep],
        y0[keep],
        x1[keep],
        y1[keep],
        root.side / (1 << level),
    )
