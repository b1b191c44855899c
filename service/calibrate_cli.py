"""``grasp-calibrate IMAGE --board COLSxROWS --square-mm S``: a camera's table mapping.

Finds the checkerboard, fits the mapping, prints the reprojection error and writes the
``[cameras.NAME]`` snippet for the service TOML (to stdout, or ``--out FILE``; with ``--json``
stdout carries the figures as JSON and the snippet goes only to ``--out``).

Exit codes: 0 on success; 1 when the image cannot be read, no board of that size is found in
it, the fit is unusable or the snippet cannot be written; 2 on bad options (the usage, then a
one-line ``error:`` naming the option).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from quadgrasp_client.console import quiet_when_stdout_closes
from quadgrasp_client.errors import ProtocolError
from quadgrasp_client.protocol import check_name

from planner_core.image import as_grey
from service.board import BoardCalibration, CalibrationError, calibrate_board, parse_board
from service.calibration import lens_model
from service.errors import ConfigError
from service.image_file import ImageFileError, read_image

# Options taking a list of numbers that may start with a minus sign (``--origin -100,-50``,
# ``--dist -0.2,0.05,0,0``), which argparse would otherwise read as an unknown option.
_NUMBER_LIST_OPTIONS = ("--origin", "--camera-matrix", "--dist")


def _floats(text: str, n: int | None = None) -> list[float]:
    """``"1,2,3"`` -> [1.0, 2.0, 3.0] (finite; exactly ``n`` values if given)."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from exc
    if n is not None and len(values) != n:
        raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
    return values


def _board(text: str) -> tuple[int, int]:
    """``--board``: :func:`parse_board`, with its message (argparse drops a ValueError's)."""
    try:
        return parse_board(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def _square_mm(text: str) -> float:
    """``--square-mm``: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a number of mm > 0, got {text!r}")
    return value


def _name(kind: str) -> Callable[[str], str]:
    """An argparse type checking a camera or frame name (``[A-Za-z0-9_-]+``)."""

    def parse(text: str) -> str:
        try:
            return check_name(kind, text)
        except ProtocolError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from exc

    return parse


def _joined_number_lists(argv: Sequence[str]) -> list[str]:
    """``--origin -100,-50`` -> ``--origin=-100,-50`` for the options taking number lists."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--":
            out += argv[i:]
            break
        value = argv[i + 1] if i + 1 < len(argv) else ""
        if arg in _NUMBER_LIST_OPTIONS and value.startswith("-"):
            try:
                [float(v) for v in value.split(",")]
            except ValueError:
                pass
            else:
                out.append(f"{arg}={value}")
                i += 2
                continue
        out.append(arg)
        i += 1
    return out


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog="grasp-calibrate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("image", type=Path, help="image of a checkerboard lying flat on the table")
    p.add_argument(
        "--board",
        required=True,
        type=_board,
        metavar="COLSxROWS",
        help="inner corners, e.g. 7x7",
    )
    p.add_argument(
        "--square-mm", required=True, type=_square_mm, metavar="S", help="side of one square, mm"
    )
    p.add_argument(
        "--origin",
        type=lambda s: _floats(s, 2),
        default=[0.0, 0.0],
        metavar="X,Y",
        help="table coordinates of the board's origin corner (the inner corner "
        "nearest the image's bottom-left), mm; default 0,0",
    )
    p.add_argument(
        "--camera",
        default="cam0",
        type=_name("camera"),
        help="camera name for the snippet (default cam0)",
    )
    p.add_argument(
        "--frame", default="table", type=_name("frame"), help="table frame name (default table)"
    )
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
        help="distortion coefficients of that lens, OpenCV order: 4, 5, 8, 12 or 14 "
        "(needs --camera-matrix)",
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


@quiet_when_stdout_closes
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``grasp-calibrate``; exit code 0 on success, 1 on failure, 2 on usage."""
    parser = build_parser()
    args = parser.parse_args(_joined_number_lists(sys.argv[1:] if argv is None else argv))
    k = None
    if args.camera_matrix is not None:
        fx, fy, cx, cy = args.camera_matrix
        k = [[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]
        try:
            lens_model(k, args.dist)
        except ConfigError as exc:
            if exc.where == "dist_coeffs":
                parser.error(
                    "argument --dist: expected 4, 5, 8, 12 or 14 coefficients, "
                    f"got {len(args.dist)}"
                )
            parser.error(f"argument --camera-matrix: FX and FY must be > 0, got {fx:g}, {fy:g}")
    elif args.dist is not None:
        parser.error("argument --dist: needs --camera-matrix")
    try:
        image = as_grey(read_image(args.image))
    except ImageFileError as exc:
        print(f"grasp-calibrate: {exc}", file=sys.stderr)
        return 1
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
    except CalibrationError as exc:
        print(f"grasp-calibrate: {exc}", file=sys.stderr)
        return 1
    except ConfigError as exc:  # the options are checked above: the fit itself is unusable
        print(
            f"grasp-calibrate: the fitted mapping is unusable ({exc.where}): {exc.problem}",
            file=sys.stderr,
        )
        return 1
    figures = {
        "corners": int(cal.corners_px.shape[0] * cal.corners_px.shape[1]),
        "rms_px": cal.rms_px,
        "max_px": cal.max_px,
        "rms_mm": cal.rms_mm,
        "px_per_mm_at_centre": cal.mapping.px_per_mm_at(cal.corners_px.reshape(-1, 2).mean(axis=0)),
    }
    if args.out is not None:
        try:
            args.out.write_text(text)
        except OSError as exc:
            print(
                f"grasp-calibrate: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr
            )
            return 1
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
