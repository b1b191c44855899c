"""Quadtree expansion with pruning, and midline sampling."""

from __future__ import annotations

import itertools

import cv2
import numpy as np

from planner_core.encoding import encode_boundary
from planner_core.quadtree import Root, Windows, box_sum, expand, summed_area
from planner_core.sampling import midline_samples


def boundary_indicator(enc: np.ndarray) -> np.ndarray:
    return ((enc != 0) & (enc != 255)).astype(np.float32)


def _disc(size: int = 128, radius: int = 50) -> np.ndarray:
    mask = np.zeros((size, size), np.uint8)
    cv2.circle(mask, (size // 2, size // 2), radius, 1, -1)
    return encode_boundary(mask)


def _levels(enc: np.ndarray, n: int) -> list[Windows]:
    ys, xs = np.nonzero(enc)
    root = Root.around((int(xs.min()), int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1))
    table = summed_area(boundary_indicator(enc))
    out: list[Windows] = []
    w: Windows | None = None
    for _ in range(n):
        w = expand(w, root=root, count_table=table, shape=enc.shape)
        out.append(w)
    return out


def test_box_sum_matches_direct_sum() -> None:
    rng = np.random.default_rng(0)
    a = rng.random((30, 40)).astype(np.float32)
    t = summed_area(a)
    x0, y0 = rng.integers(0, 20, 50), rng.integers(0, 15, 50)
    x1, y1 = x0 + rng.integers(0, 20, 50), y0 + rng.integers(0, 15, 50)
    got = box_sum(t, x0, y0, x1, y1)
    want = [a[b:d, a_:c].sum() for a_, b, c, d in zip(x0, y0, x1, y1, strict=True)]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_kept_windows_are_exactly_the_mixed_cells_of_the_grid() -> None:
    enc = _disc()
    boundary = boundary_indicator(enc) > 0
    for w in _levels(enc, 5):
        # Brute force: every cell of the full 2^L grid, kept iff it holds a boundary pixel.
        n = 1 << w.level
        assert w.size_px * n == max(np.ptp(np.nonzero(enc)[0]), np.ptp(np.nonzero(enc)[1])) + 1
        kept = set(zip(w.ix.tolist(), w.iy.tolist(), strict=True))
        for i in range(len(w)):
            assert boundary[w.y0[i] : w.y1[i], w.x0[i] : w.x1[i]].any()
        # Windows tile the root: their pixel ranges never overlap.
        cover = np.zeros(enc.shape, np.int32)
        for i in range(len(w)):
            cover[w.y0[i] : w.y1[i], w.x0[i] : w.x1[i]] += 1
        assert cover.max() == 1
        # Every boundary pixel lies in a kept window (pruning loses nothing).
        assert (cover[boundary] == 1).all()
        assert len(kept) == len(w) <= 4**w.level


def test_pruning_grows_like_the_perimeter_not_the_area() -> None:
    counts = [len(w) for w in _levels(_disc(256, 110), 6)]
    assert counts[0] == 4
    # A closed curve crosses O(2^L) cells of a 2^L x 2^L grid, far below 4^L.
    assert counts[5] < 4**6 / 8
    assert all(b <= 4 * a for a, b in itertools.pairwise(counts))


def test_midline_samples_are_boundary_pixels_on_midlines_once() -> None:
    enc = _disc()
    seen = np.zeros(enc.shape, bool)
    all_pts: list[tuple[int, int]] = []
    for w in _levels(enc, 4):
        s = midline_samples(enc, w, seen)
        codes = enc[s.y, s.x]
        assert ((codes > 0) & (codes < 255)).all()
        ym = (w.y0[s.window] + w.y1[s.window] - 1) // 2
        xm = (w.x0[s.window] + w.x1[s.window] - 1) // 2
        assert ((s.y == ym) | (s.x == xm)).all()
        inside = (s.x >= w.x0[s.window]) & (s.x < w.x1[s.window])
        inside &= (s.y >= w.y0[s.window]) & (s.y < w.y1[s.window])
        assert inside.all()
        all_pts += list(zip(s.x.tolist(), s.y.tolist(), strict=True))
    assert len(all_pts) == len(set(all_pts)) > 0


def test_sampling_is_deterministic() -> None:
    enc = _disc()
    a = [midline_samples(enc, w, np.zeros(enc.shape, bool)) for w in _levels(enc, 3)]
    b = [midline_samples(enc, w, np.zeros(enc.shape, bool)) for w in _levels(enc, 3)]
    for s, t in zip(a, b, strict=True):
        assert np.array_equal(s.x, t.x)
        assert np.array_equal(s.y, t.y)
