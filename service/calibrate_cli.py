"""``grasp-calibrate IMAGE --board COLSxROWS --square-mm S``: a camera's table mapping.

Finds the checkerboard, fits the mapping, prints the reprojection error and writes the
``[cameras.NAME]`` snippet for the service TOML (to stdout, or ``--out FILE``; with ``--json``
stdout carries the figures as JSON and the snippet goes only to ``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from service.board import BoardCalibration, CalibrationError, calibrate_board, parse_board
from service.errors import ConfigError


def _floats(text: str, n: int | None = None) -> list[float]:
    """``"1,2,3"`` -> [1.0, 2.0, 3.0] (exactly ``n`` values if given)."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if n is not None and len(values) != n:
        raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
    return values


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(prog="grasp-calibrate", description=__doc__)
    p.add_argument("image", type=Path, help="image of a checkerboard lying flat on the table")
    p.add_argument(
        "--board",
        required=True,
        type=parse_board,
        metavar="COLSxROWS",
        help="inner corners, e.g. 7x7",
    )
    p.add_argument(
        "--square-mm", required=True, type=float, metavar="S", help="side of one square, mm"
    )
    p.add_argument(
        "--origin",
        type=lambda s: _floats(s, 2),
        default=[0.0, 0.0],
        metavar="X,Y",
        help="table coordinates of the board's origin corner (the inner corner "
        "nearest the image's bottom-left), mm; default 0,0",
    )
    p.add_argument("--camera", default="cam0", help="camera name for the snippet (default cam0)")
    p.add_argument("--frame", default="table", help="table frame name (default table)")
    p.add_argument(
        "--camera-matrix",
        type=lambda s: _floats(s, 4),
        metavar="FX,FY,CX,CY",
        help="a known lens model: solve the table's pose instead of a homography",
    )
    p.add_argument(
        "--dist",
        type=_floats,
        metavar="K1,K2,P1,P2[,K3]",
        help="distortion coefficients of that lens (needs --camera-matrix)",
    )
    p.add_argument("--out", type=Path, help="write the TOML snippet here instead of stdout")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    return p


def snippet(cal: BoardCalibration, camera: str) -> str:
    """The ``[cameras.NAME]`` TOML table of a calibration, with its error as a comment."""
    rows, cols = cal.corners_px.shape[:2]
    return (
        f"# grasp-calibrate: {cols}x{rows} corners, reprojection rms {cal.rms_px:.3f} px "
        f"(max {cal.max_px:.3f} px), {cal.rms_mm:.3f} mm\n" + cal.mapping.to_toml(camera)
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``grasp-calibrate``; exit code 0 on success, 1 on failure, 2 on usage."""
    args = build_parser().parse_args(argv)
    read = cv2.imread(str(args.image), cv2.IMREAD_GRAYSCALE)
    if read is None:
        print(f"grasp-calibrate: cannot read an image from {args.image}", file=sys.stderr)
        return 1
    image = np.asarray(read, np.uint8)
    k = None
    if args.camera_matrix is not None:
        fx, fy, cx, cy = args.camera_matrix
        k = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
    try:
        cal = calibrate_board(
            image,
            board=args.board,
            square_mm=args.square_mm,
            origin_mm=(args.origin[0], args.origin[1]),
            camera_matrix=k,
            dist_coeffs=args.dist,
            frame=args.frame,
        )
        text = snippet(cal, args.camera)
    except (CalibrationError, ConfigError) as exc:
        print(f"grasp-calibrate: {exc}", file=sys.stderr)
        return 1
    figures = {
        "corners": int(cal.corners_px.shape[0] * cal.corners_px.shape[1]),
        "rms_px": cal.rms_px,
        "max_px": cal.max_px,
        "rms_mm": cal.rms_mm,
        "px_per_mm_at_centre": cal.mapping.px_per_mm_at(cal.corners_px.reshape(-1, 2).mean(axis=0)),
    }
    if args.out is not None:
        args.out.write_text(text)
    if args.json:
        print(json.dumps(figures))
        return 0
    # The figures go to stderr when stdout carries the snippet (so it can be redirected).
    print(
        f"found {figures['corners']} corners; reprojection error rms {cal.rms_px:.3f} px, "
        f"max {cal.max_px:.3f} px ({cal.rms_mm:.3f} mm rms); "
        f"{figures['px_per_mm_at_centre']:.3f} px/mm at the board's centre",
        file=sys.stderr if args.out is None else sys.stdout,
    )
    if args.out is None:
        sys.stdout.write(text)
    else:
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
