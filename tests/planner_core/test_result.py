"""PlanResult helpers: per-level sums, the status rule, and restricting a result to some parts."""

from __future__ import annotations

import pytest

from planner_core import Gripper, LevelStats, Part, PlanResult, plan_grasp
from planner_core.result import plan_status, strip_timing, sum_levels
from tests.planner_core.trays import three_part_tray


@pytest.fixture(scope="module")
def tray_result() -> PlanResult:
    return plan_grasp(three_part_tray())


def test_plan_uses_sum_levels_and_plan_status(tray_result: PlanResult) -> None:
    r = tray_result
    assert len(r.parts) == 3
    assert r.levels == sum_levels(r.parts)
    assert r.status == plan_status(r.parts) == "ok"
    # The sums, by hand.
    for stats in r.levels:
        per_part = [s for p in r.parts for s in p.levels if s.level == stats.level]
        assert stats.windows == sum(s.windows for s in per_part)
        assert stats.candidates == sum(s.candidates for s in per_part)
        assert stats.accepted == sum(s.accepted for s in per_part)
        assert stats.time_ms == pytest.approx(sum(s.time_ms for s in per_part))
    assert [s.level for s in r.levels] == sorted({s.level for p in r.parts for s in p.levels})


def test_sum_levels_of_no_parts_and_of_uneven_levels() -> None:
    assert sum_levels([]) == ()
    a = (LevelStats(1, 2, 10, 1, 0.5), LevelStats(2, 4, 20, 0, 0.25))
    b = (LevelStats(1, 1, 5, 0, 1.0),)
    p = Part(0, (0.0, 0.0), 1.0, (0, 0, 1, 1), None, a)
    q = Part(1, (0.0, 0.0), 1.0, (0, 0, 1, 1), None, b)
    assert sum_levels([p, q]) == (LevelStats(1, 3, 15, 1, 1.5), LevelStats(2, 4, 20, 0, 0.25))
    assert plan_status([p, q]) == "no_grasp"
    assert plan_status([]) == "no_part"


def test_restricted_to_keeps_the_chosen_parts_in_order(tray_result: PlanResult) -> None:
    r = tray_result
    order = [p.index for p in r.parts]
    for keep in ({order[1], order[2]}, {order[2]}, {order[0], order[2]}):
        sub = r.restricted_to(keep)
        assert [p.index for p in sub.parts] == [i for i in order if i in keep]
        assert sub.parts == tuple(p for p in r.parts if p.index in keep)
        assert sub.grasp == sub.parts[0].grasp
        assert sub.levels == sum_levels(sub.parts)
        assert sub.status == "ok"
        assert sub.timing == r.timing
    # All parts: the result itself; any collection of indices works, unknown ones are ignored.
    assert r.restricted_to(range(100)) == r
    assert r.restricted_to([order[0], 999]).parts == (r.parts[0],)
    assert r.restricted_to(frozenset(order)).to_dict() == r.to_dict()


def test_restricted_to_no_part_and_to_parts_without_a_grasp(tray_result: PlanResult) -> None:
    r = tray_result
    none = r.restricted_to(())
    assert (none.status, none.grasp, none.parts, none.levels) == ("no_part", None, (), ())
    assert none.timing == r.timing
    # A tight opening: some parts fit, the others have no grasp.
    narrow = plan_grasp(three_part_tray(), gripper=Gripper(max_opening_px=130))
    without = [p.index for p in narrow.parts if p.grasp is None]
    with_grasp = [p.index for p in narrow.parts if p.grasp is not None]
    assert without
    assert with_grasp
    sub = narrow.restricted_to(without)
    assert sub.status == "no_grasp"
    assert sub.grasp is None
    assert sub.levels == sum_levels(sub.parts)
    assert narrow.restricted_to(with_grasp + without) == narrow
    mixed = narrow.restricted_to([without[0], with_grasp[-1]])
    # Parts with a grasp still come first: the grasp is the one kept part's that has one.
    assert mixed.status == "ok"
    assert mixed.grasp == narrow.part(with_grasp[-1]).grasp
    assert strip_timing(mixed.to_dict())["parts"][1]["grasp"] is None
