"""The trace observer's events, its cost when absent, determinism, and the result dict."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from planner_core import (
    CandidateBatch,
    Gripper,
    LevelEvent,
    PartEvent,
    PlannerConfig,
    Reason,
    TraceObserver,
    TraceRecorder,
    plan_grasp,
)
from planner_core.result import strip_timing
from planner_core.scenes import demo_scene, make_part, render_scene
from tests.planner_core.trays import three_part_tray


def test_same_input_same_result_dict() -> None:
    img = three_part_tray()
    a = plan_grasp(img).to_dict()
    b = plan_grasp(img.copy()).to_dict()
    assert json.dumps(strip_timing(a), sort_keys=True) == json.dumps(
        strip_timing(b), sort_keys=True
    )
    # A trace observer does not change the answer.
    c = plan_grasp(img, trace=TraceRecorder()).to_dict()
    assert strip_timing(c) == strip_timing(a)


def test_result_dict_is_json_and_has_the_wire_shape() -> None:
    d = plan_grasp(three_part_tray()).to_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert set(back) == {"status", "grasp", "parts", "levels", "timing_ms"}
    assert back["status"] == "ok"
    g = back["grasp"]
    assert set(g) == {
        "p1",
        "p2",
        "center",
        "angle_rad",
        "width_px",
        "cost",
        "level",
        "features",
        "part_index",
    }
    assert set(g["features"]) == {"curvature", "parallelism", "com_distance"}
    assert len(g["p1"]) == 2
    assert len(back["parts"]) == 3
    assert {"index", "centroid", "area_px", "bbox", "grasp", "levels"} == set(back["parts"][0])
    assert set(back["levels"][0]) == {"level", "windows", "candidates", "accepted", "time_ms"}
    assert set(back["timing_ms"]) == {"segment", "search", "total"}
    # Parts are best first, and the top grasp is the first part's.
    costs = [p["grasp"]["cost"] for p in back["parts"] if p["grasp"]]
    assert costs == sorted(costs)
    assert back["parts"][0]["grasp"] == g


def test_trace_sees_every_level_and_candidate() -> None:
    img = three_part_tray()
    rec = TraceRecorder()
    result = plan_grasp(img, trace=rec)
    assert len(rec.parts) == len(result.parts) == 3
    assert len(rec.choices) == 3
    assert rec.results == [result]
    for part in result.parts:
        levels = [e for e in rec.levels if e.part_index == part.index]
        batches = [b for b in rec.candidates if b.part_index == part.index]
        assert [e.level for e in levels] == [s.level for s in part.levels]
        for ev, batch, stats in zip(levels, batches, part.levels, strict=True):
            assert len(ev.windows_xyxy) == stats.windows
            assert len(batch) == stats.candidates == ev.candidates
            assert int((batch.reason == Reason.ACCEPTED).sum()) == stats.accepted
            # Rejected ones say why; accepted ones are within cost and opening.
            ok = batch.reason == Reason.ACCEPTED
            assert (batch.cost[ok] <= 0.7).all()
            assert (batch.width_px[ok] <= Gripper().max_opening_px).all()
            assert (batch.cost[batch.reason == Reason.COST] > 0.7).all()
            assert (batch.width_px[batch.reason == Reason.WIDTH] > 220).all()
            assert np.isnan(batch.p2[batch.reason == Reason.NO_OPPOSITE]).all()
        choice = next(c for c in rec.choices if c.part_index == part.index)
        assert choice.grasp == part.grasp
        # The chosen grasp is the cheapest accepted candidate of its level.
        if part.grasp is not None:
            batch = batches[part.grasp.level - 1]
            ok = batch.reason == Reason.ACCEPTED
            assert part.grasp.cost == pytest.approx(batch.cost[ok].min())
    records = list(rec.candidates[0].records())
    assert len(records) == len(rec.candidates[0])
    assert records[0].reason.label in {"accepted", "no_opposite", "width", "cost", "collision"}


def test_all_rejection_reasons_occur() -> None:
    """A scene that exercises every reason: a bar longer than the opening (width), corners
    (cost), a neighbour next to a face (collision)."""
    parts = [
        make_part("brace", center_xy=(320, 160), size_px=330, angle_rad=0.0),
        make_part("square", center_xy=(320, 330), size_px=100, angle_rad=0.0),
        make_part("rectangle", center_xy=(320, 420), size_px=80, angle_rad=0.0),
    ]
    img = render_scene(parts, noise_sigma=2.0).image
    rec = TraceRecorder()
    plan_grasp(np.asarray(img), config=PlannerConfig(early_stop=False), trace=rec)
    seen = set()
    for b in rec.candidates:
        seen |= {Reason(int(r)) for r in np.unique(b.reason)}
    assert {Reason.ACCEPTED, Reason.WIDTH, Reason.COST, Reason.COLLISION} <= seen


class _Exploding(TraceObserver):
    def on_level(self, event: LevelEvent) -> None:
        raise RuntimeError("sink down")

    def on_candidates(self, batch: CandidateBatch) -> None:
        raise ValueError("sink down too")


def test_a_failing_observer_never_breaks_planning(caplog: pytest.LogCaptureFixture) -> None:
    img = np.asarray(demo_scene("ellipse").image)
    with caplog.at_level(logging.WARNING, logger="planner_core.trace"):
        result = plan_grasp(img, trace=_Exploding())
    assert strip_timing(result.to_dict()) == strip_timing(plan_grasp(img).to_dict())
    assert any("sink down" in str(r.exc_info[1]) for r in caplog.records if r.exc_info)


def test_no_trace_builds_no_events(monkeypatch: pytest.MonkeyPatch) -> None:
    import planner_core.planner as planner

    def boom(*args: object, **kwargs: object) -> None:
        raise AssertionError("an event was built with trace=None")

    monkeypatch.setattr(planner, "emit", boom)
    monkeypatch.setattr(planner, "_emit_level", boom)
    assert plan_grasp(np.asarray(demo_scene("circle").image)).status == "ok"


def test_many_parts_each_planned_and_indexed_in_raster_order() -> None:
    img = three_part_tray()
    result = plan_grasp(img)
    by_index = sorted(result.parts, key=lambda p: p.index)
    tops = [(p.bbox[1], p.bbox[0]) for p in by_index]
    assert tops == sorted(tops)
    assert result.part(2).index == 2
    with pytest.raises(KeyError):
        result.part(7)
    assert sum(s.candidates for s in result.levels) == sum(
        s.candidates for p in result.parts for s in p.levels
    )


def test_clipped_part_raises_or_is_skipped() -> None:
    from planner_core import PartClippedError

    parts = [
        make_part("circle", center_xy=(20, 240), size_px=120),
        make_part("square", center_xy=(400, 240), size_px=120),
    ]
    img = np.asarray(render_scene(parts).image)
    with pytest.raises(PartClippedError, match="clipped by the image edge"):
        plan_grasp(img)
    result = plan_grasp(img, config=PlannerConfig(on_clipped_part="skip"))
    assert len(result.parts) == 1
    assert result.grasp is not None
    assert result.grasp.center[0] > 300


class _Scribbler(TraceObserver):
    """Writes into the arrays it is given (a buggy sink)."""

    def __init__(self) -> None:
        self.refused = 0

    def on_part(self, event: PartEvent) -> None:
        try:
            event.encoded[:] = 0
        except ValueError:
            self.refused += 1

    def on_candidates(self, batch: CandidateBatch) -> None:
        try:
            batch.scored.reason[:] = 0
        except ValueError:
            self.refused += 1


def test_an_observer_cannot_change_the_plan_through_its_events() -> None:
    """The boundary image of PartEvent was the planner's own, writable array: an observer
    zeroing it changed the grasp."""
    img = np.asarray(demo_scene("l_shape").image)
    scribbler = _Scribbler()
    result = plan_grasp(img, trace=scribbler)
    assert strip_timing(result.to_dict()) == strip_timing(plan_grasp(img).to_dict())
    assert scribbler.refused >= 2
