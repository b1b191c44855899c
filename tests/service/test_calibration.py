"""The table mapping and grasp-calibrate: real and synthetic boards, with known truth."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.board import CalibrationError, calibrate_board, parse_board
from service.calibrate_cli import main as calibrate_main
from service.calibration import TableMapping
from service.config import ServiceConfig
from service.errors import ConfigError
from service.tabletop import board_shader, overhead_camera, render

skimage_data = pytest.importorskip("skimage.data")
CHESSBOARD = Path(skimage_data.__file__).parent / "chessboard_GRAY.png"

COLS, ROWS, SQUARE_MM = 8, 6, 25.0
BOARD_CENTRE_MM = ((COLS - 1) * SQUARE_MM / 2, (ROWS - 1) * SQUARE_MM / 2)


def _homography_camera(quad_px: list[tuple[float, float]]) -> TableMapping:
    """A distortion-free camera that sees the board's outer square corners at ``quad_px``
    (bottom-left, bottom-right, top-right, top-left)."""
    s = SQUARE_MM
    board_mm = np.float32([[-s, -s], [COLS * s, -s], [COLS * s, ROWS * s], [-s, ROWS * s]])
    image_from_table = cv2.getPerspectiveTransform(board_mm, np.float32(quad_px))
    return TableMapping(np.linalg.inv(image_from_table))


def _max_errors(found: TableMapping, truth: TableMapping) -> tuple[float, float]:
    """Largest disagreement over the board's inner-corner area: (px, mm)."""
    gx, gy = np.meshgrid(
        np.linspace(0, (COLS - 1) * SQUARE_MM, 25), np.linspace(0, (ROWS - 1) * SQUARE_MM, 25)
    )
    mm = np.column_stack([gx.ravel(), gy.ravel()])
    px = truth.to_image(mm)
    err_px = np.linalg.norm(found.to_image(mm) - px, axis=1).max()
    err_mm = np.linalg.norm(found.to_table(px) - mm, axis=1).max()
    return float(err_px), float(err_mm)


def _degrade(seed: int) -> dict[str, float]:
    """Blur, noise and uneven light for a rendered board."""
    return {"blur_sigma_px": 1.2, "noise_sigma": 5.0, "light_gradient": 0.5, "seed": seed}


# -- the real board ------------------------------------------------------------------------


def test_chessboard_gray_gives_a_square_grid_with_its_origin_bottom_left(tmp_path: Path) -> None:
    out = tmp_path / "cam.toml"
    code = calibrate_main(
        [
            str(CHESSBOARD),
            "--board",
            "7x7",
            "--square-mm",
            "20",
            "--camera",
            "top",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    table = tomllib.loads(out.read_text())["cameras"]["top"]
    mapping = TableMapping.from_dict(table)
    # The snippet is a valid service configuration as it is.
    assert ServiceConfig.load(out).cameras["top"].frame == "table"
    cal = calibrate_board(
        cv2.imread(str(CHESSBOARD), cv2.IMREAD_GRAYSCALE), board=(7, 7), square_mm=20.0
    )
    assert cal.corners_px.shape == (7, 7, 2)
    assert cal.rms_px < 0.1
    # The snippet holds the same mapping.
    np.testing.assert_allclose(mapping.table_from_image, cal.mapping.table_from_image)
    # Origin: the corner nearest the image's bottom-left; X to the right, Y up the image.
    px = cal.corners_px
    assert px[0, 0, 0] < px[0, -1, 0]
    assert px[0, 0, 1] > px[-1, 0, 1]
    assert px[0, 0, 0] < 50
    assert px[0, 0, 1] > 150
    mm = mapping.to_table(px.reshape(-1, 2)).reshape(7, 7, 2)
    np.testing.assert_allclose(mm, cal.corners_mm, atol=0.1)
    steps = np.linalg.norm(np.diff(mm, axis=1), axis=-1)
    assert abs(float(steps.mean()) - 20.0) < 0.05


def test_cli_reports_a_missing_board(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((120, 160), 128, np.uint8))
    assert calibrate_main([str(blank), "--board", "7x7", "--square-mm", "20"]) == 1
    assert "no 7x7 checkerboard" in capsys.readouterr().err
    assert calibrate_main([str(tmp_path / "none.png"), "--board", "7x7", "--square-mm", "1"]) == 1


def test_cli_reports_a_file_that_is_not_an_image(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = tmp_path / "board.png"
    text.write_text("not an image")
    assert calibrate_main([str(text), "--board", "7x7", "--square-mm", "20"]) == 1
    assert capsys.readouterr().err.strip() == (
        f"grasp-calibrate: cannot read an image from {text}: not an image file OpenCV can decode"
    )


def test_cli_reports_a_missing_image_in_one_line(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """OpenCV printed its own warning first and the message said the file was no image (as
    grasp-plan did); both read images the same way now."""
    missing = tmp_path / "board.png"
    assert calibrate_main([str(missing), "--board", "7x7", "--square-mm", "20"]) == 1
    err = capfd.readouterr().err  # OpenCV's own warning went to the file descriptor
    assert err == f"grasp-calibrate: cannot read {missing}: No such file or directory\n"


@pytest.mark.parametrize("out", ["missing/cam0.toml", "."])
def test_cli_reports_an_output_it_cannot_write(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], out: str
) -> None:
    """A folder that does not exist, or a folder given as the file: exit 1, one line."""
    argv = [str(CHESSBOARD), "--board", "7x7", "--square-mm", "20", "--out", str(tmp_path / out)]
    assert calibrate_main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"grasp-calibrate: cannot write {tmp_path / out}: ")
    assert err.count("\n") == 1


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--board", "7"], "argument --board: board must look like COLSxROWS"),
        (["--board", "1x7"], "argument --board: a board needs at least 2x2 inner corners"),
        (["--square-mm", "0"], "argument --square-mm: expected a number of mm > 0, got '0'"),
        (["--square-mm", "nan"], "argument --square-mm: expected a number of mm > 0"),
        (["--origin", "nan,1"], "argument --origin: expected finite numbers"),
        (["--camera", "bad/name"], "argument --camera: invalid camera name 'bad/name'"),
        (["--frame", "a b"], "argument --frame: invalid frame name 'a b'"),
        (["--dist", "0,0,0,0"], "argument --dist: needs --camera-matrix"),
        (
            ["--camera-matrix", "800,800,100,100", "--dist", "0,0"],
            "argument --dist: expected 4, 5, 8, 12 or 14 coefficients, got 2",
        ),
        (
            ["--camera-matrix", "-800,800,100,100"],
            "argument --camera-matrix: FX and FY must be > 0, got -800, 800",
        ),
    ],
)
def test_cli_refuses_bad_options_with_exit_2(
    capsys: pytest.CaptureFixture[str], options: list[str], message: str
) -> None:
    """A bad option is a usage error (exit 2, the option named), found before any image is
    read: the image here does not even exist."""
    argv = ["missing.png", "--board", "7x7", "--square-mm", "20", *options]
    with pytest.raises(SystemExit) as info:
        calibrate_main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"grasp-calibrate: error: {message}" in err
    assert "Traceback" not in err


def test_cli_takes_negative_origin_and_distortion(tmp_path: Path) -> None:
    """``--origin -100,-50`` and ``--dist -0.25,...`` as written (argparse alone would take a
    value starting with a minus sign for an option)."""
    truth = overhead_camera(
        tilt_rad=(0.12, -0.08),
        yaw_rad=0.25,
        dist_coeffs=(-0.25, 0.08, 0.001, -0.001, 0.0),
        look_at_mm=BOARD_CENTRE_MM,
    )
    image = tmp_path / "board.png"
    cv2.imwrite(str(image), render(board_shader(COLS, ROWS, SQUARE_MM), truth, supersample=2))
    k = truth.camera_matrix
    assert k is not None
    out = tmp_path / "cam.toml"
    argv = [str(image), "--board", f"{COLS}x{ROWS}", "--square-mm", str(SQUARE_MM)]
    argv += ["--origin", "-100,-50", "--out", str(out)]
    argv += ["--camera-matrix", f"{k[0, 0]},{k[1, 1]},{k[0, 2]},{k[1, 2]}"]
    argv += ["--dist", "-0.25,0.08,0.001,-0.001,0"]
    assert calibrate_main(argv) == 0
    found = ServiceConfig.load(out).cameras["cam0"]
    assert found.dist_coeffs is not None
    np.testing.assert_allclose(found.dist_coeffs, [-0.25, 0.08, 0.001, -0.001, 0.0])
    mm = np.array([[0.0, 0.0], [175.0, 125.0]])
    np.testing.assert_allclose(found.to_table(truth.to_image(mm)), mm - [100.0, 50.0], atol=0.2)


def test_cli_known_scale_and_grasp_width(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A camera 500 mm straight above the board with f = 800 px sees 1.6 px/mm: the figure
    printed, and a grasp 80 mm wide on the table is 80 mm through the written snippet."""
    truth = overhead_camera(height_mm=500.0, focal_px=800.0, look_at_mm=BOARD_CENTRE_MM)
    image = tmp_path / "board.png"
    cv2.imwrite(str(image), render(board_shader(COLS, ROWS, SQUARE_MM), truth, supersample=3))
    out = tmp_path / "cam.toml"
    argv = [str(image), "--board", f"{COLS}x{ROWS}", "--square-mm", str(SQUARE_MM)]
    assert calibrate_main([*argv, "--out", str(out), "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    assert figures["corners"] == COLS * ROWS
    assert figures["px_per_mm_at_centre"] == pytest.approx(1.6, rel=1e-3)
    found = ServiceConfig.load(out).cameras["cam0"]
    centre = np.asarray(BOARD_CENTRE_MM)
    for angle in (0.3, 1.2, 2.5):
        half = 40.0 * np.array([math.cos(angle), math.sin(angle)])
        p1, p2 = truth.to_image([centre - half, centre + half])
        g = found.grasp_in_table({"p1": p1.tolist(), "p2": p2.tolist()})
        assert g["width_mm"] == pytest.approx(80.0, abs=0.05)
        assert g["angle_rad"] == pytest.approx(angle, abs=1e-3)
        np.testing.assert_allclose(g["center_mm"], centre, atol=0.05)


def test_calibrate_board_checks_the_lens_model_first() -> None:
    """A wrong count of distortion coefficients is a ConfigError naming it, not an OpenCV
    assertion (and it is found before the board is looked for)."""
    k = [[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]]
    with pytest.raises(ConfigError, match=r"dist_coeffs.*4, 5, 8, 12 or 14"):
        calibrate_board(
            np.zeros((50, 50), np.uint8),
            board=(7, 7),
            square_mm=20.0,
            camera_matrix=k,
            dist_coeffs=[0.1, 0.0, 0.0, 0.0, 0.0, 0.0],
        )


def test_parse_board() -> None:
    assert parse_board("7x5") == (7, 5)
    for bad in ("7", "7x", "1x5", "axb"):
        with pytest.raises(ValueError, match="board"):
            parse_board(bad)


# -- synthetic boards with known mappings --------------------------------------------------


@pytest.mark.parametrize(
    "quad_px",
    [
        [(140, 380), (500, 380), (500, 110), (140, 110)],  # square on, 1.8 px/mm
        [(110, 330), (470, 420), (540, 150), (180, 60)],  # turned ~14 deg
        [(160, 400), (520, 370), (470, 120), (200, 90)],  # perspective: tilted camera
    ],
)
def test_homography_recovered_from_a_warped_board(quad_px: list[tuple[float, float]]) -> None:
    truth = _homography_camera(quad_px)
    image = render(board_shader(COLS, ROWS, SQUARE_MM), truth, supersample=2, **_degrade(1))
    cal = calibrate_board(image, board=(COLS, ROWS), square_mm=SQUARE_MM)
    err_px, err_mm = _max_errors(cal.mapping, truth)
    assert err_px < 0.5, err_px
    assert err_mm < 0.2, err_mm


@pytest.mark.parametrize(
    ("tilt_rad", "yaw_rad", "dist"),
    [
        ((0.0, 0.0), 0.0, None),
        ((0.12, -0.08), 0.25, (-0.25, 0.08, 0.001, -0.001, 0.0)),
        ((-0.1, 0.15), -0.3, (0.12, -0.05, 0.0, 0.0, 0.0)),
    ],
)
def test_camera_model_pose_recovered(
    tilt_rad: tuple[float, float], yaw_rad: float, dist: tuple[float, ...] | None
) -> None:
    truth = overhead_camera(
        tilt_rad=tilt_rad, yaw_rad=yaw_rad, dist_coeffs=dist, look_at_mm=BOARD_CENTRE_MM
    )
    image = render(board_shader(COLS, ROWS, SQUARE_MM), truth, supersample=2, **_degrade(2))
    cal = calibrate_board(
        image,
        board=(COLS, ROWS),
        square_mm=SQUARE_MM,
        camera_matrix=truth.camera_matrix,
        dist_coeffs=truth.dist_coeffs,
    )
    err_px, err_mm = _max_errors(cal.mapping, truth)
    assert err_px < 0.5, err_px
    assert err_mm < 0.2, err_mm
    # Written back and read again, the configuration is the same mapping.
    again = TableMapping.from_dict(cal.mapping.to_dict())
    np.testing.assert_allclose(again.table_from_image, cal.mapping.table_from_image, rtol=1e-9)


def test_origin_shifts_the_table_coordinates() -> None:
    truth = _homography_camera([(140, 380), (500, 380), (500, 110), (140, 110)])
    image = render(board_shader(COLS, ROWS, SQUARE_MM), truth, supersample=2)
    a = calibrate_board(image, board=(COLS, ROWS), square_mm=SQUARE_MM)
    b = calibrate_board(image, board=(COLS, ROWS), square_mm=SQUARE_MM, origin_mm=(100.0, -50.0))
    p = a.corners_px.reshape(-1, 2)
    np.testing.assert_allclose(
        b.mapping.to_table(p) - a.mapping.to_table(p), [[100.0, -50.0]] * len(p), atol=1e-6
    )


# -- the mapping itself ----------------------------------------------------------------------


def test_lens_model_round_trips_and_scale_follows_perspective() -> None:
    m = overhead_camera(tilt_rad=(0.3, 0.0), dist_coeffs=(-0.2, 0.05, 0.0, 0.0, 0.0))
    rng = np.random.default_rng(0)
    px = rng.uniform((20, 20), (620, 460), (200, 2))
    np.testing.assert_allclose(m.to_image(m.to_table(px)), px, atol=1e-3)
    straight = overhead_camera(height_mm=500.0, focal_px=800.0)
    assert straight.px_per_mm_at((319.5, 239.5)) == pytest.approx(1.6, rel=1e-6)
    # Tilted about x: the image's top and bottom are at different distances.
    top, bottom = m.px_per_mm_at((320, 20)), m.px_per_mm_at((320, 460))
    assert abs(top - bottom) / min(top, bottom) > 0.1


def test_grasp_in_table_angle_is_about_the_table_normal() -> None:
    m = overhead_camera(height_mm=500.0, focal_px=800.0, look_at_mm=(0.0, 0.0))
    # Image right is table +X and image up is table +Y: a contact pair going up-right in the
    # image goes towards +X+Y on the table.
    g = m.grasp_in_table({"p1": [319.5, 239.5], "p2": [319.5 + 16.0, 239.5 - 16.0]})
    assert g["frame"] == "table"
    assert g["angle_rad"] == pytest.approx(math.pi / 4)
    assert g["width_mm"] == pytest.approx(math.hypot(10.0, 10.0))
    np.testing.assert_allclose(g["p1_mm"], [0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(g["center_mm"], [5.0, 5.0], atol=1e-9)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"table_from_image": [[1, 0, 0], [0, 1, 0]]}, "shape"),
        ({"table_from_image": [[1, 2, 0], [2, 4, 0], [0, 0, 1]]}, "singular"),
        ({"table_from_image": [[1, 0, 0], [0, 1, 0], [0, 0, float("nan")]]}, "finite"),
        ({"camera_matrix": [[800, 0, 320], [0, 800, 240], [0, 0, 1]]}, "either"),
        (
            {
                "camera_matrix": [[800, 0, 320], [0, 800, 240], [0, 0, 1]],
                "camera_from_table_rvec": [math.pi, 0, 0],
                "camera_from_table_tvec_mm": [0, 0, -500],
            },
            "below the table",
        ),
        (
            {
                "camera_matrix": [[-800, 0, 320], [0, 800, 240], [0, 0, 1]],
                "camera_from_table_rvec": [math.pi, 0, 0],
                "camera_from_table_tvec_mm": [0, 0, 500],
            },
            "fx, fy > 0",
        ),
        ({"table_from_image": [[1, 0, 0], [0, -1, 0], [0, 0, 1]], "frame": "a/b"}, "frame"),
        ({"table_from_image": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "left-handed"),
        # numpy reads true and "1" as numbers; a configuration must not
        (
            {"table_from_image": [[True, 0, 0], [0, -1, 0], [0, 0, 1]]},
            r"cameras\.cam0\.table_from_image.*numbers only, got true",
        ),
        (
            {"table_from_image": [["1", 0, 0], [0, -1, 0], [0, 0, 1]]},
            r"cameras\.cam0\.table_from_image.*numbers only, got \"1\"",
        ),
        (
            {"table_from_image": [[1, 0, 0], [0, -1, 0], [0, 0]]},
            r"table_from_image.*shape \(3, 3\) \(3 lists of 3 numbers\)",
        ),
        (
            {
                "camera_matrix": [[800, 0, 320], [0, 800, 240], [0, 0, 1]],
                "dist_coeffs": [[0, 0], [0, 0]],
                "camera_from_table_rvec": [math.pi, 0, 0],
                "camera_from_table_tvec_mm": [0, 0, 500],
            },
            r"cameras\.cam0\.dist_coeffs.*a list of numbers",
        ),
        (
            {
                "camera_matrix": [[800, 0, 320], [0, 800, 240], [0, 0, 1]],
                "camera_from_table_rvec": [math.pi, 0, 0],
                "camera_from_table_tvec_mm": [0, False, 500],
            },
            r"cameras\.cam0\.camera_from_table_tvec_mm.*numbers only",
        ),
        (
            # a quarter turn about x: the camera looks along the table (the pose's fault,
            # not a table_from_image given)
            {
                "camera_matrix": [[800, 0, 320], [0, 800, 240], [0, 0, 1]],
                "camera_from_table_rvec": [1.5708, 0, 0],
                "camera_from_table_tvec_mm": [0, 0, 500],
            },
            r"cameras\.cam0\.camera_from_table\).*edge-on",
        ),
        (
            {
                "camera_matrix": [[800, 0, 320], [0, 800, 240], [0, 0, 1]],
                "dist_coeffs": ["a", 0, 0, 0],
                "camera_from_table_rvec": [math.pi, 0, 0],
                "camera_from_table_tvec_mm": [0, 0, 500],
            },
            "dist_coeffs",
        ),
    ],
)
def test_bad_mappings_are_config_errors(table: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        TableMapping.from_dict(table, owner="cameras.cam0")


def test_calibrate_refuses_a_bad_square() -> None:
    with pytest.raises(CalibrationError, match="square_mm"):
        calibrate_board(np.zeros((50, 50), np.uint8), board=(7, 7), square_mm=0.0)


@pytest.mark.parametrize(
    ("toml", "match"),
    [
        ("[cameras.cam0]\ntable_from_image = [[1, 0], [0, 1]]\n", r"cameras\.cam0"),
        ("[cameras.cam0]\nframe = 'table'\n", "give either"),
        (
            "[cameras.cam0]\nbogus = 1\ntable_from_image = [[1,0,0],[0,-1,0],[0,0,1]]\n",
            r"cameras\.cam0.*unknown keys \['bogus'\]",
        ),
        ('[cameras."bad/name"]\ntable_from_image = [[1,0,0],[0,-1,0],[0,0,1]]\n', "camera name"),
        ("cameras = 3\n", "tables"),
        (
            "[cameras.cam0]\ntable_from_image = [[1,0,0],[0,-1,0],[0,0,true]]\n",
            r"cameras\.cam0\.table_from_image.*numbers only, got true",
        ),
    ],
)
def test_service_config_refuses_bad_camera_tables(tmp_path: Path, toml: str, match: str) -> None:
    path = tmp_path / "svc.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError, match=match):
        ServiceConfig.load(path)


def test_service_config_reports_its_cameras(tmp_path: Path) -> None:
    path = tmp_path / "svc.toml"
    path.write_text("[cameras.cam0]\ntable_from_image = [[2, 0, 0], [0, -2, 10], [0, 0, 1]]\n")
    cfg = ServiceConfig.load(path)
    d = cfg.to_dict()
    assert d["cameras"]["cam0"]["table_from_image"] == [[2, 0, 0], [0, -2, 10], [0, 0, 1]]
    np.testing.assert_allclose(cfg.cameras["cam0"].to_table([(1.0, 1.0)]), [[2.0, 8.0]])
