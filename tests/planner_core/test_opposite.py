"""Opposite-contact search: the first interior-to-exterior transition along the ray."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from planner_core.encoding import encode_boundary
from planner_core.opposite import InsideMap, inward_sign, opposite_contacts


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


def _exit(mask: np.ndarray, x: float, y: float, dx: float, dy: float, max_t_px: float) -> float:
    """The first exit of one ray, as the planner finds it."""
    t = opposite_contacts(
        InsideMap(mask), np.array([[x], [y]]), np.array([[dx], [dy]]), max_t_px=max_t_px
    )[1]
    return float(t[0])


def _u_mask() -> np.ndarray:
    mask = np.zeros((200, 220), np.uint8)
    mask[30:170, 30:190] = 1
    mask[30:130, 80:140] = 0  # the U's gap, open at the top
    return mask


def test_convex_exit_is_the_far_side() -> None:
    mask = np.zeros((100, 100), np.uint8)
    mask[20:80, 10:90] = 1
    t = _exit(mask, 10.0, 50.0, 1.0, 0.0, max_t_px=200)
    # Inside pixels x = 10..89; the first outside pixel centre is x = 90, so t lands in (79.5, 80].
    assert 79.5 <= t <= 80.5


def test_concave_exit_is_the_first_transition_not_the_far_boundary() -> None:
    mask = _u_mask()
    # From the outer face of the left arm, across the arm: the exit is the gap (x = 80),
    # never the right arm's outer face (x = 190) that a naive search could return.
    t = _exit(mask, 30.0, 60.0, 1.0, 0.0, max_t_px=300)
    assert 49.5 <= t <= 50.5
    # The segment between the contacts is inside the part (the paper's validity check).
    xs = np.arange(30, 30 + math.floor(t))
    assert (mask[60, xs] == 1).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exit_is_a_real_transition_on_random_parts(seed: int) -> None:
    rng = np.random.default_rng(seed)
    mask = _u_mask()
    blob = (cv2.GaussianBlur(rng.random((200, 220)), (0, 0), 6) > 0.52).astype(np.uint8)
    mask = np.maximum(mask, blob)
    mask[:3], mask[-3:], mask[:, :3], mask[:, -3:] = 0, 0, 0, 0
    ys, xs = np.nonzero(mask)
    pick = rng.choice(ys.size, 400, replace=False)
    ang = rng.uniform(0, 2 * math.pi, 400)
    x, y = xs[pick].astype(float), ys[pick].astype(float)
    dx, dy = np.cos(ang), np.sin(ang)
    _, got, edge = opposite_contacts(
        InsideMap(mask), np.array([x, y]), np.array([dx, dy]), max_t_px=1000
    )
    ref = np.array([_march(mask, *a, step=0.5) for a in zip(x, y, dx, dy, strict=True)])
    np.testing.assert_array_equal(got, ref)
    # The returned sample is outside, and its predecessor 0.5 px back is inside: a real
    # interior-to-exterior transition; the edge crossing lies between them.
    for i in range(400):
        ix, iy = round(x[i] + got[i] * dx[i]), round(y[i] + got[i] * dy[i])
        assert mask[iy, ix] == 0
        t_in = got[i] - 0.5
        if t_in > 0:
            assert mask[round(y[i] + t_in * dy[i]), round(x[i] + t_in * dx[i])] == 1
    assert ((edge > got - 0.5) & (edge < got)).all()


def test_gives_up_beyond_max_t() -> None:
    mask = np.zeros((50, 300), np.uint8)
    mask[10:40, 5:295] = 1
    assert np.isinf(_exit(mask, 5.0, 25.0, 1.0, 0.0, max_t_px=100))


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


def test_both_contacts_are_on_the_pixel_edges() -> None:
    mask = np.zeros((60, 60), np.uint8)
    mask[10:50, 10:50] = 1  # pixel squares cover x and y in [9.5, 49.5]
    ang = np.radians([0.0, 20.0, 45.0])
    origin = np.full((2, 3), 30.0)
    direction = np.array([np.cos(ang), np.sin(ang)])
    back, _, edge = opposite_contacts(InsideMap(mask), origin, direction, max_t_px=100)
    # The ray leaves through the right face x = 49.5 (for 45 deg, the corner (49.5, 49.5)).
    np.testing.assert_allclose(edge, 19.5 / np.cos(ang), atol=0.04)
    # From a pixel 2 px inside, the edge behind is beyond the 2 px looked at: nan.
    assert np.isnan(back).all()
    # From boundary pixels, back along the reversed normal to the face they lie on.
    origin = np.array([[10.0, 10.0, 30.0], [30.0, 20.0, 10.0]])
    direction = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    back, _, edge = opposite_contacts(InsideMap(mask), origin, direction, max_t_px=100)
    np.testing.assert_allclose(back, 0.5, atol=1 / 64 + 1e-9)
    np.testing.assert_allclose(edge, 39.5, atol=1 / 64 + 1e-9)
