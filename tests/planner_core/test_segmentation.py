"""Segmentation: thresholds, polarity from the border, hole filling, specks, clipping."""

from __future__ import annotations

import numpy as np
import pytest

from planner_core import PartClippedError, PlannerConfig
from planner_core.scenes import SHAPE_NAMES, demo_scene, make_part, render_scene
from planner_core.segmentation import segment


@pytest.mark.parametrize("method", ["background", "local", "otsu"])
@pytest.mark.parametrize("bright", [True, False])
@pytest.mark.parametrize("shape", ["square", "u_shape", "merged_ellipses"])
def test_area_and_polarity(method: str, bright: bool, shape: str) -> None:
    # "local" compares each pixel with its neighbourhood mean, so it is for parts smaller than
    # its block (101 px by default): show it parts of 86 px.
    scale = 0.4 if method == "local" else 1.0
    scene = demo_scene(shape, bright=bright, noise_sigma=4.0, blur_sigma_px=1.0, scale=scale)
    seg = segment(np.asarray(scene.image), PlannerConfig(segmentation=method))  # type: ignore[arg-type]
    assert seg.bright_parts is bright
    assert len(seg.parts) == 1
    part = seg.parts[0]
    truth = scene.true_mask()
    # The default (background-corrected) threshold sits at the edge's midpoint: area within
    # 0.5%. Global Otsu (even light here) is within 3%; the local mean, offset to ignore flat
    # noise, within 5%.
    tol = {"background": 0.005, "otsu": 0.03, "local": 0.05}[method]
    assert part.area_px == pytest.approx(truth.sum(), rel=tol)
    ys, xs = np.nonzero(truth)
    assert part.centroid_xy == pytest.approx((xs.mean(), ys.mean()), abs=0.5)


@pytest.mark.parametrize("shape", SHAPE_NAMES)
def test_background_threshold_is_unbiased_for_every_class(shape: str) -> None:
    scene = demo_scene(shape, noise_sigma=3.0, blur_sigma_px=1.5)
    part = segment(np.asarray(scene.image), PlannerConfig()).parts[0]
    mask = np.zeros(scene.image.shape, bool)
    x0, y0 = part.origin_xy
    h, w = part.mask.shape
    mask[y0 : y0 + h, x0 : x0 + w] = part.mask != 0
    truth = scene.true_mask()
    if shape == "washer":
        # Holes are filled: only external grasps are planned.
        assert mask.sum() > truth.sum() * 1.2
        assert mask[truth].mean() > 0.995
        return
    disagree = (mask != truth).sum()
    # Disagreeing pixels stay within about one row of edge pixels, shared out both ways.
    perimeter = sum(len(c) for c in scene.contours) / scene.supersample
    assert disagree < 0.5 * perimeter
    assert abs(int(mask.sum()) - int(truth.sum())) < 0.05 * perimeter


def test_holes_are_filled_and_the_mask_is_the_outer_outline() -> None:
    scene = demo_scene("washer")
    part = segment(np.asarray(scene.image), PlannerConfig()).parts[0]
    h, w = part.mask.shape
    centre = part.mask[h // 2 - 5 : h // 2 + 5, w // 2 - 5 : w // 2 + 5]
    assert (centre == 1).all()


def test_uneven_light_background_vs_global_otsu() -> None:
    parts = [make_part("circle", center_xy=(120 + 130 * i, 240), size_px=80) for i in range(4)]
    img = np.asarray(
        render_scene(
            parts, light_gradient=1.2, part_level=120, background_level=60, noise_sigma=2.0
        ).image
    )
    assert len(segment(img, PlannerConfig()).parts) == 4
    # One global threshold cannot split all four here.
    otsu = segment(img, PlannerConfig(segmentation="otsu", on_clipped_part="skip"))
    assert len(otsu.parts) != 4


def test_specks_are_not_parts_and_flat_images_have_none() -> None:
    rng = np.random.default_rng(2)
    img = np.full((200, 300), 60, np.uint8)
    img[100:140, 100:160] = 200  # a part
    img[20:25, 30:34] = 200  # a speck of 20 px
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    seg = segment(img, PlannerConfig())
    assert len(seg.parts) == 1
    assert seg.parts[0].bbox == (100, 100, 60, 40)
    flat = np.clip(60 + rng.normal(0, 3, (200, 300)), 0, 255).astype(np.uint8)
    for method in ("background", "local", "otsu"):
        assert segment(flat, PlannerConfig(segmentation=method)).parts == ()  # type: ignore[arg-type]


def test_clipped_part_is_refused_by_default() -> None:
    img = np.full((100, 100), 30, np.uint8)
    img[40:70, 0:30] = 200
    with pytest.raises(PartClippedError) as info:
        segment(img, PlannerConfig())
    assert info.value.bbox == (0, 40, 30, 30)
    assert segment(img, PlannerConfig(on_clipped_part="skip")).parts == ()
    # A clipped part still counts as an obstacle for the fingers.
    assert segment(img, PlannerConfig(on_clipped_part="skip")).obstacles[50, 10] == 1


def test_parts_are_indexed_in_raster_order() -> None:
    parts = [
        make_part("square", center_xy=(500, 100), size_px=60),
        make_part("circle", center_xy=(100, 300), size_px=60),
        make_part("hexagon", center_xy=(100, 100), size_px=60),
    ]
    seg = segment(np.asarray(render_scene(parts).image), PlannerConfig())
    assert [p.index for p in seg.parts] == [0, 1, 2]
    tops = [(p.bbox[1], p.bbox[0]) for p in seg.parts]
    assert tops == sorted(tops)
