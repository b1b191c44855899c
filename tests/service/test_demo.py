"""``make run``'s main job (python -m service.demo) end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.conftest import mcap_topic_counts


def test_demo_prints_the_grasps_and_writes_its_files(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "service.demo", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("status: ok  parts: 4")
    assert out.stdout.count("in table: center=") == 4  # the demo camera is calibrated
    # The service's answer is the local plan's, bit for bit (else the demo says so and fails).
    assert "differs" not in out.stderr
    reply = json.loads((tmp_path / "result.json").read_text())
    assert reply["calibrated"] is True
    assert reply["grasp_in_table"]["frame"] == "table"
    for name in ("grasp.png", "session.rrd", "session.mcap"):
        assert (tmp_path / name).stat().st_size > 1000, name
    # The session holds the one plan and no refused query (the demo waits for its frame).
    counts = mcap_topic_counts(tmp_path / "session.mcap")
    assert counts["/quadgrasp/reply"] == 1
    assert counts.get("/quadgrasp/log", 0) == 0
