"""Gripper / PlannerConfig validation and the image checks."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner_core import (
    Gripper,
    InvalidConfigError,
    InvalidImageError,
    PlannerConfig,
    PlannerError,
    plan_grasp,
)
from planner_core.config import MAX_FINGER_PX, MAX_OPENING_PX
from planner_core.result import strip_timing

SCHEMAS = Path(__file__).resolve().parents[2] / "docs" / "schemas"


def test_defaults_are_documented_values() -> None:
    g = Gripper()
    assert (g.max_opening_px, g.finger_width_px, g.finger_thickness_px) == (220.0, 24.0, 10.0)
    c = PlannerConfig()
    assert c.accept_cost == 0.7
    assert c.max_level == 5
    assert c.segmentation == "background"


@pytest.mark.parametrize("field", ["max_opening_px", "finger_width_px", "finger_thickness_px"])
@pytest.mark.parametrize("value", [0.0, -3.0, math.nan, math.inf, "10", True])
def test_gripper_rejects_bad_sizes(field: str, value: object) -> None:
    with pytest.raises(InvalidConfigError) as info:
        Gripper(**{field: value})  # type: ignore[arg-type]
    assert field in str(info.value)
    assert isinstance(info.value, PlannerError)


@pytest.mark.parametrize(
    ("field", "value", "top"),
    [
        ("max_opening_px", 32768.5, 32768),
        ("max_opening_px", 1e9, 32768),
        ("finger_width_px", 1024.01, 1024),
        ("finger_width_px", 3000, 1024),
        ("finger_thickness_px", 3000, 1024),
    ],
)
def test_gripper_rejects_sizes_above_the_maximum(field: str, value: float, top: int) -> None:
    with pytest.raises(InvalidConfigError, match=f"{field}.*<= {top}"):
        Gripper(**{field: value})


def test_gripper_maximums_are_allowed_and_match_the_request_schema() -> None:
    g = Gripper(max_opening_px=MAX_OPENING_PX, finger_width_px=1024, finger_thickness_px=1024)
    assert (g.finger_width_px, g.finger_thickness_px) == (MAX_FINGER_PX, MAX_FINGER_PX)
    schema = json.loads((SCHEMAS / "plan_request.schema.json").read_text("utf-8"))
    props = schema["properties"]["gripper"]["properties"]
    assert props["max_opening_px"]["maximum"] == MAX_OPENING_PX
    assert props["finger_width_px"]["maximum"] == MAX_FINGER_PX
    assert props["finger_thickness_px"]["maximum"] == MAX_FINGER_PX


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("a_curvature", math.nan),
        ("b_parallelism", -1.0),
        ("c_com_distance", math.inf),
        ("accept_cost", 0.0),
        ("max_level", 0),
        ("max_level", 11),
        ("max_level", 2.0),
        ("segmentation", "magic"),
        ("local_block_px", 10),
        ("min_part_area_px", 0),
        ("on_clipped_part", "ignore"),
        ("early_stop", 1),
        ("normal_sigma_px", 0.0),
        # A request could set these: 1e4 made one plan take 110 s, 1e6 and 1e308 crashed
        # in OpenCV and in the kernel size.
        ("smoothing_sigma_px", 1e4),
        ("smoothing_sigma_px", 1e308),
        ("normal_sigma_px", 1e6),
        ("normal_sigma_px", 32.5),
        # numpy scalars are checked like Python ones.
        ("max_level", np.float64(3.0)),
        ("max_level", np.bool_(True)),
        ("accept_cost", np.bool_(True)),
        ("accept_cost", np.float32("nan")),
        ("top_k", np.int64(33)),
        # Integers beyond float range were an OverflowError, not a PlannerError.
        pytest.param("accept_cost", 10**400, id="accept_cost-10**400"),
        pytest.param("min_contrast", 10**309, id="min_contrast-10**309"),
    ],
)
def test_config_rejects_bad_values(field: str, value: object) -> None:
    with pytest.raises(InvalidConfigError, match=field):
        PlannerConfig(**{field: value})  # type: ignore[arg-type]


def test_numpy_scalars_are_taken_as_python_values() -> None:
    # Values computed with numpy (an opening from a calibration, a level from an array) work,
    # and are stored as Python values: the config equals one built from those, and its dict
    # serialises to JSON.
    config = PlannerConfig(
        max_level=np.int64(3), accept_cost=np.float32(0.5), early_stop=np.bool_(False)
    )
    assert config == PlannerConfig(max_level=3, accept_cost=0.5, early_stop=False)
    assert [type(v) for v in (config.max_level, config.accept_cost, config.early_stop)] == [
        int,
        float,
        bool,
    ]
    gripper = Gripper(max_opening_px=np.float32(150.0), finger_width_px=np.int32(20))
    assert gripper == Gripper(max_opening_px=150.0, finger_width_px=20)
    assert type(gripper.finger_width_px) is int
    json.dumps([config.to_dict(), gripper.to_dict()])
    img = np.full((120, 160), 40, np.uint8)
    img[40:80, 50:110] = 200
    a = plan_grasp(img, gripper=gripper, config=config).to_dict()
    b = plan_grasp(
        img,
        gripper=Gripper(max_opening_px=150.0, finger_width_px=20),
        config=PlannerConfig(max_level=3, accept_cost=0.5, early_stop=False),
    ).to_dict()
    assert strip_timing(a) == strip_timing(b)


def test_from_dict_refuses_unknown_fields() -> None:
    assert PlannerConfig.from_dict({"max_level": 3}).max_level == 3
    with pytest.raises(InvalidConfigError, match="unknown field"):
        PlannerConfig.from_dict({"max_levels": 3})
    assert Gripper.from_dict(Gripper().to_dict()) == Gripper()


@pytest.mark.parametrize(
    ("image", "fragment"),
    [
        (np.zeros((0, 0), np.uint8), "empty"),
        (np.zeros((10, 0), np.uint8), "empty"),
        (np.zeros((64, 64), np.float32), "dtype"),
        (np.zeros((64, 64, 4), np.uint8), "channels"),
        (np.zeros((64, 64, 3, 1), np.uint8), "shape"),
        (np.zeros((4, 64), np.uint8), "sides"),
        ([[0, 1], [2, 3]], "ndarray"),
    ],
)
def test_bad_images_raise_typed_errors(image: object, fragment: str) -> None:
    with pytest.raises(InvalidImageError, match=fragment):
        plan_grasp(image)  # type: ignore[arg-type]


def test_wrong_argument_types_are_planner_errors() -> None:
    img = np.zeros((64, 64), np.uint8)
    with pytest.raises(InvalidConfigError, match="gripper"):
        plan_grasp(img, gripper={"max_opening_px": 3})  # type: ignore[arg-type]
    with pytest.raises(InvalidConfigError, match="config"):
        plan_grasp(img, config={})  # type: ignore[arg-type]


def test_blank_image_has_no_part() -> None:
    result = plan_grasp(np.full((120, 160), 90, np.uint8))
    assert result.status == "no_part"
    assert result.grasp is None
    assert result.parts == ()


def test_a_gripper_size_beyond_float_range_is_a_planner_error() -> None:
    with pytest.raises(InvalidConfigError, match=r"max_opening_px.*must be finite"):
        Gripper(max_opening_px=10**400)
