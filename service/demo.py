"""``python -m service.demo``: the main job on embedded defaults (what ``make run`` runs).

Renders a synthetic demo scene (a part of each of several classes), plans a grasp for every
part, prints the result and writes ``out/scene.png`` (the camera image), ``out/grasp.png``
(the overlay) and ``out/result.json``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from collections.abc import Sequence
from pathlib import Path

import cv2

from planner_core import Gripper, PlannerConfig, TraceRecorder, plan_grasp
from planner_core.overlay import draw_overlay
from planner_core.scenes import Scene, make_part, render_scene
from service.plan_cli import _summary

_log = logging.getLogger("service.demo")


def demo_tray(*, seed: int = 0) -> Scene:
    """A 640x480 tray with four parts: a square, a U bracket, a washer and merged ellipses."""
    parts = [
        make_part("square", center_xy=(150, 130), size_px=130, angle_rad=0.35),
        make_part("u_shape", center_xy=(470, 135), size_px=170, angle_rad=-0.4),
        make_part("washer", center_xy=(160, 345), size_px=150),
        make_part("merged_ellipses", center_xy=(460, 350), size_px=210, angle_rad=math.pi / 7),
    ]
    return render_scene(parts, light_gradient=0.4, noise_sigma=3.0, blur_sigma_px=0.8, seed=seed)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns the exit code."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    p = argparse.ArgumentParser(prog="python -m service.demo", description=__doc__)
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default out)")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    scene = demo_tray()
    gripper, config = Gripper(), PlannerConfig()
    trace = TraceRecorder()
    result = plan_grasp(scene.image, gripper=gripper, config=config, trace=trace)
    print(_summary(result))
    cv2.imwrite(str(args.out / "scene.png"), scene.image)
    cv2.imwrite(
        str(args.out / "grasp.png"), draw_overlay(scene.image, result, gripper=gripper, trace=trace)
    )
    (args.out / "result.json").write_text(json.dumps(result.to_dict(), indent=2) + "\n")
    _log.info(
        "wrote %s, %s and %s",
        args.out / "scene.png",
        args.out / "grasp.png",
        args.out / "result.json",
    )
    return 0 if result.status == "ok" else 1


if __name__ == "__main__":
    raise SystemExit(main())
