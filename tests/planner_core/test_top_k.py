"""Ranked alternatives (PlannerConfig.top_k, Part.grasps): order, distinctness, the default."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner_core import (
    Gripper,
    InvalidConfigError,
    PlannerConfig,
    PlanResult,
    Reason,
    TraceRecorder,
    plan_grasp,
)
from planner_core.ranking import contact_separation, distinct_best
from planner_core.result import strip_timing
from planner_core.scenes import SHAPE_NAMES, demo_scene
from tests.planner_core.test_shapes import check_grasp
from tests.planner_core.trays import three_part_tray

GRIPPER = Gripper()
SCHEMAS = Path(__file__).resolve().parents[2] / "docs" / "schemas"


def _separation(a: Any, b: Any) -> float:
    """Separation of two Grasps (see planner_core.ranking)."""
    return float(contact_separation(np.array([a.p1]), np.array([a.p2]), q1=b.p1, q2=b.p2)[0])


@pytest.mark.parametrize("value", [0, 33, -1, 1.5, True, "3", None])
def test_invalid_top_k_is_refused(value: object) -> None:
    with pytest.raises(InvalidConfigError, match="top_k"):
        PlannerConfig(top_k=value)  # type: ignore[arg-type]


def test_top_k_bounds_are_valid() -> None:
    assert PlannerConfig().top_k == 1
    assert PlannerConfig(top_k=32).top_k == 32
    assert PlannerConfig.from_dict({"top_k": 4}).top_k == 4


@pytest.mark.parametrize("image", ["tray", "ellipse", "l_shape"])
def test_top_k_1_is_the_default_plan_bit_for_bit(image: str) -> None:
    img = three_part_tray() if image == "tray" else np.asarray(demo_scene(image).image)
    default = plan_grasp(img)
    one = plan_grasp(img, config=PlannerConfig(top_k=1))
    assert strip_timing(one.to_dict()) == strip_timing(default.to_dict())
    for part in default.parts:
        assert part.grasps == (() if part.grasp is None else (part.grasp,))
        # The wire format of a default plan is unchanged: no "grasps" key.
        assert "grasps" not in part.to_dict()


@pytest.mark.parametrize("shape", SHAPE_NAMES)
def test_alternatives_are_ordered_distinct_and_valid(shape: str) -> None:
    scene = demo_scene(shape)
    k = 6
    result = plan_grasp(scene.image, gripper=GRIPPER, config=PlannerConfig(top_k=k))
    part = result.parts[0]
    grasps = part.grasps
    assert grasps, "no grasp"
    assert part.grasp == grasps[0] == result.grasp
    assert len(grasps) <= k
    costs = [g.cost for g in grasps]
    assert costs == sorted(costs)
    for i, g in enumerate(grasps):
        assert g.cost <= PlannerConfig().accept_cost
        assert g.part_index == part.index
        check_grasp(scene, g)
        for h in grasps[:i]:
            assert _separation(g, h) >= GRIPPER.finger_width_px
    # Early stopping went on exactly until the levels examined gave k distinct grasps.
    if len(grasps) == k:
        assert part.levels[-1].level >= max(g.level for g in grasps)


def _reference_ranking(
    rec: TraceRecorder, part_index: int, last_level: int, k: int, width: float
) -> list[tuple[float, tuple[float, float], tuple[float, float]]]:
    """Greedy choice over the trace's accepted candidates, one by one, in plain Python."""
    pool = []
    for batch in rec.candidates:
        if batch.part_index != part_index or batch.level > last_level:
            continue
        for c in batch.records():
            if c.reason == Reason.ACCEPTED:
                pool.append(c)
    # Candidate order is level, then sampling order: the trace's order. Stable sort by cost.
    pool.sort(key=lambda c: c.cost)
    chosen: list[Any] = []
    for c in pool:
        if len(chosen) == k:
            break
        if all(
            min(
                max(math.dist(c.p1, d.p1), math.dist(c.p2, d.p2)),
                max(math.dist(c.p1, d.p2), math.dist(c.p2, d.p1)),
            )
            >= width
            for d in chosen
        ):
            chosen.append(c)
    return [(c.cost, c.p1, c.p2) for c in chosen]


@pytest.mark.parametrize("early_stop", [True, False])
def test_ranking_is_the_greedy_choice_in_cost_order(early_stop: bool) -> None:
    img = three_part_tray()
    k = 5
    rec = TraceRecorder()
    result = plan_grasp(img, config=PlannerConfig(top_k=k, early_stop=early_stop), trace=rec)
    assert result.status == "ok"
    for part in result.parts:
        last = part.levels[-1].level
        want = _reference_ranking(rec, part.index, last, k, GRIPPER.finger_width_px)
        got = [(g.cost, g.p1, g.p2) for g in part.grasps]
        assert len(got) == len(want)
        for (gc, g1, g2), (wc, w1, w2) in zip(got, want, strict=True):
            assert gc == pytest.approx(wc)
            np.testing.assert_allclose([g1, g2], [w1, w2], atol=1e-9)
        if early_stop and len(got) == k and last > 1:
            # One level fewer would not have given k distinct grasps.
            assert len(_reference_ranking(rec, part.index, last - 1, k, 24.0)) < k
        choice = next(c for c in rec.choices if c.part_index == part.index)
        assert choice.grasps == part.grasps
        assert choice.grasp == part.grasp


def test_more_alternatives_may_need_deeper_levels() -> None:
    img = np.asarray(demo_scene("rectangle").image)
    one = plan_grasp(img)
    many = plan_grasp(img, config=PlannerConfig(top_k=12))
    assert len(many.parts[0].levels) >= len(one.parts[0].levels)
    assert len(many.parts[0].grasps) > 1
    # Never a worse best grasp: the first alternative is the cheapest over the levels examined.
    assert one.grasp is not None
    assert many.grasp is not None
    assert many.grasp.cost <= one.grasp.cost


def test_a_part_with_few_distinct_grasps_gives_fewer_than_k() -> None:
    # Every radial grasp of a 216 px disc has its contacts within 153 px of any other's (under
    # the better matching): with 160 px fingers there is one distinct grasp, and the planner
    # looks through every level for more.
    scene = demo_scene("circle")
    gripper = Gripper(max_opening_px=230, finger_width_px=160, finger_thickness_px=10)
    result = plan_grasp(scene.image, gripper=gripper, config=PlannerConfig(top_k=4))
    part = result.parts[0]
    assert len(part.grasps) == 1
    assert part.grasp == part.grasps[0]
    assert len(part.levels) == PlannerConfig().max_level
    # And a part with no acceptable grasp has none.
    hopeless = plan_grasp(scene.image, config=PlannerConfig(top_k=4, accept_cost=1e-9))
    assert hopeless.status == "no_grasp"
    assert hopeless.parts[0].grasps == ()
    assert hopeless.parts[0].to_dict()["grasps"] == []


def test_top_k_is_deterministic_and_json() -> None:
    img = three_part_tray()
    cfg = PlannerConfig(top_k=8)
    a = plan_grasp(img, config=cfg).to_dict()
    b = plan_grasp(img.copy(), config=cfg, trace=TraceRecorder()).to_dict()
    assert json.dumps(strip_timing(a), sort_keys=True) == json.dumps(
        strip_timing(b), sort_keys=True
    )
    back = json.loads(json.dumps(a, allow_nan=False))
    assert set(back) == {"status", "grasp", "parts", "levels", "timing_ms"}
    for part in back["parts"]:
        assert part["grasps"][0] == part["grasp"]
        assert all(set(g) == set(part["grasp"]) for g in part["grasps"])
    assert back["grasp"] == back["parts"][0]["grasps"][0]


def _validate_parts(result: PlanResult) -> None:
    """Each part dict validates against docs/schemas/plan_reply.schema.json#/$defs/part."""
    jsonschema = pytest.importorskip("jsonschema")
    referencing = pytest.importorskip("referencing")
    schema = json.loads((SCHEMAS / "plan_reply.schema.json").read_text("utf-8"))
    registry = referencing.Registry().with_resources(
        (p.name, referencing.Resource.from_contents(json.loads(p.read_text("utf-8"))))
        for p in SCHEMAS.glob("*.schema.json")
    )
    part_schema = {"$ref": "plan_reply.schema.json#/$defs/part"}
    validator = jsonschema.Draft202012Validator(part_schema, registry=registry)
    assert schema["$defs"]["part"]["properties"]["grasps"]["maxItems"] == 32
    for part in result.to_dict()["parts"]:
        errors = [e.message for e in validator.iter_errors(part)]
        assert not errors, errors


def test_parts_with_alternatives_validate_against_the_reply_schema() -> None:
    _validate_parts(plan_grasp(three_part_tray(), config=PlannerConfig(top_k=32)))
    _validate_parts(plan_grasp(three_part_tray()))


def test_contact_separation_matches_mirrored_grasps() -> None:
    p1 = np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 30.0]])
    p2 = np.array([[100.0, 0.0], [0.0, 0.0], [100.0, 30.0]])
    sep = contact_separation(p1, p2, q1=(0.0, 0.0), q2=(100.0, 0.0))
    # The same grasp, its mirror image, and one slid 30 px sideways.
    np.testing.assert_allclose(sep, [0.0, 0.0, 30.0])
    # One finger moved, the other not: the larger displacement counts.
    moved = contact_separation(
        np.array([[0.0, 0.0]]), np.array([[100.0, 40.0]]), q1=(0, 0), q2=(100, 0)
    )
    assert moved[0] == pytest.approx(40.0)


def test_distinct_best_is_greedy_with_ties_in_order() -> None:
    cost = np.array([0.3, 0.1, 0.1, 0.2, 0.5])
    p1 = np.array([[0.0, 0.0], [0.0, 10.0], [0.0, 100.0], [0.0, 5.0], [0.0, 200.0]])
    p2 = p1 + np.array([50.0, 0.0])
    # 1 (cost 0.1, first of the tie), then 2 (the tie, far away); 3 and 0 are within 20 px of
    # 1; then 4.
    assert distinct_best(cost, p1, p2, k=5, min_separation_px=20.0).tolist() == [1, 2, 4]
    assert distinct_best(cost, p1, p2, k=2, min_separation_px=20.0).tolist() == [1, 2]
    assert distinct_best(cost, p1, p2, k=5, min_separation_px=1.0).tolist() == [1, 2, 3, 0, 4]
    assert distinct_best(cost[:0], p1[:0], p2[:0], k=3, min_separation_px=1.0).tolist() == []
