"""The planner's fast paths give exactly what the plain algorithms they replace give."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from planner_core import PlannerConfig, Reason, TraceRecorder, plan_grasp
from planner_core import planner as planner_mod
from planner_core import segmentation as seg
from planner_core.encoding import encode_part
from planner_core.opposite import InsideMap, opposite_contacts, sample_nearest
from planner_core.quadtree import Root, Windows, expand, summed_area
from planner_core.result import strip_timing
from planner_core.sampling import level_plan, midline_samples
from planner_core.scenes import SHAPE_NAMES, demo_scene, make_part, render_scene


def _blobs(seed: int, shape: tuple[int, int] = (150, 170)) -> np.ndarray:
    """A random mask of blobs, lines and slits with a background frame."""
    rng = np.random.default_rng(seed)
    mask = (cv2.GaussianBlur(rng.random(shape), (0, 0), 2 + seed % 5) > 0.5).astype(np.uint8)
    for _ in range(5):
        p = rng.integers(8, min(shape) - 8, 4)
        cv2.line(mask, (int(p[0]), int(p[1])), (int(p[2]), int(p[3])), int(rng.integers(0, 2)), 1)
    mask[:4], mask[-4:], mask[:, :4], mask[:, -4:] = 0, 0, 0, 0
    return mask


def _march(mask: np.ndarray, x: float, y: float, dx: float, dy: float, t_max: float) -> float:
    """Reference: the first outside sample of a plain 0.5 px march (off the array: outside)."""
    h, w = mask.shape
    t = 0.5
    while t <= t_max:
        ix, iy = round(x + t * dx), round(y + t * dy)
        if not (0 <= ix < w and 0 <= iy < h) or mask[iy, ix] == 0:
            return t
        t += 0.5
    return math.inf


@pytest.mark.parametrize("seed", range(4))
def test_opposite_exit_is_exactly_the_plain_march(seed: int) -> None:
    mask = _blobs(seed)
    rng = np.random.default_rng(seed)
    ys, xs = np.nonzero(mask)
    pick = rng.choice(ys.size, 300)
    ang = rng.uniform(0, 2 * math.pi, 300)
    ang[:60] = rng.integers(0, 8, 60) * (math.pi / 4)  # axis-aligned and diagonal: ties
    x, y = xs[pick].astype(float), ys[pick].astype(float)
    dx, dy = np.cos(ang), np.sin(ang)
    got = opposite_contacts(InsideMap(mask), np.array([x, y]), np.array([dx, dy]), max_t_px=120)[1]
    want = [_march(mask, *a, t_max=120) for a in zip(x, y, dx, dy, strict=True)]
    np.testing.assert_array_equal(got, want)


def test_sample_nearest_matches_numpy_on_every_path() -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(1, 255, (40, 50)).astype(np.uint8)
    # Half-integers (ties, rounded to even) and points off the array.
    mx = (rng.integers(-8, 110, (5, 300)) / 2).astype(np.float32)
    my = (rng.integers(-8, 90, (5, 300)) / 2).astype(np.float32)
    ix, iy = np.rint(mx).astype(int), np.rint(my).astype(int)
    off = (ix < 0) | (ix >= 50) | (iy < 0) | (iy >= 40)
    want = np.where(off, 0, img[np.clip(iy, 0, 39), np.clip(ix, 0, 49)])
    np.testing.assert_array_equal(sample_nearest(img, mx, my, outside=0), want)
    # More rows than cv2.remap takes at once: chunked.
    rows = 33000
    bx = np.tile(mx[:1, :2], (rows, 1))
    by = np.tile(my[:1, :2], (rows, 1))
    got = sample_nearest(img, bx, by, outside=0)
    np.testing.assert_array_equal(got, np.tile(want[:1, :2], (rows, 1)))
    # An image too wide for cv2.remap: the numpy lookup.
    wide = np.zeros((2, 33000), np.uint8)
    wide[1, 32990] = 7
    got = sample_nearest(
        wide, np.array([[32990.4, 5.0]], np.float32), np.array([[1.0, 1.0]], np.float32), outside=9
    )
    assert got.tolist() == [[7, 0]]


def _check_level_plan(mask: np.ndarray, max_level: int) -> Root:
    """Assert that level_plan of ``mask``'s boundary is expand + midline_sampling, level by
    level (first contacts, window counts, windows); the quadtree root it used."""
    shape = mask.shape
    boundary = encode_part(mask)
    ys, xs = np.nonzero(boundary.encoded)
    root = Root.around((int(xs.min()), int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1))
    table = summed_area(((boundary.encoded != 0) & (boundary.encoded != 255)).astype(np.float32))
    plan = level_plan(boundary.xs, boundary.ys, root=root, shape=shape, max_level=max_level)
    seen = np.zeros(shape, bool)
    windows: Windows | None = None
    for level in range(1, max_level + 1):
        windows = expand(windows, root=root, count_table=table, shape=shape)
        samples = midline_samples(boundary.encoded, windows, seen)
        got = plan.order[plan.starts[level] : plan.starts[level + 1]]
        np.testing.assert_array_equal(boundary.xs[got], samples.x)
        np.testing.assert_array_equal(boundary.ys[got], samples.y)
        assert plan.window_counts(level, level) == [len(windows)]
        again = Windows.of_cells(level, plan.cells(level), root=root, shape=shape)
        for name in ("ix", "iy", "x0", "y0", "x1", "y1"):
            np.testing.assert_array_equal(getattr(again, name), getattr(windows, name))
    return root


@pytest.mark.parametrize("seed", range(6))
def test_level_plan_is_expand_and_midline_sampling(seed: int) -> None:
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(40, 160)), int(rng.integers(40, 160)))
    _check_level_plan(_blobs(seed, shape), max_level=6)


def test_level_plan_of_a_long_thin_part_whose_root_overhangs_the_crop() -> None:
    # The root window is square: across a long thin part it reaches past the crop, whose cells
    # there are clipped away (they have no midline).
    mask = np.zeros((24, 150), np.uint8)
    cv2.ellipse(mask, (75, 12), (70, 7), 3.0, 0, 360, 1, -1)
    root = _check_level_plan(mask, max_level=7)
    assert root.y < 0
    assert root.y + root.side > mask.shape[0]


_PRUNING_CONFIGS = {
    "default": PlannerConfig(),
    "no_early_stop": PlannerConfig(early_stop=False),
    "top_3": PlannerConfig(top_k=3),
    "strict": PlannerConfig(accept_cost=0.35, max_level=6),
    "com_heavy": PlannerConfig(a_curvature=0.5, c_com_distance=3.0),
}


@pytest.mark.parametrize("config_name", sorted(_PRUNING_CONFIGS))
@pytest.mark.parametrize("name", SHAPE_NAMES)
def test_planning_without_an_observer_skips_only_candidates_it_would_reject(
    name: str, config_name: str
) -> None:
    # Without an observer the planner leaves out the candidates whose first contact alone
    # puts their cost over accept_cost, and batches levels by what is left. Scoring every
    # candidate (as it does for an observer) must reject each of those, and find the same.
    config = _PRUNING_CONFIGS[config_name]
    img = demo_scene(name, angle_rad=1.1, seed=3).image
    rec = TraceRecorder()
    full = plan_grasp(img, config=config, trace=rec)
    fast = plan_grasp(img, config=config)
    assert strip_timing(fast.to_dict()) == strip_timing(full.to_dict())
    for region in seg.segment(img, config).parts:
        ctx = planner_mod._context(region, config)
        cand = planner_mod._Candidates.of(ctx, config, every=False)
        starts = ctx.plan.starts
        for batch in rec.candidates:
            if batch.part_index != region.index:
                continue
            skipped = ~cand.work[starts[batch.level] : starts[batch.level + 1]]
            assert skipped.size == len(batch)
            assert not (batch.reason[skipped] == Reason.ACCEPTED).any()


def test_the_cost_bound_holds_for_a_huge_axis_offset_weight() -> None:
    # The bound takes the axis offset from the first contact's pixel, the cost from p1 on the
    # same line: they differ in the last bits, which a weight of 1e8 makes ~1e-8. An
    # accept_cost between the two must still accept the candidate without an observer.
    img = demo_scene("circle").image
    weight = 1e8
    probe = PlannerConfig(
        a_curvature=0.0,
        b_parallelism=0.0,
        c_com_distance=weight,
        accept_cost=1e300,
        early_stop=False,
    )
    rec = TraceRecorder()
    plan_grasp(img, config=probe, trace=rec)
    (region,) = seg.segment(img, probe).parts
    ctx = planner_mod._context(region, probe)
    x, y, ux, uy = ctx.rays[:, ctx.plan.order]
    offset = np.abs((ctx.centroid[0] - x) * uy - (ctx.centroid[1] - y) * ux) / ctx.radius_px
    starts = ctx.plan.starts
    gap, cost = max(
        (float(o - c), float(c))
        for b in rec.candidates
        for o, c in zip(offset[starts[b.level] : starts[b.level + 1]], b.com_distance, strict=True)
        if np.isfinite(c)
    )
    assert gap > 0  # the bound's offset is above the cost's for some candidate
    config = PlannerConfig(
        a_curvature=0.0,
        b_parallelism=0.0,
        c_com_distance=weight,
        accept_cost=weight * (cost + gap / 2),
        early_stop=False,
    )
    fast = plan_grasp(img, config=config)
    full = plan_grasp(img, config=config, trace=TraceRecorder())
    assert strip_timing(fast.to_dict()) == strip_timing(full.to_dict())


def test_the_cost_bound_leaves_out_most_of_a_concave_parts_coarse_candidates() -> None:
    # So that the test above is not vacuous: on the L shape most of the first two levels'
    # candidates cannot be accepted, whatever their opposite contact.
    config = PlannerConfig()
    (region,) = seg.segment(demo_scene("l_shape", angle_rad=1.1, seed=3).image, config).parts
    ctx = planner_mod._context(region, config)
    cand = planner_mod._Candidates.of(ctx, config, every=False)
    coarse = cand.work[: ctx.plan.starts[3]]
    assert coarse.size > 20
    assert coarse.mean() < 0.5
    assert planner_mod._Candidates.of(ctx, config, every=True).work.mean() > 0.9


def _full_foreground(grey: np.ndarray, config: PlannerConfig) -> np.ndarray | None:
    """Reference: blur the whole image and compare it with the whole threshold surface."""
    small, f = seg._downscale(grey)
    t = seg._otsu(small)
    bright = seg._median_u8(seg._border(grey)) <= t
    surface, contrast = seg._threshold_surface(small, bright, config.background_degree, t)
    if contrast < config.min_contrast:
        return None
    levels = np.clip(np.rint(surface), 0, 255).astype(np.uint8)
    h, w = grey.shape
    if int(levels.max()) - int(levels.min()) <= 1:
        threshold = np.full(grey.shape, round(float(surface.mean())), np.uint8)
    else:
        sh, sw = levels.shape
        up = cv2.resize(levels, (sw * f, sh * f), interpolation=cv2.INTER_LINEAR)
        threshold = cv2.copyMakeBorder(up, 0, h - sh * f, 0, w - sw * f, cv2.BORDER_REPLICATE)
    cmp = cv2.CMP_GT if bright else cv2.CMP_LT
    return np.asarray(cv2.compare(seg._blur(grey, config), threshold, cmp))


@pytest.mark.parametrize("sigma", [1.0, 0.0, 2.0])
@pytest.mark.parametrize("light", [0.0, 0.6, 1.2])
def test_foreground_rectangle_gives_the_full_image_result(sigma: float, light: float) -> None:
    rng = np.random.default_rng(int(10 * light + sigma))
    for i in range(4):
        parts = [
            make_part(
                SHAPE_NAMES[(i * 3 + j) % len(SHAPE_NAMES)],
                center_xy=(float(rng.uniform(120, 520)), float(rng.uniform(110, 370))),
                size_px=float(rng.uniform(30, 150)),
                angle_rad=float(rng.uniform(0, 3)),
            )
            for j in range(2)
        ]
        levels = (200.0, 50.0) if i % 2 else (40.0, 190.0)
        img = np.asarray(
            render_scene(
                parts,
                part_level=levels[0],
                background_level=levels[1],
                light_gradient=light,
                noise_sigma=float(rng.uniform(1, 8)),
                seed=i,
            ).image
        )
        config = PlannerConfig(smoothing_sigma_px=sigma)
        fg, (x0, y0), _ = seg._foreground(img, config)
        want = _full_foreground(img, config)
        assert (fg is None) == (want is None)
        if fg is None or want is None:
            continue
        got = np.zeros_like(want)
        got[y0 : y0 + fg.shape[0], x0 : x0 + fg.shape[1]] = fg
        np.testing.assert_array_equal(got, want)
