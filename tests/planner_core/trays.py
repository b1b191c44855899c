"""A scene several planner tests share."""

from __future__ import annotations

import numpy as np

from planner_core.scenes import make_part, render_scene


def three_part_tray() -> np.ndarray:
    """640x480 grey: a square, a U bracket and a circle of different sizes, noisy and blurred."""
    parts = [
        make_part("square", center_xy=(150, 130), size_px=120, angle_rad=0.3),
        make_part("u_shape", center_xy=(470, 140), size_px=170, angle_rad=-0.4),
        make_part("circle", center_xy=(170, 350), size_px=140),
    ]
    return np.asarray(render_scene(parts, noise_sigma=3.0, blur_sigma_px=1.0, seed=4).image)
