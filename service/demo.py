"""``python -m service.demo``: the main job on embedded defaults (what ``make run`` runs).

Starts the grasp service as a subprocess on a free loopback port, publishes the bundled demo
frame (``service/data/demo_tray.png``) with ``CameraPublisher``, asks ``GraspClient`` for the
grasps, prints them, stops the service with SIGINT, and writes ``out/result.json`` (the reply),
``out/grasp.png`` (the overlay, drawn from a local traced plan of the same frame, which must
give the service's answer bit for bit), ``out/session.rrd`` and ``out/session.mcap`` (the
service's Rerun and MCAP recordings). The demo camera is calibrated (0.5 mm a pixel, looking
straight down), so the grasps are printed in table millimetres too.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from quadgrasp_client import CameraPublisher, GraspClient

from planner_core import Gripper, TraceRecorder, plan_grasp
from planner_core.overlay import draw_overlay
from planner_core.result import strip_timing
from planner_core.scenes import Scene, make_part, render_scene
from service.calibration import TableMapping
from service.process import start_service, wait_for_frames
from service.sinks.open import session_files
from service.summary import summarize
from service.table import GripperSpec, describe_in_table

_log = logging.getLogger("service.demo")
DEMO_FRAME = Path(__file__).parent / "data" / "demo_tray.png"
# Looking straight down at 0.5 mm a pixel, the table origin under the image's bottom-left
# pixel (X right, Y up the image).
DEMO_CAMERA = TableMapping(np.array([[0.5, 0.0, 0.0], [0.0, -0.5, 239.5], [0.0, 0.0, 1.0]]))


def demo_tray(*, seed: int = 0) -> Scene:
    """The demo scene (640x480): a square, a U bracket, a washer and merged ellipses."""
    parts = [
        make_part("square", center_xy=(150, 130), size_px=130, angle_rad=0.35),
        make_part("u_shape", center_xy=(470, 135), size_px=170, angle_rad=-0.4),
        make_part("washer", center_xy=(160, 345), size_px=150),
        make_part("merged_ellipses", center_xy=(460, 350), size_px=210, angle_rad=math.pi / 7),
    ]
    return render_scene(parts, light_gradient=0.4, noise_sigma=3.0, blur_sigma_px=0.8, seed=seed)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns the exit code (0 when a grasp was found)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s %(message)s")
    p = argparse.ArgumentParser(prog="python -m service.demo", description=__doc__)
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default out)")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rrd = (args.out / "session.rrd").resolve()
    mcap = (args.out / "session.mcap").resolve()
    # The demo's own session of a previous run is replaced (a service would keep it).
    for old in (*session_files(rrd), *session_files(mcap)):
        old.unlink()
    # The demo camera is calibrated (as grasp-calibrate would write it): replies carry the
    # grasps in table mm too.
    toml = (args.out / "demo-service.toml").resolve()
    toml.write_text(DEMO_CAMERA.to_toml("cam0"))
    svc = start_service(
        "--config", str(toml), "--rrd", str(rrd), "--mcap", str(mcap), service_id="demo",
        cell="cell0",
    )  # fmt: skip
    try:
        with (
            GraspClient("cell0", connect=[svc.endpoint], timeout_s=10.0) as client,
            CameraPublisher("cam0", cell="cell0", connect=[svc.endpoint]) as camera,
        ):
            info = camera.publish_file(DEMO_FRAME)
            _log.info("published %s frame_id=%d", DEMO_FRAME.name, info.frame_id)
            # The frame may still be in flight: wait for the service to count it rather than
            # query early (a refused query would be in the session's recording as an error).
            if not wait_for_frames(client, 1):
                _log.error("the service never received the demo frame")
                return 1
            reply = client.plan("cam0")
    finally:
        _log.info("service stopped exit_code=%d", svc.stop())
    print(summarize(reply.raw))
    (args.out / "result.json").write_text(json.dumps(reply.raw, indent=2) + "\n")
    image = np.ascontiguousarray(cv2.imread(str(DEMO_FRAME), cv2.IMREAD_UNCHANGED), np.uint8)
    gripper, trace = Gripper(), TraceRecorder()
    local = plan_grasp(image, gripper=gripper, trace=trace)
    expected = local.to_dict()
    describe_in_table(expected, mapping=DEMO_CAMERA, gripper=GripperSpec(gripper))
    if strip_timing(expected["parts"]) != strip_timing(reply.raw["parts"]):
        _log.warning("local plan of the same frame differs from the service's reply")
        return 1
    cv2.imwrite(
        str(args.out / "grasp.png"), draw_overlay(image, local, gripper=gripper, trace=trace)
    )
    _log.info(
        "wrote %s, %s, %s and %s", args.out / "result.json", args.out / "grasp.png", rrd, mcap
    )
    return 0 if reply.status == "ok" else 1


if __name__ == "__main__":
    raise SystemExit(main())
