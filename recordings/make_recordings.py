"""Make the sample sessions in recordings/ with the project's own tools, and their summaries.

    .venv/bin/python recordings/make_recordings.py

Each session runs the real service with ``--mcap``, publishes demo frames with
CameraPublisher and queries them with GraspClient; ``grasp-replay FILE --summary`` then writes
``FILE.summary.json`` (the golden summary the tests compare with).
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
from quadgrasp_client import CameraPublisher, GraspClient, PartSelector, ServiceError

from planner_core.scenes import demo_scene, make_part, render_scene
from service.demo import demo_tray
from service.process import start_service, wait_for_frames
from service.replay import summary
from service.sinks.open import session_files
from service.tabletop import disc_shader, overhead_camera, rectangle_shader, render, union

HERE = Path(__file__).resolve().parent


def _wait_frames(client: GraspClient, count: int) -> None:
    """Until the service has received ``count`` frames (without querying, which would record
    refused requests)."""
    if not wait_for_frames(client, count, timeout_s=20.0):
        sys.exit("the service did not receive the frames")


def _plan(client: GraspClient, camera: str, frame_id: int, **kw: object) -> None:
    """Plan one frame; a refused request is part of the session too."""
    try:
        client.plan(camera, frame_id=frame_id, **kw)  # type: ignore[arg-type]
    except ServiceError as exc:
        print(f"  recorded a refused request: {exc.code}")


def tray_session(client: GraspClient, endpoint: str) -> None:
    """The demo tray under three noise seeds, one part alone, a refused request, and a query
    carrying its own PNG."""
    with CameraPublisher("cam0", connect=[endpoint]) as cam:
        for seed in range(3):
            info = cam.publish(np.ascontiguousarray(demo_tray(seed=seed).image))
            _wait_frames(client, seed + 1)
            _plan(client, "cam0", info.frame_id)
        _plan(client, "cam0", info.frame_id, part=2, gripper={"max_opening_px": 180})
        _plan(client, "cam0", 999)  # frame_not_found: recorded as an error
    # A query carrying its own PNG: recorded as a foxglove.CompressedImage of those bytes.
    client.plan("bench", image=HERE.parent / "service" / "data" / "demo_tray.png")


def shapes_session(client: GraspClient, endpoint: str) -> None:
    """One part of each of five classes, bright and dark, on two cameras."""
    with (
        CameraPublisher("top", connect=[endpoint]) as top,
        CameraPublisher("side", connect=[endpoint]) as side,
    ):
        for i, name in enumerate(("circle", "l_shape", "brace", "washer", "merged_ellipses")):
            cam, camera = (top, "top") if i % 2 == 0 else (side, "side")
            if name == "brace":
                img = render_scene(
                    [make_part("brace", center_xy=(320, 240), size_px=330, angle_rad=math.pi / 5)],
                    noise_sigma=2.0,
                ).image
            else:
                img = demo_scene(name, bright=i % 2 == 0, angle_rad=0.4 * i, scale=0.7).image
            info = cam.publish(np.ascontiguousarray(img))
            _wait_frames(client, i + 1)
            _plan(client, camera, info.frame_id)


# The calibrated cell: a tilted camera with a distorting lens over a bar and a disc (mm).
CELL_CAMERA = overhead_camera(
    tilt_rad=(0.18, -0.12), yaw_rad=0.3, dist_coeffs=(-0.22, 0.06, 0.001, -0.001, 0.0),
    look_at_mm=(110.0, 80.0),
)  # fmt: skip
CELL_GRIPPER_MM = {"max_opening_mm": 80.0, "finger_width_mm": 10.0, "finger_thickness_mm": 6.0}


def cell_session(client: GraspClient, endpoint: str) -> None:
    """A calibrated camera: grasps in mm with a gripper in mm, the top 3, part selection by a
    table point and by an image region, and a selection that matches no part."""
    scene = union(
        rectangle_shader((60.0, 55.0), (100.0, 40.0), 0.4), disc_shader((160.0, 105.0), 25.0)
    )
    image = render(scene, CELL_CAMERA, supersample=3, blur_sigma_px=0.8, noise_sigma=2.0, seed=5)
    with CameraPublisher("cam0", connect=[endpoint]) as cam:
        info = cam.publish(image)
        _wait_frames(client, 1)
        _plan(client, "cam0", info.frame_id, gripper=CELL_GRIPPER_MM, top_k=3)
        _plan(client, "cam0", info.frame_id, gripper=CELL_GRIPPER_MM,
              part=PartSelector("near_mm", (160.0, 105.0)))  # fmt: skip
        _plan(client, "cam0", info.frame_id, top_k=2, part=PartSelector("roi_px", (0, 0, 320, 480)))
        _plan(client, "cam0", info.frame_id, part=PartSelector("roi_px", (0, 0, 4, 4)))


def _config(tmp: Path, name: str) -> list[str]:
    """``--config FILE`` for sessions that need a calibrated camera."""
    if name != "cell":
        return []
    toml = tmp / "service.toml"
    toml.write_text(CELL_CAMERA.to_toml("cam0"))
    return ["--config", str(toml)]


def make(name: str, session: object) -> Path:
    """Record one session with the real service."""
    out = HERE / f"{name}.mcap"
    # A new session replaces the sample (and any rotated part of it): the service would keep
    # the one it finds as name.<its time>.mcap beside it, as it does for a cell's recording.
    for old in session_files(out):
        old.unlink()
    with tempfile.TemporaryDirectory() as tmp:
        svc = start_service(
            "--mcap",
            str(out),
            *_config(Path(tmp), name),
            service_id=f"rec-{name}",
            log_path=Path(tmp) / "service.log",
        )
        try:
            with GraspClient(connect=[svc.endpoint], timeout_s=20) as client:
                session(client, svc.endpoint)  # type: ignore[operator]
        finally:
            code = svc.stop()
    if code != 0:
        sys.exit(f"service exited with {code}")
    (HERE / f"{name}.summary.json").write_text(json.dumps(summary(out), indent=2) + "\n")
    print(f"{out}: {out.stat().st_size / 1e6:.2f} MB")
    return out


if __name__ == "__main__":
    make("tray", tray_session)
    make("shapes", shapes_session)
    make("cell", cell_session)
