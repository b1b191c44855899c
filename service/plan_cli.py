"""``grasp-plan IMAGE``: plan one image from the command line, optionally writing an overlay."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import cv2
from quadgrasp_client.console import quiet_when_stdout_closes

from planner_core import Gripper, PartClippedError, PlannerConfig, PlannerError, plan_grasp
from planner_core.overlay import draw_overlay
from service.image_file import ImageFileError, read_image
from service.sinks.base import PlanContext, PlanRecorder
from service.summary import summarize

_log = logging.getLogger("service.plan_cli")


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    g, c = Gripper(), PlannerConfig()
    p = argparse.ArgumentParser(prog="grasp-plan", description=__doc__)
    p.add_argument("image", type=Path, help="image file (PNG, JPEG, ...), grey or colour")
    p.add_argument(
        "--max-opening",
        type=float,
        default=g.max_opening_px,
        metavar="PX",
        help=f"largest jaw gap, px (default {g.max_opening_px:g})",
    )
    p.add_argument(
        "--finger-width",
        type=float,
        default=g.finger_width_px,
        metavar="PX",
        help=f"finger extent across the axis, px (default {g.finger_width_px:g})",
    )
    p.add_argument(
        "--finger-thickness",
        type=float,
        default=g.finger_thickness_px,
        metavar="PX",
        help=f"finger extent along the axis, px (default {g.finger_thickness_px:g})",
    )
    p.add_argument(
        "--max-level",
        type=int,
        default=c.max_level,
        metavar="N",
        help=f"deepest quadtree level (default {c.max_level})",
    )
    p.add_argument(
        "--segmentation",
        choices=["background", "local", "otsu"],
        default=c.segmentation,
        help=f"thresholding (default {c.segmentation})",
    )
    p.add_argument(
        "--on-clipped-part",
        choices=["error", "skip"],
        default=c.on_clipped_part,
        help="a part touching the image edge: refuse the image (exit 2), or plan the other "
        f"parts without it (default {c.on_clipped_part})",
    )
    p.add_argument(
        "--overlay",
        type=Path,
        metavar="OUT.png",
        help="write the image with outline, windows, candidates and grasp drawn",
    )
    p.add_argument("--json", action="store_true", help="print the full result as JSON")
    p.add_argument(
        "--rrd",
        type=Path,
        metavar="OUT.rrd",
        help="record the plan (image, every level and candidate) to a Rerun file",
    )
    return p


@quiet_when_stdout_closes
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the process exit code: 0 when the image was planned (status ok,
    no_grasp or no_part), 2 on an unreadable file, a planner error or an unwritable output."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        image = read_image(args.image)
    except ImageFileError as exc:
        print(f"grasp-plan: {exc}", file=sys.stderr)
        return 2
    try:
        gripper = Gripper(args.max_opening, args.finger_width, args.finger_thickness)
        config = PlannerConfig(
            max_level=args.max_level,
            segmentation=args.segmentation,
            on_clipped_part=args.on_clipped_part,
        )
        trace = PlanRecorder(
            PlanContext(
                camera=args.image.stem or "image",
                frame_id=0,
                stamp_ns=time.time_ns(),
                image=image,
                gripper=gripper,
            )
        )
        result = plan_grasp(image, gripper=gripper, config=config, trace=trace)
    except PartClippedError as exc:
        print(
            f"grasp-plan: {exc.problem} (move the part into view, or --on-clipped-part skip)",
            file=sys.stderr,
        )
        return 2
    except PlannerError as exc:
        print(f"grasp-plan: {exc}", file=sys.stderr)
        return 2
    # The files first: a reader of the printed result that stops early (| head) ends the
    # command at the print.
    code = 0
    if args.rrd:
        from service.sinks.rerun_writer import RerunWriter  # rerun is heavy: import on demand

        try:
            writer = RerunWriter(args.rrd)
            writer.write(trace.bundle)
            writer.close()
            _log.info("rerun recording written to %s", args.rrd)
        except (OSError, RuntimeError) as exc:  # rerun raises RuntimeError for a bad path
            print(f"grasp-plan: cannot write {args.rrd}: {exc}", file=sys.stderr)
            code = 2
    if args.overlay:
        canvas = draw_overlay(image, result, gripper=gripper, trace=trace)
        try:
            args.overlay.parent.mkdir(parents=True, exist_ok=True)
            written = cv2.imwrite(str(args.overlay), canvas)
        except (OSError, cv2.error) as exc:  # a parent that is a file; an unknown extension
            print(f"grasp-plan: cannot write {args.overlay}: {exc}", file=sys.stderr)
            code = 2
        else:
            if written:
                _log.info("overlay written to %s", args.overlay)
            else:
                print(f"grasp-plan: cannot write {args.overlay}", file=sys.stderr)
                code = 2
    print(json.dumps(result.to_dict(), indent=2) if args.json else summarize(result.to_dict()))
    return code


if __name__ == "__main__":
    raise SystemExit(main())
