"""The boundary image: codes, orientation, 8-neighbour boundary."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from planner_core.encoding import (
    BACKGROUND,
    INTERIOR,
    code_to_theta,
    encode_boundary,
    theta_to_code,
)


def test_codes_roundtrip_within_half_a_bin() -> None:
    theta = np.linspace(0, math.pi, 2001, endpoint=False)
    codes = theta_to_code(theta)
    assert codes.min() == 1
    assert codes.max() == 254
    assert np.all(np.abs(code_to_theta(codes) - theta) <= math.pi / 254 / 2 + 1e-12)
    # Axial: theta and theta + pi are the same orientation.
    assert np.array_equal(theta_to_code(theta + math.pi), codes)
    assert np.isnan(code_to_theta(np.array([BACKGROUND, INTERIOR], np.uint8))).all()


def test_square_encoding_has_three_classes_and_edge_normals() -> None:
    mask = np.zeros((60, 60), np.uint8)
    mask[15:45, 10:50] = 1
    enc = encode_boundary(mask)
    assert set(np.unique(enc[mask == 0])) == {BACKGROUND}
    inner = np.zeros_like(mask)
    inner[16:44, 11:49] = 1
    assert set(np.unique(enc[inner == 1])) == {INTERIOR}
    boundary = (enc != 0) & (enc != 255)
    assert boundary.sum() == mask.sum() - inner.sum()
    # Mid-edge normals: left/right edges are horizontal normals (0), top/bottom vertical (pi/2).
    left = code_to_theta(enc[30, 10:11])[0]
    top = code_to_theta(enc[15:16, 30])[0]
    assert min(left, math.pi - left) < math.radians(1)
    assert abs(top - math.pi / 2) < math.radians(1)


@pytest.mark.parametrize("angle_deg", [0, 17, 30, 45, 62, 90, 133])
def test_rotated_edge_orientation_mean_within_2p5_degrees(angle_deg: float) -> None:
    size = 200
    mask = np.zeros((size, size), np.uint8)
    a = math.radians(angle_deg)
    c = np.array([100.0, 100.0])
    u, v = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    pts = np.array(
        [c + 60 * u + 60 * v, c - 60 * u + 60 * v, c - 60 * u - 60 * v, c + 60 * u - 60 * v]
    )
    cv2.fillConvexPoly(mask, np.round(pts * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    enc = encode_boundary(mask)
    # Boundary pixels near the middle of the +u edge: normal along u.
    ys, xs = np.nonzero((enc != 0) & (enc != 255))
    rel = np.stack([xs, ys], 1) - c
    near = (np.abs(rel @ u - 60) < 2) & (np.abs(rel @ v) < 30)
    theta = code_to_theta(enc[ys[near], xs[near]])
    diff = np.abs(np.mod(theta - a + math.pi / 2, math.pi) - math.pi / 2)
    assert near.sum() > 40
    assert np.degrees(diff).mean() < 2.5
    assert np.degrees(diff).max() < 7.0


def test_every_boundary_pixel_touches_background_and_vice_versa() -> None:
    rng = np.random.default_rng(3)
    mask = (cv2.GaussianBlur(rng.random((80, 80)), (0, 0), 4) > 0.5).astype(np.uint8)
    mask[:2], mask[-2:], mask[:, :2], mask[:, -2:] = 0, 0, 0, 0
    enc = encode_boundary(mask)
    boundary = (enc != 0) & (enc != 255)
    outside_near = cv2.dilate((mask == 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert np.array_equal(boundary, (mask == 1) & outside_near)
