"""A simulated camera over the table: scenes drawn in mm, rendered through a known camera
mapping (TableMapping). For the recordings (recordings/make_recordings.py) and the tests."""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np
from numpy.typing import NDArray

from service.calibration import TableMapping

# brightness in [0, 1] of table points (N, 2) mm
Shader = Callable[[NDArray[np.float64]], NDArray[np.float64]]


def render(
    shader: Shader,
    mapping: TableMapping,
    *,
    shape: tuple[int, int] = (480, 640),
    supersample: int = 3,
    blur_sigma_px: float = 0.0,
    noise_sigma: float = 0.0,
    light_gradient: float = 0.0,
    seed: int = 0,
) -> NDArray[np.uint8]:
    """An HxW uint8 image of the table as the camera sees it.

    Each pixel averages ``supersample**2`` sub-pixel samples, each mapped to the table through
    ``mapping`` (lens distortion included) and shaded there. ``light_gradient`` scales the light
    linearly from (1 - g) at the left to (1 + g/2) at the right edge.
    """
    h, w = shape
    n = supersample
    offsets = (np.arange(n) + 0.5) / n - 0.5
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    acc = np.zeros((h, w))
    for dy in offsets:
        for dx in offsets:
            pts = np.column_stack([(xs + dx).ravel(), (ys + dy).ravel()])
            acc += shader(mapping.to_table(pts)).reshape(h, w)
    img = acc / n**2 * 255.0
    if light_gradient:
        img *= (1.0 - light_gradient) + 1.5 * light_gradient * (xs / (w - 1))
    if blur_sigma_px:
        img = np.asarray(cv2.GaussianBlur(img, (0, 0), blur_sigma_px), dtype=np.float64)
    if noise_sigma:
        img += np.random.default_rng(seed).normal(0.0, noise_sigma, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def board_shader(cols: int, rows: int, square_mm: float) -> Shader:
    """A checkerboard whose inner corner (j, i) lies at (j, i) * square_mm, white margin of one
    square around it, on a grey table."""

    def shade(p: NDArray[np.float64]) -> NDArray[np.float64]:
        x, y = p[:, 0] / square_mm, p[:, 1] / square_mm
        inside = (x > -1) & (x < cols) & (y > -1) & (y < rows)
        margin = (x > -2) & (x < cols + 1) & (y > -2) & (y < rows + 1)
        dark = (np.floor(x) + np.floor(y)) % 2 == 0
        out = np.full(len(p), 0.55)
        out[margin] = 0.95
        out[inside & dark] = 0.08
        return out

    return shade


def rectangle_shader(
    center_mm: tuple[float, float], size_mm: tuple[float, float], angle_rad: float
) -> Shader:
    """A bright rectangle (length x width, its length along ``angle_rad``) on a dark table."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)

    def shade(p: NDArray[np.float64]) -> NDArray[np.float64]:
        d = p - np.asarray(center_mm)
        u = d[:, 0] * c + d[:, 1] * s
        v = -d[:, 0] * s + d[:, 1] * c
        inside = (np.abs(u) <= size_mm[0] / 2) & (np.abs(v) <= size_mm[1] / 2)
        return np.where(inside, 0.85, 0.15)

    return shade


def overhead_camera(
    *,
    height_mm: float = 500.0,
    tilt_rad: tuple[float, float] = (0.0, 0.0),
    yaw_rad: float = 0.0,
    look_at_mm: tuple[float, float] = (100.0, 75.0),
    focal_px: float = 800.0,
    dist_coeffs: tuple[float, ...] | None = None,
    shape: tuple[int, int] = (480, 640),
) -> TableMapping:
    """A camera ``height_mm`` over the table looking down at ``look_at_mm``, tilted by
    ``tilt_rad`` (about its x and y axes) and turned by ``yaw_rad`` about the table normal."""
    h, w = shape
    k = np.array([[focal_px, 0.0, w / 2 - 0.5], [0.0, focal_px, h / 2 - 0.5], [0.0, 0.0, 1.0]])
    # Looking straight down: camera x = table X, camera y = -table Y, camera z = -table Z.
    down = np.diag([1.0, -1.0, -1.0])
    rz, _ = cv2.Rodrigues(np.array([0.0, 0.0, yaw_rad]))
    rt, _ = cv2.Rodrigues(np.array([tilt_rad[0], tilt_rad[1], 0.0]))
    camera_from_table = rt @ down @ rz
    # The camera sits above look_at along the tilted optical axis, height_mm away.
    optical_axis_table = camera_from_table.T @ np.array([0.0, 0.0, 1.0])
    camera_in_table = np.array([look_at_mm[0], look_at_mm[1], 0.0]) - height_mm * optical_axis_table
    tvec = -camera_from_table @ camera_in_table
    rvec, _ = cv2.Rodrigues(camera_from_table)
    return TableMapping.from_camera(
        k,
        dist_coeffs=None if dist_coeffs is None else np.array(dist_coeffs),
        camera_from_table_rvec=rvec.ravel(),
        camera_from_table_tvec_mm=tvec,
    )


def disc_shader(center_mm: tuple[float, float], radius_mm: float) -> Shader:
    """A bright disc on a dark table."""

    def shade(p: NDArray[np.float64]) -> NDArray[np.float64]:
        inside = np.hypot(p[:, 0] - center_mm[0], p[:, 1] - center_mm[1]) <= radius_mm
        return np.where(inside, 0.85, 0.15)

    return shade


def union(*shaders: Shader) -> Shader:
    """Several bright parts on one dark table (the brightest shade wins)."""

    def shade(p: NDArray[np.float64]) -> NDArray[np.float64]:
        out: NDArray[np.float64] = np.max([s(p) for s in shaders], axis=0)
        return out

    return shade


def rectangle_boundary_distance_mm(
    points_mm: NDArray[np.float64],
    center_mm: tuple[float, float],
    size_mm: tuple[float, float],
    angle_rad: float,
) -> NDArray[np.float64]:
    """Distance of points (N, 2) mm to the outline of a :func:`rectangle_shader` part, mm."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    d = points_mm - np.asarray(center_mm)
    u = np.abs(d[:, 0] * c + d[:, 1] * s) - size_mm[0] / 2
    v = np.abs(-d[:, 0] * s + d[:, 1] * c) - size_mm[1] / 2
    outside = np.hypot(np.maximum(u, 0.0), np.maximum(v, 0.0))
    inside = np.minimum(np.maximum(u, v), 0.0)
    return np.asarray(np.abs(outside + inside), np.float64)
