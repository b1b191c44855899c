"""Planner results: frozen dataclasses with a plain JSON-able ``to_dict()`` (the wire format)."""

from __future__ import annotations

from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

Status = Literal["ok", "no_grasp", "no_part"]
Point = tuple[float, float]


TIMING_KEYS = frozenset({"timing_ms", "time_ms"})


def strip_timing(obj: Any) -> Any:
    """A copy of a result dict (or any JSON value) without its timing fields.

    Everything else in a result is deterministic, so two plans of the same frame and request
    compare equal after this.
    """
    if isinstance(obj, dict):
        return {k: strip_timing(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [strip_timing(v) for v in obj]
    return obj


def _pt(p: Point) -> list[float]:
    """A point as a JSON list [x, y]."""
    return [float(p[0]), float(p[1])]


@dataclass(frozen=True)
class GraspFeatures:
    """The three features of the cost (paper eq. 1).

    Attributes
    ----------
    curvature : float
        Mean orientation spread at the two contacts, rad.
    parallelism : float
        Axial difference of the two contact normals, rad in [0, pi/2].
    com_distance : float
        Distance from the centre of area to the grasp axis, in part radii (sqrt(area/pi)).
    """

    curvature: float
    parallelism: float
    com_distance: float

    def to_dict(self) -> dict[str, float]:
        """JSON-able dict."""
        return {
            "curvature": float(self.curvature),
            "parallelism": float(self.parallelism),
            "com_distance": float(self.com_distance),
        }


@dataclass(frozen=True)
class Grasp:
    """A parallel-jaw grasp in image pixels (x = column, y = row, origin at the top-left pixel's
    centre).

    Attributes
    ----------
    p1 : tuple of float
        First contact (x, y): where the jaw face of finger 1 touches the part's boundary: the
        sampled midline pixel's centre moved back along the inward normal to where that line
        crosses the part's pixel edge (located to 1/32 px; typically 0.5-1.6 px from the
        centre, depending on the normal's direction).
    p2 : tuple of float
        Opposite contact (x, y), the first exit of the inward normal ray from p1.
    center : tuple of float
        Midpoint of p1 and p2: where the gripper's centre goes.
    angle_rad : float
        Direction of the closing axis p1 -> p2, from +x towards +y, mod pi, in [0, pi).
    width_px : float
        |p2 - p1|: the jaw gap at contact.
    cost : float
        Paper eq. (1) value; lower is better, acceptable at or below ``accept_cost``.
    features : GraspFeatures
    level : int
        Quadtree level at which the grasp was found.
    part_index : int
        Index of the part gripped (see :class:`Part`).
    """

    p1: Point
    p2: Point
    center: Point
    angle_rad: float
    width_px: float
    cost: float
    features: GraspFeatures
    level: int
    part_index: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (points as [x, y])."""
        return {
            "p1": _pt(self.p1),
            "p2": _pt(self.p2),
            "center": _pt(self.center),
            "angle_rad": float(self.angle_rad),
            "width_px": float(self.width_px),
            "cost": float(self.cost),
            "level": int(self.level),
            "part_index": int(self.part_index),
            "features": self.features.to_dict(),
        }


@dataclass(frozen=True)
class LevelStats:
    """What one quadtree level did.

    Attributes
    ----------
    level : int
    windows : int
        Windows kept (those containing boundary).
    candidates : int
        First contacts examined (midline boundary pixels not seen at a shallower level).
    accepted : int
        Candidates with a valid opposite point, within the opening, at or below the accepted
        cost, and collision free.
    time_ms : float
        The level's share, milliseconds, of the wall time of the scoring batch it was scored
        in (with early stopping, levels are scored together until a batch holds some thirty
        candidates whose cost bound does not rule them out, or two levels at a time for a
        trace observer, which gets every candidate scored; without early stopping, all at
        once; the batch's time is shared out by candidate count, and the first batch's
        includes the part's encoding and tables).
    """

    level: int
    windows: int
    candidates: int
    accepted: int
    time_ms: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict."""
        return {
            "level": self.level,
            "windows": self.windows,
            "candidates": self.candidates,
            "accepted": self.accepted,
            "time_ms": float(self.time_ms),
        }


@dataclass(frozen=True)
class Part:
    """One part found in the image (holes filled).

    Attributes
    ----------
    index : int
        Stable index: raster order of the bounding box's top-left corner, counting the parts
        reported (a clipped part skipped with ``on_clipped_part="skip"`` takes no index).
    centroid : tuple of float
        Centre of area (x, y), px.
    area_px : float
        Pixel count of the filled part.
    bbox : tuple of int
        (x, y, w, h), px.
    grasp : Grasp or None
        Best grasp of this part, None if none is acceptable through ``max_level``; always
        ``grasps[0]`` when there is one.
    levels : tuple of LevelStats
        The levels examined for this part.
    grasps : tuple of Grasp
        Up to ``PlannerConfig.top_k`` distinct acceptable grasps, by increasing cost (ties in
        candidate order: level, then sampling order). Two grasps are distinct when their
        fingers go to different places: under the better matching of their contacts
        (``p1``-``p1`` and ``p2``-``p2``, or crosswise), the larger of the two contact
        displacements is at least ``Gripper.finger_width_px``. Chosen greedily: each grasp is
        the cheapest remaining candidate distinct from every grasp chosen before it. Fewer
        than ``top_k`` when the part has fewer distinct acceptable grasps within the levels
        examined. With ``top_k == 1`` it is ``(grasp,)``, or ``()`` without a grasp.
    top_k : int
        The ``PlannerConfig.top_k`` the part was planned with. ``to_dict()`` has ``"grasps"``
        only when it is above 1, so that a default plan's dict (the wire format) is unchanged.
    """

    index: int
    centroid: Point
    area_px: float
    bbox: tuple[int, int, int, int]
    grasp: Grasp | None
    levels: tuple[LevelStats, ...]
    grasps: tuple[Grasp, ...] = ()
    top_k: int = 1

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict; ``"grasps"`` (the ranked alternatives) only when ``top_k > 1``."""
        out: dict[str, Any] = {
            "index": self.index,
            "centroid": _pt(self.centroid),
            "area_px": float(self.area_px),
            "bbox": [int(v) for v in self.bbox],
            "grasp": None if self.grasp is None else self.grasp.to_dict(),
        }
        if self.top_k > 1:
            out["grasps"] = [g.to_dict() for g in self.grasps]
        out["levels"] = [s.to_dict() for s in self.levels]
        return out


def sum_levels(parts: Iterable[Part]) -> tuple[LevelStats, ...]:
    """Per-level sums over parts (windows, candidates, accepted and time), by level.

    Parameters
    ----------
    parts : iterable of Part

    Returns
    -------
    tuple of LevelStats
        One per level any part examined, in increasing level order: what
        :attr:`PlanResult.levels` holds.
    """
    out: dict[int, list[float]] = {}
    for part in parts:
        for s in part.levels:
            acc = out.setdefault(s.level, [0, 0, 0, 0.0])
            acc[0] += s.windows
            acc[1] += s.candidates
            acc[2] += s.accepted
            acc[3] += s.time_ms
    return tuple(
        LevelStats(lv, int(a[0]), int(a[1]), int(a[2]), a[3]) for lv, a in sorted(out.items())
    )


def plan_status(parts: Sequence[Part]) -> Status:
    """The :attr:`PlanResult.status` of parts ordered best first (as :attr:`PlanResult.parts`):
    ``"no_part"`` without parts, ``"ok"`` when the first has a grasp (parts with a grasp come
    first), else ``"no_grasp"``."""
    if not parts:
        return "no_part"
    return "ok" if parts[0].grasp is not None else "no_grasp"


@dataclass(frozen=True)
class Timing:
    """Where the time went, milliseconds."""

    segment_ms: float
    search_ms: float
    total_ms: float

    def to_dict(self) -> dict[str, float]:
        """JSON-able dict keyed ``segment``, ``search``, ``total`` (values in ms)."""
        return {"segment": self.segment_ms, "search": self.search_ms, "total": self.total_ms}


@dataclass(frozen=True)
class PlanResult:
    """What :func:`~planner_core.plan_grasp` returns.

    Attributes
    ----------
    status : {"ok", "no_grasp", "no_part"}
        ``"ok"`` when some part has a grasp; ``"no_grasp"`` when parts were found but none has an
        acceptable grasp; ``"no_part"`` when segmentation found no part.
    grasp : Grasp or None
        The best grasp over all parts (that of ``parts[0]``).
    parts : tuple of Part
        All parts, best first: parts with a grasp by increasing cost, then the rest by index.
    levels : tuple of LevelStats
        Per level, the sums over parts (time included).
    timing : Timing
    """

    status: Status
    grasp: Grasp | None
    parts: tuple[Part, ...]
    levels: tuple[LevelStats, ...]
    timing: Timing

    def part(self, index: int) -> Part:
        """The part with this stable ``index``; KeyError if there is none."""
        for p in self.parts:
            if p.index == index:
                return p
        raise KeyError(f"no part with index {index}; have {sorted(p.index for p in self.parts)}")

    def restricted_to(self, indices: Collection[int]) -> PlanResult:
        """The result with only the parts whose stable ``index`` is in ``indices``.

        The kept parts stay in their order (best first); ``grasp`` is the first kept part's,
        ``levels`` their sums (:func:`sum_levels`) and ``status`` what :func:`plan_status`
        gives for them (``"no_part"`` when none is kept), as if the planner had found only
        them; ``timing`` is unchanged (the plan's cost). Indices of no part are ignored.

        Parameters
        ----------
        indices : collection of int
            Stable part indices (:attr:`Part.index`).

        Returns
        -------
        PlanResult
        """
        kept = tuple(p for p in self.parts if p.index in indices)
        return PlanResult(
            status=plan_status(kept),
            grasp=kept[0].grasp if kept else None,
            parts=kept,
            levels=sum_levels(kept),
            timing=self.timing,
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict: status, grasp, parts, levels and timing_ms."""
        return {
            "status": self.status,
            "grasp": None if self.grasp is None else self.grasp.to_dict(),
            "parts": [p.to_dict() for p in self.parts],
            "levels": [s.to_dict() for s in self.levels],
            "timing_ms": self.timing.to_dict(),
        }
