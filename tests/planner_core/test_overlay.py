"""The PNG overlay: what it draws over the image."""

from __future__ import annotations

import dataclasses

import numpy as np

from planner_core import Gripper, PlannerConfig, Reason, TraceRecorder, plan_grasp
from planner_core.overlay import REASON_COLOURS, draw_overlay
from planner_core.scenes import demo_scene


def test_accepted_candidates_are_drawn_over_the_rejected() -> None:
    # Dots were drawn in candidate order, so a rejected neighbour's dot drawn later covered an
    # accepted one: on the U shape none of the accepted candidates showed. Now every accepted
    # candidate's centre pixel has the accepted colour (drawn without the chosen grasps, which
    # go over everything).
    img = np.ascontiguousarray(demo_scene("u_shape").image)
    rec = TraceRecorder()
    gripper = Gripper()
    result = plan_grasp(
        img, gripper=gripper, config=PlannerConfig(early_stop=False, max_level=3), trace=rec
    )
    canvas = draw_overlay(img, dataclasses.replace(result, parts=()), gripper=gripper, trace=rec)
    seen = 0
    for batch in rec.candidates:
        for (x, y), reason in zip(batch.p1, batch.reason, strict=True):
            if reason == Reason.ACCEPTED:
                seen += 1
                pixel = tuple(int(v) for v in canvas[round(y), round(x)])
                assert pixel == REASON_COLOURS[Reason.ACCEPTED], (batch.level, x, y, pixel)
    assert seen > 4
