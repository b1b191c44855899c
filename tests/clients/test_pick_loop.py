"""examples/pick_loop.py end to end: a calibrated service, a published frame, fallbacks."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from service.tabletop import overhead_camera, rectangle_shader, render
from tests.conftest import start_service_in

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "examples"))
import pick_loop  # noqa: E402

BAR_CENTER_MM, BAR_SIZE_MM, BAR_ANGLE = (110.0, 80.0), (120.0, 40.0), 0.2
TRANSFORM = "400,-150,20,90"


def _run_pick_loop(png: Path, endpoint: str, *args: str) -> list[dict[str, Any]]:
    """Run the example as a user does; its JSON reports, one per cycle."""
    out = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "pick_loop.py"),
            str(png),
            "--connect",
            endpoint,
            "--robot-from-table",
            TRANSFORM,
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    return [json.loads(line) for line in out.stdout.splitlines()]


def _table_xy(target: dict[str, Any]) -> np.ndarray:
    """A tried target's centre back on the table, mm."""
    transform = pick_loop.robot_from_table_pose(400.0, -150.0, 20.0, 90.0)
    return np.linalg.solve(transform, [*target["center_mm"], 1.0])[:2]


def test_robot_transform_maps_points_and_the_jaw_axis() -> None:
    from quadgrasp_client import GraspInTable

    t = pick_loop.robot_from_table_pose(400.0, -150.0, 20.0, 90.0)
    g = GraspInTable("table", (0.0, 0.0), (10.0, 0.0), (10.0, 5.0), 0.0, 10.0)
    r = pick_loop.to_robot(g, t)
    np.testing.assert_allclose(r.center_mm, (395.0, -140.0, 20.0), atol=1e-9)
    assert math.isclose(r.yaw_rad, math.pi / 2)


def test_pick_loop_falls_back_to_the_next_grasp(tmp_path: Path) -> None:
    camera = overhead_camera(tilt_rad=(0.1, 0.05), look_at_mm=BAR_CENTER_MM)
    image = render(rectangle_shader(BAR_CENTER_MM, BAR_SIZE_MM, BAR_ANGLE), camera, noise_sigma=2)
    png = tmp_path / "frame.png"
    cv2.imwrite(str(png), image)
    toml = tmp_path / "service.toml"
    toml.write_text(camera.to_toml("cam0"))
    svc = start_service_in(tmp_path, "--config", str(toml))
    try:
        reports = _run_pick_loop(png, svc.endpoint, "--cycles", "2", "--unreachable-first", "1")
    finally:
        assert svc.stop() == 0, svc.log()
    assert reports[1]["frame_id"] == reports[0]["frame_id"] + 1
    for r in reports:
        assert r["status"] == "ok"
        # The best grasp "failed"; the loop fell back to the second of the top 3.
        assert r["picked"] == 1
        assert [t["reachable"] for t in r["tried"]] == [False, True]
        # What it moved to is the bar's grasp (across the bar, 40 mm) in the robot's frame.
        target = r["tried"][1]
        assert abs(target["width_mm"] - BAR_SIZE_MM[1]) < 1.0
        c, s = math.cos(BAR_ANGLE), math.sin(BAR_ANGLE)
        d = _table_xy(target) - BAR_CENTER_MM
        assert abs(-d[0] * s + d[1] * c) < 1.0  # on the bar's centre line
        assert abs(target["center_mm"][2] - 20.0) < 1e-9
    assert reports[0]["tried"] == reports[1]["tried"]  # same frame, same answer


def test_pick_loop_run_again_plans_on_its_new_frames(tmp_path: Path) -> None:
    """A controller started again against the same service: the bar has moved. Its frames
    counted from 0 again, so a query for frame 0 that came before the new frame 0 was answered
    on the previous run's frame 0 (the bar where it was: a part already picked); the ids now
    come from the clock and never repeat."""
    camera = overhead_camera(tilt_rad=(0.1, 0.05), look_at_mm=BAR_CENTER_MM)
    centers = [(80.0, 60.0), (150.0, 100.0)]  # the second run's centre line misses the first
    pngs = []
    for i, center in enumerate(centers):
        image = render(rectangle_shader(center, BAR_SIZE_MM, BAR_ANGLE), camera, noise_sigma=2)
        pngs.append(tmp_path / f"frame{i}.png")
        cv2.imwrite(str(pngs[-1]), image)
    toml = tmp_path / "service.toml"
    toml.write_text(camera.to_toml("cam0"))
    svc = start_service_in(tmp_path, "--config", str(toml))
    try:
        runs = [_run_pick_loop(png, svc.endpoint, "--cycles", "2") for png in pngs]
    finally:
        assert svc.stop() == 0, svc.log()
    first_ids = {r["frame_id"] for r in runs[0]}
    assert not first_ids & {r["frame_id"] for r in runs[1]}, runs
    c, s = math.cos(BAR_ANGLE), math.sin(BAR_ANGLE)
    for center, reports in zip(centers, runs, strict=True):
        for r in reports:
            assert r["picked"] == 0
            d = _table_xy(r["tried"][0]) - center
            assert abs(-d[0] * s + d[1] * c) < 1.0  # on this run's bar's centre line
            assert abs(d[0] * c + d[1] * s) < BAR_SIZE_MM[0] / 2
