"""``grasp-plan``: the one-shot command line, run as a real process."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from planner_core import Reason
from planner_core.overlay import FINGER, GRASP, OUTLINE, REASON_COLOURS
from planner_core.scenes import demo_scene


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service.plan_cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


@pytest.fixture
def scene_png(tmp_path: Path) -> Path:
    path = tmp_path / "scene.png"
    assert cv2.imwrite(str(path), np.asarray(demo_scene("u_shape").image))
    return path


def test_json_and_overlay(scene_png: Path, tmp_path: Path) -> None:
    overlay = tmp_path / "sub" / "overlay.png"
    proc = _run(
        str(scene_png),
        "--json",
        "--overlay",
        str(overlay),
        "--max-level",
        "4",
        "--max-opening",
        "200",
        "--finger-width",
        "20",
        "--finger-thickness",
        "8",
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["status"] == "ok"
    assert result["grasp"]["width_px"] <= 200
    assert all(len(p["levels"]) <= 4 for p in result["parts"])
    img = cv2.imread(str(overlay))
    assert img is not None
    assert img.shape == (480, 640, 3)
    # Something was drawn in colour over the grey scene.
    b, g, r = (img[..., i].astype(int) for i in range(3))
    assert (np.abs(b - g) + np.abs(g - r) > 60).sum() > 500


def test_summary_text(scene_png: Path) -> None:
    proc = _run(str(scene_png))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("status: ok")
    assert "part #0" in proc.stdout


def test_bad_inputs_exit_2_with_a_message(tmp_path: Path) -> None:
    proc = _run(str(tmp_path / "missing.png"))
    assert proc.returncode == 2
    assert "cannot read" in proc.stderr
    bad = tmp_path / "garbage.png"
    bad.write_bytes(b"not a png")
    assert _run(str(bad)).returncode == 2
    clipped = tmp_path / "clipped.png"
    img = np.full((100, 100), 30, np.uint8)
    img[0:50, 20:60] = 220
    cv2.imwrite(str(clipped), img)
    proc = _run(str(clipped))
    assert proc.returncode == 2
    assert "clipped by the image edge" in proc.stderr
    assert "--on-clipped-part skip" in proc.stderr
    proc = _run(str(clipped), "--finger-width", "-3")
    assert proc.returncode == 2
    assert "finger_width_px" in proc.stderr


def test_a_part_on_the_edge_can_be_skipped(tmp_path: Path) -> None:
    scene = np.asarray(demo_scene("u_shape").image).copy()
    scene[0:60, 0:80] = scene.max()  # a bright part in the corner, touching two edges
    image = tmp_path / "edge.png"
    assert cv2.imwrite(str(image), scene)
    assert _run(str(image), "--json").returncode == 2
    proc = _run(str(image), "--json", "--on-clipped-part", "skip")
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["status"] == "ok"
    (part,) = result["parts"]  # the U alone
    x, y, w, h = part["bbox"]
    assert x > 0
    assert y > 0
    assert x + w < scene.shape[1]
    assert y + h < scene.shape[0]


@pytest.mark.parametrize(
    ("option", "target"),
    [("--overlay", "afile/x.png"), ("--overlay", "out.xyz"), ("--rrd", "afile/x.rrd")],
)
def test_an_output_that_cannot_be_written_is_exit_2_with_a_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], option: str, target: str
) -> None:
    """A parent that is a file, or an extension OpenCV cannot write, raised a traceback."""
    from service.plan_cli import main

    image = tmp_path / "u.png"
    cv2.imwrite(str(image), np.asarray(demo_scene("u_shape").image))
    (tmp_path / "afile").write_text("")
    assert main([str(image), option, str(tmp_path / target)]) == 2
    assert f"grasp-plan: cannot write {tmp_path / target}" in capsys.readouterr().err


def test_a_16_bit_image_keeps_its_levels(tmp_path: Path) -> None:
    """A 16-bit PNG was min-max stretched: noise 2 levels deep became full contrast (a
    PartClippedError for the whole frame), and a faint part a strong one."""
    from service.image_file import read_image

    rng = np.random.default_rng(7)
    noise = (1000 + rng.integers(0, 3, (120, 160))).astype(np.uint16)
    path = tmp_path / "noise16.png"
    cv2.imwrite(str(path), noise)
    image = read_image(path)
    assert image.dtype == np.uint8
    assert int(image.max()) - int(image.min()) <= 1  # 1000..1002 >> 8 is 3 everywhere
    scene = np.asarray(demo_scene("u_shape").image)
    wide = tmp_path / "u16.png"
    cv2.imwrite(str(wide), scene.astype(np.uint16) * 257)
    back = read_image(wide)
    np.testing.assert_array_equal(back, scene)  # x257 >> 8 is the 8-bit image again


def test_a_float_image_with_inf_or_nan_is_refused(tmp_path: Path) -> None:
    """Min-max stretching over inf made every pixel 0: "no_part", exit 0."""
    scene = np.asarray(demo_scene("square").image).astype(np.float32)
    fine = tmp_path / "fine.tiff"
    cv2.imwrite(str(fine), scene)
    assert _run(str(fine)).returncode == 0
    for value in (np.inf, np.nan):
        bad = scene.copy()
        bad[0, 0] = value
        path = tmp_path / f"bad-{value}.tiff"
        cv2.imwrite(str(path), bad)
        proc = _run(str(path))
        assert proc.returncode == 2
        assert proc.stderr == (
            f"grasp-plan: cannot plan on {path}: its floating-point pixels include inf or NaN\n"
        )


@pytest.mark.parametrize("kind", ["missing", "directory"])
def test_a_file_that_cannot_be_read_is_one_line_naming_the_os_error(
    tmp_path: Path, kind: str
) -> None:
    """OpenCV printed its own warning first, and the message did not say why."""
    path = tmp_path / "frame.png"
    if kind == "directory":
        path.mkdir()
    proc = _run(str(path))
    assert proc.returncode == 2
    why = os.strerror(errno.EISDIR if kind == "directory" else errno.ENOENT)
    assert proc.stderr == f"grasp-plan: cannot read {path}: {why}\n"
    assert proc.stdout == ""


def test_not_an_image_is_one_line_saying_so(tmp_path: Path) -> None:
    for name, data in (("empty.png", b""), ("notes.png", b"not a png")):
        path = tmp_path / name
        path.write_bytes(data)
        proc = _run(str(path))
        assert proc.returncode == 2
        assert proc.stderr == (
            f"grasp-plan: cannot read an image from {path}: not an image file OpenCV can decode\n"
        )


def test_no_part_and_no_grasp_exit_0(scene_png: Path, tmp_path: Path) -> None:
    empty = tmp_path / "empty.png"
    cv2.imwrite(str(empty), np.full((100, 100), 128, np.uint8))
    proc = _run(str(empty))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("status: no_part")
    proc = _run(str(scene_png), "--max-opening", "10")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("status: no_grasp")
    assert "part #0: no acceptable grasp" in proc.stdout


def test_the_overlay_shows_the_grasp_fingers_and_rejected_candidates(
    scene_png: Path, tmp_path: Path
) -> None:
    """What the README says the overlay shows: the chosen grasp's centre and axis (green), both
    finger rectangles (blue) outside the jaw gap, the outline (yellow); candidates wider than
    the opening in magenta."""
    overlay = tmp_path / "ok.png"
    proc = _run(str(scene_png), "--json", "--overlay", str(overlay))
    assert proc.returncode == 0, proc.stderr
    grasp = json.loads(proc.stdout)["grasp"]
    img = cv2.imread(str(overlay)).astype(int)

    def at(p: np.ndarray) -> np.ndarray:
        x, y = np.rint(p).astype(int)
        return np.asarray(img[y, x])

    p1, p2 = np.array(grasp["p1"]), np.array(grasp["p2"])
    axis = (p2 - p1) / np.linalg.norm(p2 - p1)
    assert tuple(at((p1 + p2) / 2)) == GRASP
    # The middle of each finger's outer face: thickness 10 px out from its contact.
    for contact, out in ((p1, -axis), (p2, axis)):
        assert np.abs(at(contact + 10 * out) - FINGER).sum() < 80
    assert (np.abs(img - OUTLINE).sum(axis=2) == 0).sum() > 300

    narrow = tmp_path / "narrow.png"
    proc = _run(str(scene_png), "--max-opening", "40", "--overlay", str(narrow))
    assert proc.returncode == 0, proc.stderr
    img = cv2.imread(str(narrow)).astype(int)
    assert (np.abs(img - REASON_COLOURS[Reason.WIDTH]).sum(axis=2) == 0).sum() > 200
    assert (np.abs(img - GRASP).sum(axis=2) == 0).sum() == 0  # no grasp drawn
