"""Curvature, parallelism, centre-of-area distance, cost; finger collision and opening."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from planner_core import Gripper, PlannerConfig
from planner_core.collision import ObstacleMap, finger_corners, finger_hits_at, finger_offsets
from planner_core.encoding import encode_part
from planner_core.features import (
    OrientationTables,
    axial_difference,
    axis_offset,
    cost,
    spread_of,
)


def _spread(tables: OrientationTables, cx: int, cy: int, half: int) -> float:
    """The curvature feature of one contact: the orientation spread in its box."""
    return float(spread_of(tables.box_moments(np.array([cx]), np.array([cy]), half=half))[0])


def test_axial_difference_is_mod_pi_and_symmetric() -> None:
    a = np.array([0.01, 3.13, 1.0, 0.0, math.pi / 2])
    b = np.array([3.13, 0.01, 1.0 + math.pi, math.pi / 2, 0.0])
    d = axial_difference(a, b)
    np.testing.assert_allclose(
        d,
        [0.02 + (math.pi - 3.14), 0.02 + (math.pi - 3.14), 0.0, math.pi / 2, math.pi / 2],
        atol=1e-9,
    )
    assert (d >= 0).all()
    assert (d <= math.pi / 2).all()


def test_curvature_is_zero_on_a_straight_edge_and_grows_with_bending() -> None:
    mask = np.zeros((200, 200), np.uint8)
    mask[40:160, 40:160] = 1
    sq = OrientationTables.of(encode_part(mask))
    flat = _spread(sq, 40, 100, 8)
    corner = _spread(sq, 40, 40, 8)
    assert flat < 0.01
    assert corner > 0.5
    spreads = []
    for r in (80, 40, 15):
        disc = np.zeros((200, 200), np.uint8)
        cv2.circle(disc, (100, 100), r, 1, -1)
        t = OrientationTables.of(encode_part(disc))
        spreads.append(_spread(t, 100 - r, 100, 8))
    assert spreads[0] < spreads[1] < spreads[2]
    # A 17-px window on a radius-40 circle spans ~0.42 rad of normal; uniform std = span/sqrt(12).
    assert spreads[1] == pytest.approx(17 / 40 / math.sqrt(12), rel=0.35)


def test_curvature_sees_codes_1_and_254_as_neighbours() -> None:
    # A vertical edge has normals near 0 = pi: its codes straddle 1 and 254.
    mask = np.zeros((100, 100), np.uint8)
    cv2.fillConvexPoly(mask, np.array([[30, 10], [70, 10], [71, 90], [31, 90]]), 1)
    t = OrientationTables.of(encode_part(mask))
    # (a linear std of codes straddling 1 and 254 would be ~1.5 rad)
    assert _spread(t, 30, 50, 10) < 0.1


def test_axis_offset_and_cost() -> None:
    off = axis_offset(
        np.array([0.0]), np.array([0.0]), np.array([1.0]), np.array([0.0]), (5.0, 3.0)
    )
    assert off[0] == pytest.approx(3.0)
    cfg = PlannerConfig(a_curvature=1.0, b_parallelism=2.0, c_com_distance=3.0)
    c = cost(np.array([0.1]), np.array([0.2]), np.array([0.3]), cfg)
    assert c[0] == pytest.approx(0.1 + 0.4 + 0.9)


def test_finger_samples_cover_the_rectangle() -> None:
    g = Gripper(max_opening_px=100, finger_width_px=24, finger_thickness_px=10)
    u, v = finger_offsets(g)
    assert u.size == 240
    assert u.min() > 0
    assert u.max() < 10
    assert v.min() > -12
    assert v.max() < 12
    c = finger_corners((50.0, 50.0), (1.0, 0.0), g)
    np.testing.assert_allclose(c, [[50, 62], [60, 62], [60, 38], [50, 38]])


def test_finger_hits_count_obstacles_outside_the_gap_only() -> None:
    obstacles = np.zeros((100, 200), np.uint8)
    obstacles[30:70, 50:150] = 1  # the part, edges at x = 49.5 and 149.5
    g = Gripper(max_opening_px=150, finger_width_px=20, finger_thickness_px=8)
    # Fingers just outside the left and right faces, pointing away from the gap: free.
    hits = finger_hits_at(
        ObstacleMap.of(obstacles),
        np.array([[49.5, 149.5], [50.0, 50.0]]),
        np.array([[-1.0, 1.0], [0.0, 0.0]]),
        gripper=g,
    )
    assert hits.tolist() == [0, 0]
    # Pointing into the part instead: the whole finger is on part pixels.
    hits = finger_hits_at(
        ObstacleMap.of(obstacles),
        np.array([[49.5], [50.0]]),
        np.array([[1.0], [0.0]]),
        gripper=g,
    )
    assert hits[0] == 160
    # A neighbouring part next to the right face is hit.
    obstacles[40:60, 153:160] = 1
    hits = finger_hits_at(
        ObstacleMap.of(obstacles),
        np.array([[149.5], [50.0]]),
        np.array([[1.0], [0.0]]),
        gripper=g,
    )
    assert hits[0] > 50
    # Outside the image is free.
    hits = finger_hits_at(
        ObstacleMap.of(obstacles),
        np.array([[1.0], [1.0]]),
        np.array([[-1.0], [0.0]]),
        gripper=g,
    )
    assert hits[0] == 0
