"""Real images no one here drew: scikit-image's coins.png and horse.png."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

skimage_data = pytest.importorskip("skimage.data")

from planner_core import (  # noqa: E402
    Gripper,
    PartClippedError,
    PlannerConfig,
    TraceRecorder,
    plan_grasp,
)

COIN_GRIPPER = Gripper(max_opening_px=80, finger_width_px=10, finger_thickness_px=5)


def _coins() -> np.ndarray:
    img = skimage_data.coins()
    assert img.shape == (303, 384)
    return np.ascontiguousarray(img)


def _finger_overlap(
    mask: np.ndarray, contact: tuple[float, float], out: np.ndarray, gripper: Gripper
) -> int:
    """Pixels of ``mask`` whose centres lie inside the finger rectangle more than 1 px beyond its
    inner face (the contact band: see ``CONTACT_BAND_PX`` in test_shapes.py)."""
    ys, xs = np.nonzero(mask)
    rel = np.stack([xs, ys], axis=1) - np.asarray(contact)
    along = rel @ out
    across = rel @ np.array([-out[1], out[0]])
    inside = (along > 1.0) & (along <= gripper.finger_thickness_px)
    inside &= np.abs(across) <= gripper.finger_width_px / 2
    return int(inside.sum())


def _paste(canvas: np.ndarray, crop: np.ndarray, origin: tuple[int, int]) -> None:
    """OR a crop whose top-left pixel is at ``origin`` into ``canvas``, clipped to it."""
    ox, oy = origin
    h, w = crop.shape
    ys, xs = (
        slice(max(oy, 0), min(oy + h, canvas.shape[0])),
        slice(max(ox, 0), min(ox + w, canvas.shape[1])),
    )
    canvas[ys, xs] |= crop[ys.start - oy : ys.stop - oy, xs.start - ox : xs.stop - ox]


@pytest.mark.parametrize("segmentation", ["background", "local"])
def test_each_of_the_24_coins_is_a_part_with_a_valid_grasp(segmentation: str) -> None:
    img = _coins()
    trace = TraceRecorder()
    result = plan_grasp(
        img, gripper=COIN_GRIPPER, config=PlannerConfig(segmentation=segmentation), trace=trace
    )
    assert result.status == "ok"
    assert len(result.parts) == 24
    # Coins are 30-65 px across: every part is one coin, not a merged pair or a speck.
    for part in result.parts:
        x, y, w, h = part.bbox
        assert 25 <= w <= 70, part.bbox
        assert 25 <= h <= 70, part.bbox
        assert 0.75 < w / h < 1.33
    centroids = np.array([p.centroid for p in result.parts])
    gaps = np.hypot(*(centroids[:, None] - centroids[None]).transpose(2, 0, 1))
    assert (gaps + np.eye(24) * 1e9).min() > 25
    # Every coin has a grasp within the opening, on its own boundary, fingers clear of all coins.
    all_parts = np.zeros(img.shape, np.uint8)
    for ev in trace.parts:
        _paste(all_parts, (ev.encoded != 0).astype(np.uint8), ev.origin_xy)
    for part in result.parts:
        g = part.grasp
        assert g is not None, f"coin #{part.index} has no grasp"
        assert g.cost <= 0.7
        assert g.width_px <= COIN_GRIPPER.max_opening_px
        x, y, w, h = part.bbox
        for px, py in (g.p1, g.p2):
            assert x - 1.5 <= px <= x + w + 0.5
            assert y - 1.5 <= py <= y + h + 0.5
        u = np.subtract(g.p2, g.p1) / g.width_px
        for contact, out in ((g.p1, -u), (g.p2, u)):
            assert _finger_overlap(all_parts, contact, out, COIN_GRIPPER) <= 3


def test_global_otsu_fails_on_coins_uneven_light() -> None:
    """Why the default is background-corrected: one global threshold merges the top row with
    the background, which then touches the image border."""
    with pytest.raises(PartClippedError):
        plan_grasp(_coins(), gripper=COIN_GRIPPER, config=PlannerConfig(segmentation="otsu"))


def test_horse_silhouette() -> None:
    silhouette = skimage_data.horse()  # bool, True on the background: a dark part
    img = np.where(silhouette, 255, 0).astype(np.uint8)
    truth = (~silhouette).astype(np.uint8)
    result = plan_grasp(img)
    assert result.status == "ok"
    assert len(result.parts) == 1
    g = result.grasp
    assert g is not None
    assert result.parts[0].area_px == pytest.approx(truth.sum(), rel=0.01)
    # Contacts on the true outline: within 2 px of a pixel edge between horse and background.
    edge = (truth != cv2.erode(truth, np.ones((3, 3), np.uint8))).astype(np.uint8)
    dist = cv2.distanceTransform(1 - edge, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    for px, py in (g.p1, g.p2):
        assert dist[round(py), round(px)] <= 2.0
    u = np.subtract(g.p2, g.p1) / g.width_px
    for contact, out in ((g.p1, -u), (g.p2, u)):
        assert _finger_overlap(truth, contact, out, Gripper()) <= 3
