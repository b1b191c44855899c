"""Lookups stay within a fixed number of samples, whatever the image, part or gripper, and
chunking them changes no result."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from planner_core import Gripper, PlannerConfig, Reason, TraceRecorder, plan_grasp
from planner_core import opposite as opp
from planner_core.collision import (
    MAX_FINGER_SAMPLES,
    ObstacleMap,
    finger_hits_at,
    finger_offsets,
    pixels_per_sample,
)
from planner_core.opposite import InsideMap, opposite_contacts
from planner_core.result import strip_timing

# The smallest budget the march keeps to: a chunk of one ray looks up its 2 px behind and a
# first segment together.
_LEAST = opp._BACK_STEPS.size + opp._MIN_SEGMENT


@pytest.fixture
def lookup_sizes(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Records the number of points of every lookup (the ray search's and the fingers': both
    go through planner_core.opposite.sample_nearest)."""
    sizes: list[int] = []
    real = opp.sample_nearest

    def recording(image: np.ndarray, mx: np.ndarray, my: np.ndarray, *, outside: int) -> np.ndarray:
        sizes.append(int(mx.size))
        return real(image, mx, my, outside=outside)

    monkeypatch.setattr(opp, "sample_nearest", recording)
    return sizes


def _bar_scene() -> np.ndarray:
    """4000x400 with a 3500 px bar and a small block near it (so some fingers collide)."""
    img = np.full((400, 4000), 40, np.uint8)
    img[150:250, 250:3750] = 200
    img[255:290, 1900:1960] = 200
    return img


def _plan(img: np.ndarray, config: PlannerConfig) -> tuple[object, list[tuple[object, ...]]]:
    """The result dict without timing, and every candidate batch's arrays."""
    rec = TraceRecorder()
    result = plan_grasp(img, config=config, trace=rec)
    batches = [
        (b.part_index, b.level, b.p1.tolist(), b.p2.tolist(), b.cost.tolist(), b.reason.tolist())
        for b in rec.candidates
    ]
    return strip_timing(result.to_dict()), batches


def test_long_bar_plans_within_the_lookup_budget(
    lookup_sizes: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    img = _bar_scene()
    # Every level to 10: thousands of rays, each marched up to the bar's length (~7000
    # samples), which unchunked would be tens of millions of samples in one lookup.
    config = PlannerConfig(early_stop=False, max_level=10)
    want = _plan(img, config)
    assert max(lookup_sizes) <= opp.MAX_LOOKUP_SAMPLES
    rays = sum(len(b[5]) for b in want[1])
    assert rays * 2 * 3500 > 4 * opp.MAX_LOOKUP_SAMPLES  # the budget did bind
    reasons = [r for b in want[1] for r in b[5]]
    assert reasons.count(Reason.COLLISION) > 0
    assert reasons.count(Reason.ACCEPTED) > 0
    # A tiny budget: many more, smaller lookups (rays in chunks, marched in segments; the
    # fingers in chunks of candidates), and exactly the same plan, candidate by candidate.
    lookup_sizes.clear()
    monkeypatch.setattr(opp, "MAX_LOOKUP_SAMPLES", 20_000)
    assert _plan(img, config) == want
    assert max(lookup_sizes) <= 20_000


def _blobs(seed: int, shape: tuple[int, int] = (150, 170)) -> np.ndarray:
    """A random mask of blobs and lines with a background frame."""
    rng = np.random.default_rng(seed)
    mask = (cv2.GaussianBlur(rng.random(shape), (0, 0), 2 + seed % 5) > 0.45).astype(np.uint8)
    for _ in range(5):
        p = rng.integers(8, min(shape) - 8, 4)
        cv2.line(mask, (int(p[0]), int(p[1])), (int(p[2]), int(p[3])), int(rng.integers(0, 2)), 1)
    mask[:4], mask[-4:], mask[:, :4], mask[:, -4:] = 0, 0, 0, 0
    return mask


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("budget", [_LEAST, 1000, 7777, 60_000])
def test_chunked_and_segmented_march_is_the_single_lookup(
    seed: int, budget: int, lookup_sizes: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    mask = _blobs(seed)
    rng = np.random.default_rng(seed)
    ys, xs = np.nonzero(mask)
    n = 400
    pick = rng.choice(ys.size, n)
    ang = rng.uniform(0, 2 * math.pi, n)
    ang[:80] = rng.integers(0, 8, 80) * (math.pi / 4)  # axis-aligned and diagonal: ties
    origin = np.array([xs[pick], ys[pick]], np.float64)
    direction = np.array([np.cos(ang), np.sin(ang)])
    dmap = InsideMap(mask)
    want = opposite_contacts(dmap, origin, direction, max_t_px=300)
    assert lookup_sizes[0] == n * (opp._BACK_STEPS.size + 456)  # the whole march at once
    lookup_sizes.clear()
    monkeypatch.setattr(opp, "MAX_LOOKUP_SAMPLES", budget)
    got = opposite_contacts(dmap, origin, direction, max_t_px=300)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)
    # (The rare ray marched again in float64 is looked up whole: 456 samples here.)
    assert max(lookup_sizes) <= max(budget, 456)
    # Segments shorter than cv2.remap's limit too (past it, the numpy lookup): the same.
    monkeypatch.setattr(opp, "_REMAP_MAX", 300)
    monkeypatch.setattr(opp, "_NUMPY_CHUNK", 999)
    got = opposite_contacts(dmap, origin, direction, max_t_px=300)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)


def test_numpy_lookup_in_chunks_is_the_same(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(3)
    img = rng.integers(1, 255, (40, 50)).astype(np.uint8)
    mx = (rng.integers(-8, 110, (37, 300)) / 2).astype(np.float32)
    my = (rng.integers(-8, 90, (37, 300)) / 2).astype(np.float32)
    want = opp.sample_nearest(img, mx, my, outside=0)
    monkeypatch.setattr(opp, "_REMAP_MAX", 10)  # every lookup takes the numpy path
    monkeypatch.setattr(opp, "_NUMPY_CHUNK", 1000)  # 3 rows at a time
    np.testing.assert_array_equal(opp.sample_nearest(img, mx, my, outside=0), want)


def test_large_fingers_are_sampled_on_a_bounded_grid() -> None:
    # Up to MAX_FINGER_SAMPLES px^2 a finger is sampled at every pixel.
    thin = Gripper(finger_width_px=1024, finger_thickness_px=16)
    assert finger_offsets(thin)[0].size == 1024 * 16 == MAX_FINGER_SAMPLES
    assert pixels_per_sample(thin) == 1.0
    # The largest allowed finger: a coarser grid, each sample for the pixels it stands for.
    big = Gripper(finger_width_px=1024, finger_thickness_px=1024)
    u, v = finger_offsets(big)
    assert u.size <= MAX_FINGER_SAMPLES
    assert u.size * pixels_per_sample(big) == pytest.approx(1024 * 1024)
    assert u.min() > 0
    assert u.max() < 1024
    assert v.min() > -512
    assert v.max() < 512
    odd = Gripper(finger_width_px=1000.5, finger_thickness_px=333.3)
    assert finger_offsets(odd)[0].size <= MAX_FINGER_SAMPLES
    assert finger_offsets(odd)[0].size * pixels_per_sample(odd) == pytest.approx(1001 * 334)


def test_large_finger_hits_estimate_the_covered_pixels() -> None:
    obstacles = np.zeros((1200, 2400), np.uint8)
    obstacles[:, 1200:] = 1  # x >= 1199.5 is obstacle
    g = Gripper(max_opening_px=2000, finger_width_px=1024, finger_thickness_px=1024)
    om = ObstacleMap.of(obstacles)
    contact = np.array([[1199.5, 1199.5 - 512, 100.0], [600.0, 600.0, 600.0]])
    outward = np.array([[1.0, 1.0, -1.0], [0.0, 0.0, 0.0]])
    hits = finger_hits_at(om, contact, outward, gripper=g)
    # All on the obstacle, half on it, none (off the image is free).
    assert hits[0] == pytest.approx(1024 * 1024)
    assert hits[1] == pytest.approx(512 * 1024, rel=0.02)
    assert hits[2] == 0


def test_plan_with_the_largest_gripper(lookup_sizes: list[int]) -> None:
    img = np.full((480, 640), 40, np.uint8)
    cv2.circle(img, (320, 240), 80, 200, -1)
    g = Gripper(max_opening_px=32768, finger_width_px=1024, finger_thickness_px=1024)
    result = plan_grasp(img, gripper=g, config=PlannerConfig(early_stop=False, max_level=6))
    assert result.status == "ok"
    assert max(lookup_sizes) <= opp.MAX_LOOKUP_SAMPLES
