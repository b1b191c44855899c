"""Typed, validated configuration: the gripper model and the planner's tuning.

Both are frozen dataclasses checked in ``__post_init__``; an invalid field raises
:class:`~planner_core.errors.InvalidConfigError` naming the field, the value and the rule.
numpy scalars (``np.int64``, ``np.float32``, ``np.bool_``) are checked like Python values and
stored as them.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal, get_args

import numpy as np

from planner_core.errors import InvalidConfigError

SegmentationMethod = Literal["background", "local", "otsu"]
ClippedPartPolicy = Literal["error", "skip"]
# Largest PlannerConfig.top_k: enough alternatives for any cell, and a bound on the reply size.
MAX_TOP_K = 32
# Largest blur sigma: a kernel side is ~4 sigma, and a sigma from a request must not make
# one plan take minutes (1e4 took 110 s) or overflow OpenCV's kernel size (1e6, 1e308).
MAX_SIGMA_PX = 32.0
# Largest Gripper.max_opening_px: far wider than any grasp in a camera frame (the opening only
# bounds the contacts' distance, so it costs nothing; the bound keeps requests sane).
MAX_OPENING_PX = 32768.0
# Largest Gripper.finger_width_px and finger_thickness_px: a finger a sizeable part of the
# largest frames across. Larger fingers would be sampled ever more coarsely (see
# planner_core.collision.MAX_FINGER_SAMPLES) for no real gripper.
MAX_FINGER_PX = 1024.0


def _require(owner: str, name: str, value: object, ok: bool, requirement: str) -> None:
    """Raise :class:`InvalidConfigError` unless ``ok``."""
    if not ok:
        raise InvalidConfigError(owner, name, value, requirement)


def _is_bool(value: object) -> bool:
    """True for Python and numpy booleans."""
    return isinstance(value, bool | np.bool_)


def _is_real(value: object) -> bool:
    """True for real numbers that are not booleans (Python or numpy: a value computed with
    numpy, e.g. ``np.float32`` or ``np.int64``, is as good as a Python one)."""
    return isinstance(value, numbers.Real) and not _is_bool(value)


def _plain(obj: object, name: str, value: object) -> None:
    """Store a numpy scalar field as its Python value (int, float or bool), so that the
    config compares, hashes and serialises (JSON) like one built from Python values."""
    if type(value) in (int, float, bool):
        return
    if _is_bool(value):
        plain: object = bool(value)
    elif isinstance(value, numbers.Integral):
        plain = int(value)
    else:
        assert isinstance(value, numbers.Real)
        plain = float(value)
    object.__setattr__(obj, name, plain)


def _finite(
    owner: str, name: str, value: object, *, positive: bool = False, at_most: float = math.inf
) -> None:
    """Check a float field is a finite real number, >= 0 (> 0 if ``positive``) and at most
    ``at_most``."""
    _require(owner, name, value, _is_real(value), "must be a real number")
    assert isinstance(value, numbers.Real)
    try:
        number = float(value)
    except OverflowError:  # an integer beyond float range (10**400)
        number = math.inf
    _require(owner, name, value, math.isfinite(number), "must be finite")
    if positive:
        _require(owner, name, value, number > 0, "must be > 0")
    else:
        _require(owner, name, value, number >= 0, "must be >= 0")
    _require(owner, name, value, number <= at_most, f"must be at most {at_most:g}")


def _integer(owner: str, name: str, value: object, lo: int, hi: int) -> None:
    """Check an int field lies in [lo, hi]."""
    _require(
        owner,
        name,
        value,
        isinstance(value, numbers.Integral) and not _is_bool(value),
        "must be an int",
    )
    assert isinstance(value, numbers.Integral)
    _require(owner, name, value, lo <= int(value) <= hi, f"must be in [{lo}, {hi}]")


class _FromDict:
    """Mixin: build from a plain mapping of field names, refusing unknown keys."""

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Any:
        """Build an instance from ``data``; unknown keys raise :class:`InvalidConfigError`."""
        names = {f.name for f in fields(cls)}  # type: ignore[arg-type]
        for key in data:
            _require(
                cls.__name__,
                str(key),
                data[key],
                key in names,
                f"unknown field; valid: {', '.join(sorted(names))}",
            )
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of the fields."""
        return asdict(self)  # type: ignore[call-overload, no-any-return]


@dataclass(frozen=True)
class Gripper(_FromDict):
    """Parallel-jaw gripper model, in image pixels.

    Geometry (image frame, x = column, y = row): a grasp closes along the axis from contact ``p1``
    to contact ``p2``. Each finger is a rectangle ``finger_width_px`` across the grasp axis by
    ``finger_thickness_px`` along it. Its inner face (the jaw face) is centred on its contact and
    perpendicular to the axis, and the rectangle lies outside the jaw gap: finger 1 spans
    ``p1 - u*axis`` and finger 2 spans ``p2 + u*axis`` for ``u`` in ``[0, finger_thickness_px]``.

    Parameters
    ----------
    max_opening_px : float
        Largest jaw gap; contact pairs farther apart are rejected (reason ``"width"``). In
        (0, 32768] (:data:`MAX_OPENING_PX`). Default 220.
    finger_width_px : float
        Finger extent across the grasp axis, in (0, 1024] (:data:`MAX_FINGER_PX`). Default 24.
    finger_thickness_px : float
        Finger extent along the grasp axis, outward from the contact, in (0, 1024]. Default 10.
    """

    max_opening_px: float = 220.0
    finger_width_px: float = 24.0
    finger_thickness_px: float = 10.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _finite("Gripper", f.name, getattr(self, f.name), positive=True)
        # Upper bounds: a request's gripper must not make the finger check unbounded.
        for name, top in (
            ("max_opening_px", MAX_OPENING_PX),
            ("finger_width_px", MAX_FINGER_PX),
            ("finger_thickness_px", MAX_FINGER_PX),
        ):
            value = getattr(self, name)
            _require("Gripper", name, value, value <= top, f"must be <= {top:g}")
        for f in fields(self):
            _plain(self, f.name, getattr(self, f.name))


@dataclass(frozen=True)
class PlannerConfig(_FromDict):
    """Planner tuning. The defaults work for parts from ~40 px to ~400 px across.

    Cost (paper eq. 1): ``cost = a*curvature + b*parallelism + c*com_distance``, with curvature
    and parallelism in radians and com_distance in part radii, so the same weights serve parts of
    any size. The defaults make 1.0 a marginally stable grasp: curvature 0.5 rad alone, or a
    0.25 rad (14 deg) normal mismatch alone, or an axis one part radius off the centre of area
    alone. A grasp is acceptable when ``cost <= accept_cost``.

    Parameters
    ----------
    a_curvature : float
        Weight of the curvature feature (1/rad), >= 0. Default 2.0.
    b_parallelism : float
        Weight of the parallelism feature (1/rad), >= 0. Default 4.0.
    c_com_distance : float
        Weight of the centre-of-area distance (1/part radius), >= 0. Default 1.0.
    accept_cost : float
        Largest acceptable cost, > 0 (paper: 0.7). Default 0.7.
    max_level : int
        Deepest quadtree level examined, 1..10 (level L has up to 4**L windows). Default 5.
    early_stop : bool
        Return at the first level with an acceptable grasp (the paper's behaviour). With False
        every level up to ``max_level`` is scored and the cheapest grasp over all wins.
        Default True.
    segmentation : {"background", "local", "otsu"}
        Thresholding: ``"background"`` fits a smooth illumination surface to the background
        (robust to uneven light), classes pixels against it with Otsu and thresholds at the
        midpoint of the two class medians (where the edge is); ``"local"`` is an adaptive mean
        threshold over ``local_block_px``, for parts smaller than that block (larger ones lose
        their interior where a hole-filled outline does not close); ``"otsu"`` is one global
        Otsu threshold, a baseline that fails under uneven light. Polarity (bright or dark
        parts) is decided from the image border. Default ``"background"``.
    smoothing_sigma_px : float
        Gaussian blur before thresholding (noise suppression), 0..32 px; 0 disables.
        Default 1.0.
    normal_sigma_px : float
        Gaussian blur of the part mask from which the boundary orientation is taken,
        (0, 32] px. Default 2.0.
    min_contrast : float
        Smallest contrast (grey levels, >= 0) between parts and background for anything to
        count as a part; below it the image is taken as empty. It is measured on the
        low-resolution image the segmentation first looks at (block means, at most 48 px on
        the long side), so a part much smaller than a block is diluted there and needs more
        contrast than this. Default 15.
    local_block_px : int
        Neighbourhood side for ``segmentation="local"`` (odd, 3..4095). Default 101.
    background_degree : int
        Polynomial degree of the illumination surface for ``"background"`` (0..4). Default 2.
    min_part_area_px : int
        Connected components smaller than this (pixels, >= 1) are noise, not parts. They
        still block the fingers unless their bounding box is smaller too (a thin diagonal rod
        is in the way however few its pixels). Default 150.
    collision_tolerance_px : int
        Part pixels a finger rectangle may cover before it is a collision (the paper's "small
        number", absorbing quantisation at the contact), >= 0. Default 3.
    curvature_window_px : int
        Smallest side of the window whose orientation spread is the curvature feature; the
        window is otherwise the quadtree window size of the level, centred on the contact.
        3..4095 px. Default 7.
    on_clipped_part : {"error", "skip"}
        A part touching the image edge raises :class:`~planner_core.PartClippedError`
        (``"error"``) or is left out of the result (``"skip"``). Default ``"error"``.
    top_k : int
        Ranked alternatives per part, 1..32: ``Part.grasps`` holds up to ``top_k`` distinct
        acceptable grasps, best first (distinct: the fingers go to different places, see
        :class:`~planner_core.Part`). With early stopping the planner goes on to deeper levels
        until a part has ``top_k`` distinct grasps (or ``max_level``); 1 is the paper's single
        grasp. Default 1.
    """

    a_curvature: float = 2.0
    b_parallelism: float = 4.0
    c_com_distance: float = 1.0
    accept_cost: float = 0.7
    max_level: int = 5
    early_stop: bool = True
    segmentation: SegmentationMethod = "background"
    smoothing_sigma_px: float = 1.0
    normal_sigma_px: float = 2.0
    min_contrast: float = 15.0
    local_block_px: int = 101
    background_degree: int = 2
    min_part_area_px: int = 150
    collision_tolerance_px: int = 3
    curvature_window_px: int = 7
    on_clipped_part: ClippedPartPolicy = "error"
    top_k: int = 1

    def __post_init__(self) -> None:
        owner = "PlannerConfig"
        for name in ("a_curvature", "b_parallelism", "c_com_distance", "min_contrast"):
            _finite(owner, name, getattr(self, name))
        _finite(owner, "accept_cost", self.accept_cost, positive=True)
        _finite(owner, "smoothing_sigma_px", self.smoothing_sigma_px, at_most=MAX_SIGMA_PX)
        _finite(owner, "normal_sigma_px", self.normal_sigma_px, positive=True, at_most=MAX_SIGMA_PX)
        _integer(owner, "max_level", self.max_level, 1, 10)
        _require(
            owner,
            "early_stop",
            self.early_stop,
            _is_bool(self.early_stop),
            "must be a bool",
        )
        _require(
            owner,
            "segmentation",
            self.segmentation,
            self.segmentation in get_args(SegmentationMethod),
            f"must be one of {get_args(SegmentationMethod)}",
        )
        _integer(owner, "local_block_px", self.local_block_px, 3, 4095)
        _require(
            owner,
            "local_block_px",
            self.local_block_px,
            self.local_block_px % 2 == 1,
            "must be odd",
        )
        _integer(owner, "background_degree", self.background_degree, 0, 4)
        _integer(owner, "min_part_area_px", self.min_part_area_px, 1, 2**31 - 1)
        _integer(owner, "collision_tolerance_px", self.collision_tolerance_px, 0, 2**31 - 1)
        _integer(owner, "curvature_window_px", self.curvature_window_px, 3, 4095)
        _require(
            owner,
            "on_clipped_part",
            self.on_clipped_part,
            self.on_clipped_part in get_args(ClippedPartPolicy),
            f"must be one of {get_args(ClippedPartPolicy)}",
        )
        _integer(owner, "top_k", self.top_k, 1, MAX_TOP_K)
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, str):
                _plain(self, f.name, value)
