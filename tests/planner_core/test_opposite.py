"""Opposite-contact search: the first interior-to-exterior transition along the ray."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from planner_core.encoding import encode_boundary
from planner_core.opposite import (
    CHAMFER5_MAX_RATIO,
    edge_crossing,
    first_exit,
    inside_distance,
    inward_sign,
)


def _march(mask: np.ndarray, x: float, y: float, dx: float, dy: float, step: float) -> float:
    """Reference: the first outside sample of a plain fixed-step march."""
    h, w = mask.shape
    t = step
    while t < 2 * (h + w):
        ix, iy = round(x + t * dx), round(y + t * dy)
        if not (0 <= ix < w and 0 <= iy < h) or mask[iy, ix] == 0:
            return t
        t += step
    return math.inf


def _u_mask() -> np.ndarray:
    mask = np.zeros((200, 220), np.uint8)
    mask[30:170, 30:190] = 1
    mask[30:130, 80:140] = 0  # the U's gap, open at the top
    return mask


def test_convex_exit_is_the_far_side() -> None:
    mask = np.zeros((100, 100), np.uint8)
    mask[20:80, 10:90] = 1
    dist = inside_distance(mask)
    t = first_exit(
        dist, np.array([10.0]), np.array([50.0]), np.array([1.0]), np.array([0.0]), max_t_px=200
    )
    # Inside pixels x = 10..89; the first outside pixel centre is x = 90, so t lands in (79.5, 80].
    assert 79.5 <= t[0] <= 80.5


def test_concave_exit_is_the_first_transition_not_the_far_boundary() -> None:
    mask = _u_mask()
    dist = inside_distance(mask)
    # From the outer face of the left arm, across the arm: the exit is the gap (x = 80),
    # never the right arm's outer face (x = 190) that a naive search could return.
    t = first_exit(
        dist, np.array([30.0]), np.array([60.0]), np.array([1.0]), np.array([0.0]), max_t_px=300
    )
    assert 49.5 <= t[0] <= 50.5
    # The segment between the contacts is inside the part (the paper's validity check).
    xs = np.arange(30, 30 + math.floor(t[0]))
    assert (mask[60, xs] == 1).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_safe_stepping_matches_a_fine_march(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mask = _u_mask()
    blob = (cv2.GaussianBlur(rng.random((200, 220)), (0, 0), 6) > 0.52).astype(np.uint8)
    mask = np.maximum(mask, blob)
    mask[:3], mask[-3:], mask[:, :3], mask[:, -3:] = 0, 0, 0, 0
    dist = inside_distance(mask)
    ys, xs = np.nonzero(mask)
    pick = rng.choice(ys.size, 400, replace=False)
    ang = rng.uniform(0, 2 * math.pi, 400)
    x, y = xs[pick].astype(float), ys[pick].astype(float)
    dx, dy = np.cos(ang), np.sin(ang)
    got = first_exit(dist, x, y, dx, dy, max_t_px=1000)
    ref = np.array([_march(mask, *a, step=0.5) for a in zip(x, y, dx, dy, strict=True)])
    err = np.abs(got - ref)
    # Same point to within the 0.5 px sampling, except rays that graze a corner pixel.
    assert np.mean(err <= 0.5 + 1e-9) > 0.98
    # The returned sample is outside, and its predecessor 0.5 px back is inside: a real
    # interior-to-exterior transition.
    for i in range(400):
        ix, iy = round(x[i] + got[i] * dx[i]), round(y[i] + got[i] * dy[i])
        assert mask[iy, ix] == 0
        t_in = got[i] - 0.5
        if t_in > 0:
            assert mask[round(y[i] + t_in * dy[i]), round(x[i] + t_in * dx[i])] == 1


def test_gives_up_beyond_max_t() -> None:
    mask = np.zeros((50, 300), np.uint8)
    mask[10:40, 5:295] = 1
    t = first_exit(
        inside_distance(mask),
        np.array([5.0]),
        np.array([25.0]),
        np.array([1.0]),
        np.array([0.0]),
        max_t_px=100,
    )
    assert np.isinf(t[0])


def test_inward_sign_points_into_the_part() -> None:
    mask = np.zeros((60, 60), np.uint8)
    mask[10:50, 10:50] = 1
    enc = encode_boundary(mask)
    x = np.array([10.0, 49.0, 30.0, 30.0])
    y = np.array([30.0, 30.0, 10.0, 49.0])
    nx = np.array([1.0, 1.0, 0.0, 0.0])
    ny = np.array([0.0, 0.0, 1.0, 1.0])
    assert inward_sign(enc, x, y, nx, ny).tolist() == [1, -1, 1, -1]
    # A one-pixel line has no inside on either side: unclear.
    line = np.zeros((20, 20), np.uint8)
    line[10, 3:17] = 1
    enc2 = encode_boundary(line)
    assert inward_sign(
        enc2, np.array([10.0]), np.array([10.0]), np.array([0.0]), np.array([1.0])
    ).tolist() == [0]


def test_distance_map_is_a_lower_bound_of_the_euclidean_distance() -> None:
    # The chamfer ratio constant holds for every displacement up to 150 px.
    z = np.ones((301, 301), np.uint8)
    z[150, 150] = 0
    chamfer = cv2.distanceTransform(z, cv2.DIST_L2, 5)
    yy, xx = np.mgrid[0:301, 0:301]
    euclid = np.hypot(xx - 150, yy - 150)
    assert (chamfer <= CHAMFER5_MAX_RATIO * euclid + 1e-4).all()
    # And every safe jump of a real mask keeps all pixels it can meet on the part: a jump of
    # s from pixel P meets pixels within s + sqrt(2) of P.
    rng = np.random.default_rng(5)
    mask = (cv2.GaussianBlur(rng.random((160, 181)), (0, 0), 5) > 0.5).astype(np.uint8)
    mask[:2], mask[-2:], mask[:, :2], mask[:, -2:] = 0, 0, 0, 0
    exact = cv2.distanceTransform(mask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    step = inside_distance(mask).step
    assert (step[mask == 0] == -1).all()
    assert (step[mask == 1] >= 0).all()
    jumps = step > 0
    assert (step[jumps] + math.sqrt(2.0) < exact[jumps]).all()
    assert step.max() > 10  # and it is not trivially zero


def test_edge_crossing_finds_the_pixel_edge() -> None:
    mask = np.zeros((60, 60), np.uint8)
    mask[10:50, 10:50] = 1  # pixel squares cover x in [9.5, 49.5]
    dmap = inside_distance(mask)
    ang = np.radians([0.0, 20.0, 45.0])
    x = np.full(3, 30.0)
    y = np.full(3, 30.0)
    dx, dy = np.cos(ang), np.sin(ang)
    t_out = first_exit(dmap, x, y, dx, dy, max_t_px=100)
    t = edge_crossing(dmap, x, y, dx, dy, t_out - 0.5, t_out)
    # The ray leaves through the right face x = 49.5 (for 45 deg, the corner (49.5, 49.5)).
    np.testing.assert_allclose(t, 19.5 / np.cos(ang), atol=0.04)
