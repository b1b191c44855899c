"""The service's commands end quietly when their output's reader has gone (``| head``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
from quadgrasp_client.console import EXIT_STDOUT_CLOSED

from planner_core.scenes import demo_scene
from tests.clients.test_console import run_with_closed_stdout
from tests.service.test_calibration import CHESSBOARD

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "tray.mcap"


def _quiet(*argv: str) -> None:
    proc = run_with_closed_stdout(sys.executable, "-m", *argv)
    assert proc.returncode == EXIT_STDOUT_CLOSED
    # Log lines may go to stderr; no traceback does.
    assert b"Traceback" not in proc.stderr
    assert b"BrokenPipeError" not in proc.stderr


def test_grasp_plan(tmp_path: Path) -> None:
    image = tmp_path / "part.png"
    assert cv2.imwrite(str(image), np.asarray(demo_scene("u_shape").image))
    _quiet("service.plan_cli", str(image), "--json")


def test_grasp_service_check_config() -> None:
    _quiet("service.cli", "--check-config")


def test_grasp_replay_summary() -> None:
    _quiet("service.replay", str(RECORDING), "--summary")


def test_grasp_calibrate() -> None:
    _quiet("service.calibrate_cli", str(CHESSBOARD), "--board", "7x7", "--square-mm", "20")


def _close_stdout() -> None:
    """In the child, before it runs: no standard output at all."""
    os.close(1)


def test_grasp_plan_started_with_stdout_closed(tmp_path: Path) -> None:
    """``grasp-plan x.png >&-``: sys.stdout is None, and flushing it was an AttributeError
    traceback (exit 1). The overlay it was asked for is still written."""
    image = tmp_path / "part.png"
    assert cv2.imwrite(str(image), np.asarray(demo_scene("u_shape").image))
    overlay = tmp_path / "overlay.png"
    proc = subprocess.run(
        [sys.executable, "-m", "service.plan_cli", str(image), "--overlay", str(overlay)],
        stderr=subprocess.PIPE,
        timeout=120,
        check=False,
        preexec_fn=_close_stdout,
    )
    assert proc.returncode == EXIT_STDOUT_CLOSED
    assert b"Traceback" not in proc.stderr
    assert overlay.stat().st_size > 0
