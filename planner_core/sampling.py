"""Midline sampling: the first-contact candidates of a quadtree level.

In every kept window, the boundary pixels on its horizontal and on its vertical midline (the
middle pixel row and column of the window) are candidate first contacts (paper section II).
A pixel already examined at a shallower level is not examined again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planner_core.encoding import BACKGROUND, INTERIOR
from planner_core.quadtree import IntArray, Windows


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

    @staticmethod
    def concat(parts: list[Samples]) -> Samples:
        """The samples of several levels, in order (window indices stay per level)."""
        return Samples(
            np.concatenate([p.x for p in parts]),
            np.concatenate([p.y for p in parts]),
            np.concatenate([p.window for p in parts]),
        )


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
