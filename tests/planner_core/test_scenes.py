"""Tests for the synthetic scene generator (known-geometry test images)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from planner_core.scenes import (
    SHAPE_CLASSES,
    SHAPE_NAMES,
    PartShape,
    Scene,
    demo_scene,
    make_part,
    render_scene,
)

H, W = 480, 640


def _axial_err_deg(a: NDArray[np.float64], b: NDArray[np.float64] | float) -> NDArray[np.float64]:
    """Smallest difference of axial angles (mod pi), in degrees."""
    d = np.mod(np.asarray(a) - b + math.pi / 2, math.pi) - math.pi / 2
    return np.asarray(np.degrees(np.abs(d)), dtype=np.float64)


def _solidity(scene: Scene) -> float:
    """Area of the outer boundary over the area of its convex hull."""
    (c,) = scene.outer_contours
    pts = c.astype(np.float32)
    return float(cv2.contourArea(pts) / cv2.contourArea(cv2.convexHull(pts)))


@pytest.fixture(scope="module")
def demo_scenes() -> dict[str, Scene]:
    return {name: demo_scene(name) for name in SHAPE_NAMES}


# --------------------------------------------------------------------------- shapes


def test_names_and_classes() -> None:
    assert len(SHAPE_NAMES) == 10
    assert set(SHAPE_CLASSES) == set(SHAPE_NAMES)
    assert set(SHAPE_CLASSES.values()) == {
        "straight_convex",
        "curved_convex",
        "straight_concave",
        "curved_concave",
        "with_hole",
    }


@pytest.mark.parametrize("name", SHAPE_NAMES)
def test_every_shape_renders_strictly_inside(name: str, demo_scenes: dict[str, Scene]) -> None:
    sc = demo_scenes[name]
    assert sc.image.shape == (H, W)
    assert sc.image.dtype == np.uint8
    assert sc.supersample == 8
    assert sc.mask_hr.shape == (H * 8, W * 8)
    mask = sc.true_mask()
    assert mask.shape == (H, W)
    assert mask.sum() > 0.05 * 216**2
    border = np.concatenate([mask[0], mask[-1], mask[:, 0], mask[:, -1]])
    assert not border.any()
    ys, xs = np.nonzero(mask)
    assert xs.min() > 5
    assert xs.max() < W - 6
    assert ys.min() > 5
    assert ys.max() < H - 6
    # One connected part: one outer boundary; only the washer has a hole.
    assert len(sc.outer_contours) == 1
    assert len(sc.contours) == (2 if name == "washer" else 1)
    for c in sc.contours:
        assert c.shape[1:] == (2,)
        assert c.dtype == np.float64
        assert np.all(c >= -0.5)
        assert np.all(c <= [W - 0.5, H - 0.5])
    # The image is brighter on the part than off it.
    img = sc.image.astype(np.float64)
    assert img[mask].mean() > 180
    assert img[~mask].mean() < 70


@pytest.mark.parametrize("name", SHAPE_NAMES)
def test_convexity_matches_class(name: str, demo_scenes: dict[str, Scene]) -> None:
    solidity = _solidity(demo_scenes[name])
    if SHAPE_CLASSES[name].endswith("_concave"):
        assert solidity < 0.93
    else:
        assert solidity > 0.99


def test_make_part_geometry() -> None:
    sq = make_part("square", center_xy=(100.0, 50.0), size_px=40.0)
    assert len(sq.outers) == 1
    assert sq.holes == ()
    np.testing.assert_allclose(sq.outers[0].min(axis=0), [80.0, 30.0])
    np.testing.assert_allclose(sq.outers[0].max(axis=0), [120.0, 70.0])
    rect = make_part("rectangle", center_xy=(0.0, 0.0), size_px=100.0)
    np.testing.assert_allclose(np.ptp(rect.outers[0], axis=0), [100.0, 55.0])
    hexa = make_part("hexagon", center_xy=(0.0, 0.0), size_px=100.0)
    np.testing.assert_allclose(np.hypot(*hexa.outers[0].T), 50.0)
    circ = make_part("circle", center_xy=(3.0, 4.0), size_px=100.0)
    assert circ.outers[0].shape == (720, 2)
    np.testing.assert_allclose(np.hypot(*(circ.outers[0] - [3.0, 4.0]).T), 50.0)
    ell = make_part("ellipse", center_xy=(0.0, 0.0), size_px=100.0)
    np.testing.assert_allclose(np.ptp(ell.outers[0], axis=0), [100.0, 60.0], atol=1e-3)
    washer = make_part("washer", center_xy=(0.0, 0.0), size_px=100.0)
    assert len(washer.holes) == 1
    np.testing.assert_allclose(np.hypot(*washer.holes[0].T), 22.5)
    merged = make_part("merged_ellipses", center_xy=(0.0, 0.0), size_px=100.0)
    assert 4 <= len(merged.outers) <= 6
    allp = np.concatenate(merged.outers)
    assert np.max(np.ptp(allp, axis=0)) == pytest.approx(100.0)
    for name in ("l_shape", "u_shape", "brace"):
        p = make_part(name, center_xy=(0.0, 0.0), size_px=100.0).outers[0]
        assert np.max(np.ptp(p, axis=0)) == pytest.approx(100.0)


def test_rotation_direction() -> None:
    # +x turns toward +y: the rectangle's long side at 90 deg runs along y.
    p = make_part("rectangle", center_xy=(0.0, 0.0), size_px=100.0, angle_rad=math.pi / 2)
    np.testing.assert_allclose(np.ptp(p.outers[0], axis=0), [55.0, 100.0], atol=1e-9)
    q = make_part("l_shape", center_xy=(0.0, 0.0), size_px=100.0, angle_rad=0.1)
    r = make_part("l_shape", center_xy=(0.0, 0.0), size_px=100.0)
    c, s = math.cos(0.1), math.sin(0.1)
    x, y = r.outers[0].T
    np.testing.assert_allclose(q.outers[0], np.stack([c * x - s * y, s * x + c * y], axis=1))


def test_brace_has_plain_central_bar() -> None:
    size = 300.0
    sc = render_scene([make_part("brace", center_xy=(320.0, 240.0), size_px=size)])
    mask = sc.true_mask()
    cols = np.arange(round(320 - 0.2 * size), round(320 + 0.2 * size) + 1)
    thickness = mask[:, cols].sum(axis=0)
    assert np.all(thickness == thickness[0])
    assert thickness[0] == pytest.approx(0.16 * size, abs=1)
    ends = mask[:, [round(320 - 0.45 * size), round(320 + 0.45 * size)]].sum(axis=0)
    assert np.all(ends == pytest.approx(0.32 * size, abs=1))


def test_u_shape_gap_is_concave() -> None:
    size = 200.0
    sc = render_scene([make_part("u_shape", center_xy=(320.0, 240.0), size_px=size)])
    mask = sc.true_mask()
    top = 240 - 0.4 * size
    assert not mask[round(top + 0.3 * size), 320]  # inside the gap
    assert mask[round(top + 0.3 * size), round(320 - 0.4 * size)]  # in an arm
    assert mask[round(240 + 0.3 * size), 320]  # in the base


@pytest.mark.parametrize("angle", [0.0, 0.7, 2.0])
@pytest.mark.parametrize("size", [60.0, 250.0])
def test_merged_ellipses_is_one_blob(angle: float, size: float) -> None:
    sc = render_scene(
        [make_part("merged_ellipses", center_xy=(320, 240), size_px=size, angle_rad=angle)]
    )
    assert len(sc.contours) == 1


# --------------------------------------------------------------------------- areas


@pytest.mark.parametrize("angle", [0.0, 0.3, 1.1])
def test_true_mask_area_square(angle: float) -> None:
    size = 150.3
    sc = render_scene(
        [make_part("square", center_xy=(320.2, 239.7), size_px=size, angle_rad=angle)]
    )
    assert sc.true_mask().sum() == pytest.approx(size**2, rel=0.01)
    assert sc.mask_hr.sum() / 64 == pytest.approx(size**2, rel=0.002)


@pytest.mark.parametrize("name", ["circle", "washer"])
def test_true_mask_area_round(name: str) -> None:
    size = 201.1
    sc = render_scene([make_part(name, center_xy=(319.6, 240.3), size_px=size)])
    r_out, r_in = size / 2, (0.45 * size / 2 if name == "washer" else 0.0)
    area = math.pi * (r_out**2 - r_in**2)
    assert sc.true_mask().sum() == pytest.approx(area, rel=0.01)
    assert sc.mask_hr.sum() / 64 == pytest.approx(area, rel=0.002)
    if name == "washer":
        assert not sc.true_mask()[240, 320]  # the hole is background
        assert len(sc.outer_contours) == 1
        assert len(sc.contours) == 2


def test_coverage_is_block_average() -> None:
    sc = render_scene(
        [make_part("hexagon", center_xy=(320.37, 240.11), size_px=77.7, angle_rad=0.2)],
        part_level=255.0,
        background_level=0.0,
    )
    # Sum of coverage equals the high-res area up to uint8 rounding.
    assert sc.image.astype(np.float64).sum() / 255 == pytest.approx(sc.mask_hr.sum() / 64, abs=0.5)
    block = sc.mask_hr.reshape(H, 8, W, 8).mean(axis=(1, 3))
    assert np.abs(sc.image.astype(np.float64) - 255 * block).max() <= 0.5 + 1e-9


# --------------------------------------------------------------------------- distance


def test_distance_zero_on_contour_vertices(demo_scenes: dict[str, Scene]) -> None:
    for name in ("square", "merged_ellipses", "washer"):
        sc = demo_scenes[name]
        pts = np.concatenate(sc.contours)[::7]
        assert np.abs(sc.boundary_distance(pts)).max() < 1e-9


def test_distance_square_edge() -> None:
    ang, side, cx, cy = 0.37, 180.0, 321.3, 238.8
    sc = render_scene([make_part("square", center_xy=(cx, cy), size_px=side, angle_rad=ang)])
    c, s = math.cos(ang), math.sin(ang)
    t = np.linspace(-0.35, 0.35, 71) * side
    for d in (-20.0, -2.0, -0.4, 0.0, 0.3, 1.0, 7.5):
        for ex, ey in ((1, 0), (0, 1), (-1, 0), (0, -1)):
            # Points on a line parallel to edge (ex, ey) at signed offset d (outside > 0).
            lx = ex * (side / 2 + d) - ey * t
            ly = ey * (side / 2 + d) + ex * t
            pts = np.stack([cx + c * lx - s * ly, cy + s * lx + c * ly], axis=1)
            dist = sc.boundary_distance(pts)
            np.testing.assert_allclose(dist, abs(d), atol=0.15)


def test_distance_circle() -> None:
    cx, cy, dia = 318.4, 241.7, 160.0
    sc = render_scene([make_part("circle", center_xy=(cx, cy), size_px=dia)])
    th = np.random.default_rng(3).uniform(0, 2 * math.pi, 400)
    for d in (-30.0, -1.0, 0.0, 0.5, 12.0):
        r = dia / 2 + d
        pts = np.stack([cx + r * np.cos(th), cy + r * np.sin(th)], axis=1)
        np.testing.assert_allclose(sc.boundary_distance(pts), abs(d), atol=0.15)
    assert sc.boundary_distance([cx, cy])[0] == pytest.approx(dia / 2, abs=0.15)


def test_contours_are_unbiased() -> None:
    cx, cy = 320.3, 240.2
    sc = render_scene([make_part("washer", center_xy=(cx, cy), size_px=200.0, angle_rad=0.3)])
    outer, hole = sorted(sc.contours, key=len, reverse=True)
    for c, r in ((outer, 100.0), (hole, 45.0)):
        radius = np.hypot(c[:, 0] - cx, c[:, 1] - cy)
        assert radius.mean() == pytest.approx(r, abs=0.01)
        assert np.abs(radius - r).max() < 1.0 / 8


def test_distance_to_hole_boundary() -> None:
    sc = render_scene([make_part("washer", center_xy=(320.0, 240.0), size_px=200.0)])
    # Centre of the hole: 45 px from the hole edge (radius 0.225 * 200).
    assert sc.boundary_distance([[320.0, 240.0]])[0] == pytest.approx(45.0, abs=0.15)


# --------------------------------------------------------------------------- normals


@pytest.mark.parametrize("ang", [0.0, 0.21, 0.6, 1.3])
def test_normal_rotated_square(ang: float) -> None:
    side, cx, cy = 170.0, 320.4, 239.9
    sc = render_scene([make_part("square", center_xy=(cx, cy), size_px=side, angle_rad=ang)])
    c, s = math.cos(ang), math.sin(ang)
    t = np.linspace(-0.4, 0.4, 81) * side
    for ex, ey in ((1, 0), (0, 1), (-1, 0), (0, -1)):
        lx = ex * side / 2 - ey * t
        ly = ey * side / 2 + ex * t
        pts = np.stack([cx + c * lx - s * ly, cy + s * lx + c * ly], axis=1)
        normal = math.atan2(s * ex + c * ey, c * ex - s * ey)
        got = sc.boundary_normal_angle(pts)
        assert np.all((got >= 0) & (got < math.pi))
        assert _axial_err_deg(got, normal).max() < 2.0
        # Slightly off the edge, inside and out, the nearest boundary point is the same edge.
        for d in (-1.5, 1.5):
            off = pts + d * np.array([math.cos(normal), math.sin(normal)])
            assert _axial_err_deg(sc.boundary_normal_angle(off), normal).max() < 2.0


@pytest.mark.parametrize("dia", [40.0, 200.0])
def test_normal_circle(dia: float) -> None:
    cx, cy = 320.3, 240.6
    sc = render_scene([make_part("circle", center_xy=(cx, cy), size_px=dia)])
    th = np.random.default_rng(4).uniform(0, 2 * math.pi, 500)
    for d in (0.0, 2.0):
        r = dia / 2 + d
        pts = np.stack([cx + r * np.cos(th), cy + r * np.sin(th)], axis=1)
        assert _axial_err_deg(sc.boundary_normal_angle(pts), th).max() < 2.0


def test_normal_fallback_without_parts() -> None:
    # A Scene built without part polygons estimates normals from the contour alone.
    src = render_scene([make_part("circle", center_xy=(320, 240), size_px=200)])
    bare = Scene(
        image=src.image,
        parts=(),
        contours=src.contours,
        outer_contours=src.outer_contours,
        mask_hr=src.mask_hr,
        supersample=8,
    )
    th = np.linspace(0, 2 * math.pi, 360, endpoint=False)
    pts = np.stack([320 + 100 * np.cos(th), 240 + 100 * np.sin(th)], axis=1)
    err = _axial_err_deg(bare.boundary_normal_angle(pts), th)
    assert np.median(err) < 1.0
    assert err.max() < 5.0


def test_no_boundary() -> None:
    sc = render_scene([], size_hw=(40, 50))
    assert sc.contours == ()
    assert sc.outer_contours == ()
    assert np.all(sc.image == 50)
    assert np.isinf(sc.boundary_distance([[1.0, 2.0]])).all()
    assert np.isnan(sc.boundary_normal_angle([[1.0, 2.0]])).all()
    assert sc.overlap_area_px([[0, 0], [10, 0], [10, 10], [0, 10]]) == 0.0


# --------------------------------------------------------------------------- overlap


def test_overlap_area() -> None:
    sc = render_scene([make_part("square", center_xy=(320.0, 240.0), size_px=200.0)])

    def sq(cx: float, cy: float, a: float, ang: float = 0.0) -> NDArray[np.float64]:
        c, s = math.cos(ang), math.sin(ang)
        loc = np.array([[-a, -a], [a, -a], [a, a], [-a, a]]) / 2
        return np.stack(
            [cx + c * loc[:, 0] - s * loc[:, 1], cy + s * loc[:, 0] + c * loc[:, 1]], axis=1
        )

    assert sc.overlap_area_px(sq(300.3, 250.6, 10.0)) == pytest.approx(100.0, rel=0.01)
    assert sc.overlap_area_px(sq(300.3, 250.6, 10.0, 0.5)) == pytest.approx(100.0, rel=0.01)
    assert sc.overlap_area_px(sq(100.0, 100.0, 10.0)) == 0.0
    assert sc.overlap_area_px(sq(-100.0, -100.0, 10.0)) == 0.0  # off the image
    # Straddling the left edge (x = 220): half inside.
    assert sc.overlap_area_px(sq(220.0, 240.0, 10.0)) == pytest.approx(50.0, rel=0.02)


# --------------------------------------------------------------------------- rendering


def test_determinism_and_seed() -> None:
    parts = [make_part("ellipse", center_xy=(300.0, 200.0), size_px=150.0, angle_rad=0.4)]

    def noisy(seed: int) -> Scene:
        return render_scene(
            parts, noise_sigma=3.0, blur_sigma_px=1.0, light_gradient=0.3, seed=seed
        )

    a, b, c = noisy(7), noisy(7), noisy(8)
    assert a.image.tobytes() == b.image.tobytes()
    assert a.image.tobytes() != c.image.tobytes()
    assert np.array_equal(a.mask_hr, c.mask_hr)
    d = demo_scene("u_shape", seed=1)
    assert d.image.tobytes() == demo_scene("u_shape", seed=1).image.tobytes()
    assert d.image.tobytes() != demo_scene("u_shape", seed=2).image.tobytes()
    # Without noise the seed does not matter.
    quiet = [render_scene(parts, seed=k).image.tobytes() for k in (1, 2)]
    assert quiet[0] == quiet[1]


def test_noise_level() -> None:
    sc = render_scene([], noise_sigma=4.0, background_level=100.0, seed=3)
    assert float(np.std(sc.image.astype(np.float64))) == pytest.approx(4.0, rel=0.05)


def test_polarity(demo_scenes: dict[str, Scene]) -> None:
    bright = demo_scenes["hexagon"]
    dark = demo_scene("hexagon", bright=False)
    m = bright.true_mask()
    assert np.array_equal(m, dark.true_mask())
    b, d = bright.image.astype(np.float64), dark.image.astype(np.float64)
    assert b[m].mean() == pytest.approx(200, abs=3)
    assert b[~m].mean() == pytest.approx(50, abs=3)
    assert d[m].mean() == pytest.approx(40, abs=3)
    assert d[~m].mean() == pytest.approx(190, abs=3)


def test_light_gradient() -> None:
    sc = render_scene([], light_gradient=0.6, background_level=100.0)
    img = sc.image.astype(np.float64)
    assert img[240, 0] == pytest.approx(70, abs=1)
    assert img[240, -1] == pytest.approx(130, abs=1)
    assert img[0, 320] < img[-1, 320]


def test_color_output() -> None:
    parts = [make_part("washer", center_xy=(320.0, 240.0), size_px=200.0)]
    grey = render_scene(parts, noise_sigma=2.0, blur_sigma_px=0.8, seed=5)
    col = render_scene(parts, noise_sigma=2.0, blur_sigma_px=0.8, seed=5, color=True)
    assert col.image.shape == (H, W, 3)
    assert col.image.dtype == np.uint8
    assert np.array_equal(col.mask_hr, grey.mask_hr)
    g2 = cv2.cvtColor(np.ascontiguousarray(col.image), cv2.COLOR_BGR2GRAY)
    assert np.abs(g2.astype(np.int64) - grey.image).max() <= 2
    # Tinted: the part is not grey.
    b, g, r = col.image[240, 320 - 80].astype(np.int64)
    assert r > g > b


def test_part_clipped_by_image_edge() -> None:
    sc = render_scene([make_part("square", center_xy=(10.0, 100.0), size_px=60.0)])
    assert sc.true_mask()[:, 0].any()
    assert len(sc.outer_contours) == 1
    assert sc.boundary_distance([[-0.5, 100.0]])[0] == pytest.approx(0.0, abs=0.1)


def test_overlapping_parts_union() -> None:
    parts = [
        make_part("circle", center_xy=(300.0, 240.0), size_px=120.0),
        make_part("circle", center_xy=(370.0, 240.0), size_px=120.0),
    ]
    sc = render_scene(parts)
    assert len(sc.contours) == 1
    area = sc.mask_hr.sum() / 64
    r, d = 60.0, 70.0
    lens = 2 * r**2 * math.acos(d / (2 * r)) - d / 2 * math.sqrt(4 * r**2 - d**2)
    assert area == pytest.approx(2 * math.pi * r**2 - lens, rel=0.002)


def test_outputs_read_only() -> None:
    sc = demo_scene("circle")
    with pytest.raises(ValueError, match="read-only"):
        sc.mask_hr[0, 0] = True
    with pytest.raises(ValueError, match="read-only"):
        sc.contours[0][0, 0] = 1.0


def test_render_is_fast() -> None:
    import time

    parts = [make_part("merged_ellipses", center_xy=(320.0, 240.0), size_px=216.0)]
    render_scene(parts)
    t0 = time.perf_counter()
    for _ in range(3):
        render_scene(parts, noise_sigma=2.0, blur_sigma_px=0.8)
    assert (time.perf_counter() - t0) / 3 < 0.25  # generous: shared CI machines


# --------------------------------------------------------------------------- validation


def test_invalid_inputs() -> None:
    with pytest.raises(ValueError, match="square"):
        make_part("triangle", center_xy=(0.0, 0.0), size_px=10.0)
    with pytest.raises(ValueError, match="valid names"):
        demo_scene("nope")
    for bad in (0.0, -5.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="size_px"):
            make_part("square", center_xy=(0.0, 0.0), size_px=bad)
    with pytest.raises(ValueError, match="size_hw"):
        render_scene([], size_hw=(0, 10))
    with pytest.raises(ValueError, match="supersample"):
        render_scene([], supersample=0)
    with pytest.raises(ValueError, match="noise_sigma"):
        render_scene([], noise_sigma=-1.0)


def test_custom_part_shape() -> None:
    tri = PartShape(
        name="triangle", outers=(np.array([[100.0, 100.0], [200.0, 100.0], [100.0, 200.0]]),)
    )
    sc = render_scene([tri], size_hw=(300, 300), supersample=4)
    assert sc.mask_hr.sum() / 16 == pytest.approx(5000.0, rel=0.005)
    assert sc.true_mask().sum() == pytest.approx(5000.0, rel=0.02)
