"""examples/pick_loop.py end to end: a calibrated service, a published frame, fallbacks."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from service.tabletop import overhead_camera, rectangle_shader, render
from tests.conftest import start_service_in

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "examples"))
import pick_loop  # noqa: E402

BAR_CENTER_MM, BAR_SIZE_MM, BAR_ANGLE = (110.0, 80.0), (120.0, 40.0), 0.2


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
        out = subprocess.run(
            [
                sys.executable,
                str(ROOT / "examples" / "pick_loop.py"),
                str(png),
                "--connect",
                svc.endpoint,
                "--cycles",
                "2",
                "--unreachable-first",
                "1",
                "--robot-from-table",
                "400,-150,20,90",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        assert svc.stop() == 0, svc.log()
    assert out.returncode == 0, out.stderr
    reports = [json.loads(line) for line in out.stdout.splitlines()]
    assert [r["frame_id"] for r in reports] == [0, 1]
    transform = pick_loop.robot_from_table_pose(400.0, -150.0, 20.0, 90.0)
    for r in reports:
        assert r["status"] == "ok"
        # The best grasp "failed"; the loop fell back to the second of the top 3.
        assert r["picked"] == 1
        assert [t["reachable"] for t in r["tried"]] == [False, True]
        # What it moved to is the bar's grasp (across the bar, 40 mm) in the robot's frame.
        target = r["tried"][1]
        assert abs(target["width_mm"] - BAR_SIZE_MM[1]) < 1.0
        table_xy = np.linalg.solve(transform, [*target["center_mm"], 1.0])[:2]
        c, s = math.cos(BAR_ANGLE), math.sin(BAR_ANGLE)
        d = table_xy - BAR_CENTER_MM
        assert abs(-d[0] * s + d[1] * c) < 1.0  # on the bar's centre line
        assert abs(target["center_mm"][2] - 20.0) < 1e-9
    assert reports[0]["tried"] == reports[1]["tried"]  # same frame, same answer
