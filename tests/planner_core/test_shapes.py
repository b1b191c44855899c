"""The planner on synthetic parts of every class of the paper, checked against true geometry."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from planner_core import (
    Grasp,
    Gripper,
    PlannerConfig,
    PlanResult,
    Reason,
    TraceRecorder,
    plan_grasp,
)
from planner_core.collision import finger_corners
from planner_core.scenes import SHAPE_NAMES, Scene, demo_scene, make_part, render_scene

GRIPPER = Gripper()
# A jaw face meets the part along a band as deep as a contact's own uncertainty: contacts sit
# within about half a pixel of the segmented edge, and a face a few degrees off the edge digs its
# corners in by up to a pixel (the self-aligning touch of a parallel gripper, not a collision).
# Beyond that band a finger must not overlap the true part.
CONTACT_BAND_PX = 1.0


@dataclass(frozen=True)
class Variant:
    """How a shape is shown to the camera."""

    name: str
    angle_rad: float
    scale: float
    bright: bool
    noise_sigma: float
    blur_sigma_px: float
    light_gradient: float = 0.0


VARIANTS = [
    Variant("bright", 0.3, 1.0, True, 2.0, 0.8),
    Variant("dark_rotated_small", 1.1, 0.55, False, 4.0, 1.0),
    Variant("noisy_blurred_large", -0.7, 1.0, True, 8.0, 2.0),
    Variant("dark_uneven_light", 2.3, 0.8, False, 3.0, 1.0, light_gradient=0.5),
]


def _scene(shape: str, v: Variant, seed: int = 0) -> Scene:
    h, w = 480, 640
    part = make_part(
        shape, center_xy=(w / 2 - 3.3, h / 2 + 1.7), size_px=216 * v.scale, angle_rad=v.angle_rad
    )
    levels = (200.0, 50.0) if v.bright else (40.0, 190.0)
    return render_scene(
        [part],
        size_hw=(h, w),
        part_level=levels[0],
        background_level=levels[1],
        light_gradient=v.light_gradient,
        noise_sigma=v.noise_sigma,
        blur_sigma_px=v.blur_sigma_px,
        seed=seed,
    )


def _axis(g: Grasp) -> np.ndarray:
    return np.array([math.cos(g.angle_rad), math.sin(g.angle_rad)])


def check_grasp(scene: Scene, g: Grasp, gripper: Gripper = GRIPPER) -> None:
    """The properties every returned grasp must have, against the scene's true geometry."""
    contacts = np.array([g.p1, g.p2])
    dist = scene.boundary_distance(contacts)
    assert (dist <= 2.0).all(), f"contacts {dist} px from the true boundary"
    a = _axis(g)
    axis_angle = math.atan2(a[1], a[0]) % math.pi
    normals = scene.boundary_normal_angle(contacts)
    d = np.abs(np.mod(normals - axis_angle + math.pi / 2, math.pi) - math.pi / 2)
    assert (np.degrees(d) <= 15.0).all(), f"true normals {np.degrees(d)} deg off the axis"
    assert g.width_px <= gripper.max_opening_px
    assert g.width_px == pytest.approx(float(np.hypot(*(contacts[1] - contacts[0]))), abs=1e-6)
    u = (contacts[1] - contacts[0]) / np.hypot(*(contacts[1] - contacts[0]))
    band = Gripper(gripper.max_opening_px, gripper.finger_width_px, CONTACT_BAND_PX)
    body = Gripper(
        gripper.max_opening_px,
        gripper.finger_width_px,
        gripper.finger_thickness_px - CONTACT_BAND_PX,
    )
    for contact, out in ((g.p1, -u), (g.p2, u)):
        o = (float(out[0]), float(out[1]))
        beyond = (contact[0] + CONTACT_BAND_PX * o[0], contact[1] + CONTACT_BAND_PX * o[1])
        overlap = scene.overlap_area_px(finger_corners(beyond, o, body))
        assert overlap <= 1.0, f"finger at {contact} overlaps the part by {overlap:.1f} px^2"
        face = scene.overlap_area_px(finger_corners(contact, o, band))
        assert face <= 0.5 * gripper.finger_width_px * CONTACT_BAND_PX, (
            f"jaw face at {contact} is buried in the part ({face:.1f} px^2)"
        )


def _plan(scene: Scene, **cfg: object) -> PlanResult:
    return plan_grasp(scene.image, gripper=GRIPPER, config=PlannerConfig(**cfg))  # type: ignore[arg-type]


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: v.name)
@pytest.mark.parametrize("shape", SHAPE_NAMES)
def test_every_class_gets_a_valid_grasp(shape: str, variant: Variant) -> None:
    scene = _scene(shape, variant)
    result = _plan(scene)
    assert result.status == "ok"
    assert len(result.parts) == 1
    assert result.grasp is not None
    assert result.grasp.cost <= 0.7
    check_grasp(scene, result.grasp)


@pytest.mark.parametrize("scale", [0.5, 1.0])
def test_circle_grasp_is_radial(scale: float) -> None:
    scene = demo_scene("circle", scale=scale, angle_rad=0.0)
    result = _plan(scene)
    assert result.grasp is not None
    radius = 216 * scale / 2
    centre = np.array([(640 - 1) / 2, (480 - 1) / 2])
    p1 = np.array(result.grasp.p1)
    a = _axis(result.grasp)
    offset = abs((centre - p1)[0] * a[1] - (centre - p1)[1] * a[0])
    assert offset <= 0.03 * radius, f"axis passes {offset:.2f} px from the centre"
    assert result.grasp.width_px == pytest.approx(2 * radius, abs=2.0)


@pytest.mark.parametrize("angle_rad", [0.0, 0.5, 2.0])
def test_brace_longer_than_opening_is_gripped_across(angle_rad: float) -> None:
    length = 330.0
    part = make_part("brace", center_xy=(320, 240), size_px=length, angle_rad=angle_rad)
    scene = render_scene([part], noise_sigma=2.0, blur_sigma_px=0.8)
    result = _plan(scene)
    assert result.grasp is not None
    check_grasp(scene, result.grasp)
    long_axis = np.array([math.cos(angle_rad), math.sin(angle_rad)])
    # Across: the jaw axis is perpendicular to the brace's length, within 15 degrees.
    assert abs(float(_axis(result.grasp) @ long_axis)) <= math.sin(math.radians(15))
    assert result.grasp.width_px < 0.5 * length


def test_square_grasp_passes_near_the_centre() -> None:
    scene = demo_scene("square", angle_rad=0.4)
    g = _plan(scene).grasp
    assert g is not None
    assert g.features.com_distance < 0.35


def test_washer_is_gripped_outside() -> None:
    scene = demo_scene("washer")
    g = _plan(scene).grasp
    assert g is not None
    # Holes are filled: the contacts are on the outer rim, not the hole.
    radius = 216 / 2
    centre = np.array([(640 - 1) / 2, (480 - 1) / 2])
    for p in (g.p1, g.p2):
        assert abs(np.hypot(*(np.array(p) - centre)) - radius) < 2.0


@pytest.mark.parametrize("shape", ["circle", "u_shape", "merged_ellipses"])
def test_early_stop_off_never_worse(shape: str) -> None:
    scene = demo_scene(shape)
    early = _plan(scene)
    full = _plan(scene, early_stop=False)
    assert early.grasp is not None
    assert full.grasp is not None
    assert full.grasp.cost <= early.grasp.cost
    assert len(full.parts[0].levels) == 5
    assert len(early.parts[0].levels) == early.grasp.level
    check_grasp(scene, full.grasp)


def test_the_geometry_check_rejects_bad_grasps() -> None:
    """check_grasp is not vacuous: off-boundary, skewed or colliding grasps fail it."""
    scene = demo_scene("rectangle", angle_rad=0.0)
    g = _plan(scene).grasp
    assert g is not None
    check_grasp(scene, g)
    off = Grasp(
        (g.p1[0] - 5.0, g.p1[1]),
        g.p2,
        g.center,
        g.angle_rad,
        g.width_px,
        g.cost,
        g.features,
        g.level,
        g.part_index,
    )
    with pytest.raises(AssertionError):
        check_grasp(scene, off)
    skew = math.radians(25)
    c, s = math.cos(skew), math.sin(skew)
    mid = np.array(g.center)
    half = np.array(g.p2) - mid
    half = np.array([c * half[0] - s * half[1], s * half[0] + c * half[1]])
    rotated = Grasp(
        tuple(mid - half),
        tuple(mid + half),
        g.center,
        g.angle_rad + skew,  # type: ignore[arg-type]
        g.width_px,
        g.cost,
        g.features,
        g.level,
        g.part_index,
    )
    with pytest.raises(AssertionError):
        check_grasp(scene, rotated)
    # Fingers placed inside the part (contacts 15 px in) overlap it.
    u = _axis(g)
    inner = Grasp(
        tuple(np.array(g.p1) + 15 * u),
        tuple(np.array(g.p2) - 15 * u),
        g.center,  # type: ignore[arg-type]
        g.angle_rad,
        g.width_px - 30,
        g.cost,
        g.features,
        g.level,
        g.part_index,
    )
    with pytest.raises(AssertionError):
        check_grasp(scene, inner)


def test_part_wider_than_the_opening_everywhere_has_no_grasp() -> None:
    scene = demo_scene("circle", scale=1.4)  # 302 px across
    rec = TraceRecorder()
    result = plan_grasp(np.asarray(scene.image), gripper=GRIPPER, trace=rec)
    assert result.status == "no_grasp"
    assert result.grasp is None
    assert len(result.parts[0].levels) == 5
    reasons = np.concatenate([b.reason for b in rec.candidates])
    assert (
        reasons[np.isfinite(np.concatenate([b.cost for b in rec.candidates]))] == Reason.WIDTH
    ).mean() > 0.9
    # With a gripper that opens wide enough, it is gripped.
    assert plan_grasp(np.asarray(scene.image), gripper=Gripper(max_opening_px=320)).grasp
