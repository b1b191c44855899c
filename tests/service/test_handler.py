"""The request's planner settings: built once per distinct overrides, checked every time."""

from __future__ import annotations

import pytest

from planner_core import Gripper, PlannerConfig
from service.errors import RequestError
from service.handler import planner_config
from service.table import GripperSpec


def test_the_same_overrides_give_the_same_config_object() -> None:
    assert planner_config({}) == PlannerConfig()
    a = planner_config({"accept_cost": 0.5, "max_level": 4})
    b = planner_config({"max_level": 4, "accept_cost": 0.5})
    assert a is b
    assert a == PlannerConfig(accept_cost=0.5, max_level=4)
    assert planner_config({"accept_cost": 0.6}) == PlannerConfig(accept_cost=0.6)


@pytest.mark.parametrize(
    "overrides", [{"accept_cost": -1.0}, {"max_level": True}, {"no_such_field": 1}]
)
def test_bad_overrides_are_refused_every_time(overrides: dict[str, object]) -> None:
    from planner_core import PlannerError

    for _ in range(2):
        with pytest.raises(PlannerError):
            planner_config(overrides)


def test_the_same_gripper_sizes_give_the_same_gripper_object() -> None:
    a = GripperSpec.from_request({"max_opening_px": 180, "finger_width_px": 20})
    b = GripperSpec.from_request({"finger_width_px": 20, "max_opening_px": 180})
    assert a.px is b.px
    assert a.px == Gripper(max_opening_px=180, finger_width_px=20)
    for _ in range(2):
        with pytest.raises(RequestError, match="max_opening_px"):
            GripperSpec.from_request({"max_opening_px": -5})
