"""Calibrating a camera's table mapping from one image of a checkerboard lying on the table.

The board's inner corners are found with OpenCV (``findChessboardCornersSB``, falling back to
``findChessboardCorners`` + ``cornerSubPix``) and put in a fixed order, so the table frame does
not depend on which way round OpenCV walked the grid: the origin is the grid corner nearest the
image's bottom-left, X runs along the grid line towards the image's right, Y towards the image's
top (Z then points up to the camera). ``origin_mm`` shifts that corner's table coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from service.calibration import FloatArray, TableMapping, lens_model
from service.errors import GraspServiceError


class CalibrationError(GraspServiceError):
    """The board was not found, or the corners do not give a usable mapping."""


@dataclass(frozen=True, eq=False)
class BoardCalibration:
    """What :func:`calibrate_board` found.

    Attributes
    ----------
    mapping : TableMapping
    corners_px : numpy.ndarray
        (rows, cols, 2) float64 detected inner corners, px, in the canonical order.
    corners_mm : numpy.ndarray
        (rows, cols, 2) float64 their table coordinates, mm.
    rms_px, max_px : float
        Reprojection error of the corners through the mapping (table -> image), px.
    rms_mm : float
        The same error on the table (image -> table), mm.
    """

    mapping: TableMapping
    corners_px: FloatArray
    corners_mm: FloatArray
    rms_px: float
    max_px: float
    rms_mm: float


def parse_board(text: str) -> tuple[int, int]:
    """``"COLSxROWS"`` (inner corners, e.g. ``"7x7"``) -> (cols, rows); ValueError if bad."""
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise ValueError(f"board must look like COLSxROWS (inner corners), got {text!r}") from exc
    if cols < 2 or rows < 2:
        raise ValueError(f"a board needs at least 2x2 inner corners, got {text!r}")
    return cols, rows


def find_corners(image: NDArray[np.uint8], board: tuple[int, int]) -> FloatArray:
    """The board's inner corners, (rows, cols, 2) float64 px in the canonical order.

    Raises CalibrationError when no board of that size is found.
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    cols, rows = board
    ok, corners = cv2.findChessboardCornersSB(
        grey, (cols, rows), flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY
    )
    if not ok:
        ok, corners = cv2.findChessboardCorners(
            grey, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if ok:
            corners = cv2.cornerSubPix(
                grey,
                corners,
                (5, 5),
                (-1, -1),
                (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3),
            )
    if not ok:
        raise CalibrationError(
            f"no {cols}x{rows} checkerboard (inner corners) found in the "
            f"{grey.shape[1]}x{grey.shape[0]} image"
        )
    return _canonical(np.asarray(corners, np.float64).reshape(rows, cols, 2))


def _canonical(grid: FloatArray) -> FloatArray:
    """The grid turned so [0, 0] is nearest the image's bottom-left and rows run rightwards."""
    candidates = []
    for g in (grid, grid.transpose(1, 0, 2)):
        for flip_r in (False, True):
            for flip_c in (False, True):
                c = g[::-1] if flip_r else g
                c = c[:, ::-1] if flip_c else c
                candidates.append(c)
    # Nearest the bottom-left: smallest x - y (y grows downwards). Then the row direction
    # (X) must point right and the column direction (Y) up, as in a right-handed frame seen
    # from above.
    best = None
    for c in candidates:
        x_dir, y_dir = c[0, -1] - c[0, 0], c[-1, 0] - c[0, 0]
        right_handed = x_dir[0] * -y_dir[1] - (-x_dir[1]) * y_dir[0] > 0
        if not right_handed:
            continue
        key = (round(float(c[0, 0, 0] - c[0, 0, 1]), 6), -float(x_dir[0]))
        if best is None or key < best[0]:
            best = (key, c)
    assert best is not None
    return np.ascontiguousarray(best[1])


def calibrate_board(
    image: NDArray[np.uint8],
    *,
    board: tuple[int, int],
    square_mm: float,
    origin_mm: tuple[float, float] = (0.0, 0.0),
    camera_matrix: Any = None,
    dist_coeffs: Any = None,
    frame: str = "table",
) -> BoardCalibration:
    """The table mapping from one image of a checkerboard lying flat on the table.

    Parameters
    ----------
    image : numpy.ndarray
        HxW uint8 grey or HxWx3 uint8 BGR.
    board : (int, int)
        Inner corners (cols, rows).
    square_mm : float
        Side of one square, mm.
    origin_mm : (float, float)
        Table coordinates of the origin corner (see the module docstring), mm.
    camera_matrix, dist_coeffs : array-like, optional
        A known lens model (from a prior intrinsic calibration). With it, the table's pose is
        solved (``cv2.solvePnP``) and the mapping undistorts points; without it, a homography
        is fitted to the corners (then the lens must be distortion free).
    frame : str
        The table frame's name.

    Raises
    ------
    CalibrationError
        No board found, or a degenerate fit.
    ConfigError
        A bad ``camera_matrix``, ``dist_coeffs`` or ``frame`` (or a fit the mapping refuses).
    """
    if not (math.isfinite(square_mm) and square_mm > 0):
        raise CalibrationError(f"square_mm must be a positive number, got {square_mm!r}")
    # The lens model is checked first: OpenCV would fail on a bad one with its own assertion.
    lens = None if camera_matrix is None else lens_model(camera_matrix, dist_coeffs)
    if lens is None and dist_coeffs is not None:
        raise CalibrationError("dist_coeffs need camera_matrix")
    corners = find_corners(image, board)
    rows, cols = corners.shape[:2]
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    # Row index i goes up the board (Y), column index j along it (X).
    mm = np.stack([jj * square_mm + origin_mm[0], ii * square_mm + origin_mm[1]], axis=-1)
    mm = mm.astype(np.float64)
    px = corners.reshape(-1, 2)
    if lens is None:
        h, _ = cv2.findHomography(px, mm.reshape(-1, 2), 0)
        if h is None:
            raise CalibrationError("the corners do not determine a homography")
        mapping = TableMapping(np.asarray(h, np.float64), frame=frame)
    else:
        k, d = lens
        obj = np.column_stack([mm.reshape(-1, 2), np.zeros(len(px))])
        ok, rvec, tvec = cv2.solvePnP(obj, px, k, d, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise CalibrationError("solvePnP found no pose for the board")
        mapping = TableMapping.from_camera(
            k,
            dist_coeffs=d,
            camera_from_table_rvec=rvec.ravel(),
            camera_from_table_tvec_mm=tvec.ravel(),
            frame=frame,
        )
    err_px = np.linalg.norm(mapping.to_image(mm.reshape(-1, 2)) - px, axis=1)
    err_mm = np.linalg.norm(mapping.to_table(px) - mm.reshape(-1, 2), axis=1)
    return BoardCalibration(
        mapping=mapping,
        corners_px=corners,
        corners_mm=mm,
        rms_px=float(np.sqrt(np.mean(err_px**2))),
        max_px=float(err_px.max()),
        rms_mm=float(np.sqrt(np.mean(err_mm**2))),
    )
