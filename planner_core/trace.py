"""The trace observer: how the planner reports every level, candidate and choice.

Subclass :class:`TraceObserver` and override the events you need (all default to no-ops), then
pass an instance as ``plan_grasp(..., trace=observer)``. Events carry numpy arrays in image
pixel coordinates; treat them as read-only. Candidates come as one :class:`CandidateBatch` per
part and level (the per-candidate records are its rows, see :meth:`CandidateBatch.records`), so
tracing thousands of candidates stays cheap. The events hold the planner's compact arrays and
build their image-coordinate arrays (window boxes, full candidate rows) on first access: an
observer that pickles them to another process (the service's recorder) makes that process pay
for them. With ``trace=None`` no event is even built.

An observer that raises does not break planning: the exception is logged as a warning on the
``planner_core.trace`` logger and planning continues.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from planner_core.quadtree import Root, Windows

if TYPE_CHECKING:
    from planner_core.result import Grasp, PlanResult

_log = logging.getLogger("planner_core.trace")


class Reason(IntEnum):
    """What became of a candidate. Checked in this order; the first failing check is reported."""

    ACCEPTED = 0
    NO_OPPOSITE = 1  # no opposite contact: inward side unclear, part thinner than a pixel there,
    # no edge crossing found, or the exit is not on a boundary pixel
    WIDTH = 2  # the contacts are farther apart than the gripper's max opening
    COST = 3  # cost above accept_cost
    COLLISION = 4  # a finger rectangle covers part pixels

    @property
    def label(self) -> str:
        """Lower-case name, as used in JSON and logs."""
        return self.name.lower()


@dataclass(frozen=True)
class PartEvent:
    """A part was found and encoded.

    ``encoded`` is the paper's boundary image of this part alone (0 background, 255 interior,
    1..254 normal orientation) over a crop whose top-left pixel is at ``origin_xy`` in the image.
    """

    part_index: int
    bbox: tuple[int, int, int, int]
    centroid_xy: tuple[float, float]
    area_px: float
    encoded: NDArray[np.uint8]
    origin_xy: tuple[int, int]


@dataclass(frozen=True)
class KeptWindows:
    """The kept windows of one level of one part, as the planner has them: their row-major
    grid cell indices ``iy * 2^level + ix`` (distinct, sorted), the quadtree's root and the
    crop. :meth:`xyxy` turns them into boxes when asked, so that emitting a level costs the
    planner little."""

    level: int
    cells: NDArray[np.int64]
    root: Root
    crop_shape: tuple[int, int]
    origin_xy: tuple[int, int]

    def xyxy(self) -> NDArray[np.float64]:
        """(K, 4) float64 pixel-edge boxes of the distinct windows, row-major, image px."""
        w = Windows.of_cells(self.level, self.cells, root=self.root, shape=self.crop_shape)
        ox, oy = self.origin_xy
        boxes = np.stack([w.x0 + ox, w.y0 + oy, w.x1 + ox, w.y1 + oy], axis=1).astype(np.float64)
        return boxes - 0.5


@dataclass(frozen=True)
class LevelEvent:
    """A quadtree level of one part was expanded and scored.

    ``windows_xyxy`` is (K, 4) float64: the kept windows as pixel-edge boxes
    [x_min, y_min, x_max, y_max] in image coordinates, computed on first use (a recorder in
    another process pays for it there, not the planner). ``window_size_px`` is the side of the
    level's grid cells (the root's side over ``2**level``); the boxes are whole pixels, clipped to
    the part's crop, so a box can be up to a pixel larger than that or, at the crop's edge,
    smaller. ``candidates``, ``accepted`` and ``time_ms`` are those of
    the part's :class:`~planner_core.LevelStats` for the level.
    """

    part_index: int
    level: int
    windows: KeptWindows = field(repr=False)
    window_size_px: float
    candidates: int
    accepted: int
    time_ms: float

    @functools.cached_property
    def windows_xyxy(self) -> NDArray[np.float64]:
        """(K, 4) float64 boxes of the kept windows (see the class)."""
        return self.windows.xyxy()


@dataclass(frozen=True)
class Candidate:
    """One candidate grasp (a row of :class:`CandidateBatch`). NaN where not computed."""

    part_index: int
    level: int
    p1: tuple[float, float]
    p2: tuple[float, float]
    width_px: float
    curvature: float
    parallelism: float
    com_distance: float
    cost: float
    reason: Reason


@dataclass(frozen=True)
class ScoredCandidates:
    """One level's candidates of one part as the planner scored them, compact: the per-candidate
    values are kept only for the ``k`` candidates with an opposite point (at positions
    ``kept``). :class:`CandidateBatch` expands them into full (N,) arrays when asked.

    ``rays`` is (4, N): each first contact's boundary-pixel centre (x, y, crop px) and its unit
    inward normal (0 where unclear). ``values`` is (9, k) float64, rows :data:`VALUE_ROWS`:
    both contacts (crop px), the width and the features, the cost. ``reason`` is (k,) uint8;
    ``offset_xy`` moves crop to image coordinates. (Few arrays: the service pickles every
    level's to its recorder.)
    """

    VALUE_ROWS = (
        "p1_x",
        "p1_y",
        "p2_x",
        "p2_y",
        "width_px",
        "curvature",
        "parallelism",
        "com_distance",
        "cost",
    )

    n: int
    kept: NDArray[np.int64]
    rays: NDArray[np.float64]
    values: NDArray[np.float64]
    reason: NDArray[np.uint8]
    offset_xy: tuple[int, int]

    def row(self, name: str) -> NDArray[np.float64]:
        """(N,) values of row ``name`` at the kept candidates' positions, NaN elsewhere."""
        out = np.full(self.n, np.nan)
        out[self.kept] = self.values[self.VALUE_ROWS.index(name)]
        return out


@dataclass(frozen=True)
class CandidateBatch:
    """All candidates of one level of one part, as parallel (N,) arrays.

    ``p1`` and ``p2`` are (N, 2) float64 (x, y) image px; ``p2``, the width and the features are
    NaN where no opposite point was found (``p1`` is then half a pixel out from the boundary
    pixel, on it where the inward side is unclear). ``reason`` holds :class:`Reason` values
    (uint8). Each array is built from ``scored`` on first use.
    """

    part_index: int
    level: int
    scored: ScoredCandidates = field(repr=False)

    def __len__(self) -> int:
        return self.scored.n

    @functools.cached_property
    def p1(self) -> NDArray[np.float64]:
        """(N, 2) first contacts, image px."""
        s = self.scored
        p1 = (s.rays[:2] - 0.5 * s.rays[2:]).T
        p1[s.kept] = s.values[0:2].T
        return p1 + np.array(s.offset_xy, np.float64)

    @functools.cached_property
    def p2(self) -> NDArray[np.float64]:
        """(N, 2) opposite contacts, image px (NaN: none)."""
        s = self.scored
        p2: NDArray[np.float64] = np.full((s.n, 2), np.nan, np.float64)
        p2[s.kept] = s.values[2:4].T
        return p2 + np.array(s.offset_xy, np.float64)

    @functools.cached_property
    def width_px(self) -> NDArray[np.float64]:
        """(N,) contact distance, px."""
        return self.scored.row("width_px")

    @functools.cached_property
    def curvature(self) -> NDArray[np.float64]:
        """(N,) curvature feature."""
        return self.scored.row("curvature")

    @functools.cached_property
    def parallelism(self) -> NDArray[np.float64]:
        """(N,) parallelism feature, rad."""
        return self.scored.row("parallelism")

    @functools.cached_property
    def com_distance(self) -> NDArray[np.float64]:
        """(N,) distance of the axis from the centroid over the part's radius."""
        return self.scored.row("com_distance")

    @functools.cached_property
    def cost(self) -> NDArray[np.float64]:
        """(N,) cost."""
        return self.scored.row("cost")

    @functools.cached_property
    def reason(self) -> NDArray[np.uint8]:
        """(N,) :class:`Reason` of every candidate."""
        s = self.scored
        reason = np.full(s.n, Reason.NO_OPPOSITE, np.uint8)
        reason[s.kept] = s.reason
        return reason

    def records(self) -> Iterator[Candidate]:
        """The candidates one by one."""
        for i in range(len(self)):
            yield Candidate(
                self.part_index,
                self.level,
                (float(self.p1[i, 0]), float(self.p1[i, 1])),
                (float(self.p2[i, 0]), float(self.p2[i, 1])),
                float(self.width_px[i]),
                float(self.curvature[i]),
                float(self.parallelism[i]),
                float(self.com_distance[i]),
                float(self.cost[i]),
                Reason(int(self.reason[i])),
            )


@dataclass(frozen=True)
class ChoiceEvent:
    """The planner settled on a part's grasp (None: nothing acceptable through ``level``).

    ``grasps`` are the part's ranked alternatives (``Part.grasps``), best first.
    """

    part_index: int
    grasp: Grasp | None
    level: int
    grasps: tuple[Grasp, ...] = ()


class TraceObserver:
    """Receives the planner's events; override what you need. Every method defaults to a no-op."""

    def on_part(self, event: PartEvent) -> None:
        """A part was segmented and encoded."""

    def on_level(self, event: LevelEvent) -> None:
        """A level of a part was expanded and scored (called before its candidates)."""

    def on_candidates(self, batch: CandidateBatch) -> None:
        """The scored candidates of a level of a part."""

    def on_choice(self, event: ChoiceEvent) -> None:
        """A part's grasp was chosen (or none was)."""

    def on_result(self, result: PlanResult) -> None:
        """The final result, just before :func:`~planner_core.plan_grasp` returns it."""


def emit(observer: TraceObserver, method: str, event: object) -> None:
    """Call ``observer.<method>(event)``; an exception there is logged, never raised."""
    try:
        getattr(observer, method)(event)
    except Exception:
        _log.warning(
            "trace observer %s.%s failed; planning continues",
            type(observer).__name__,
            method,
            exc_info=True,
        )


class TraceRecorder(TraceObserver):
    """An observer that keeps every event in lists, e.g. for drawing an overlay or for tests."""

    def __init__(self) -> None:
        self.parts: list[PartEvent] = []
        self.levels: list[LevelEvent] = []
        self.candidates: list[CandidateBatch] = []
        self.choices: list[ChoiceEvent] = []
        self.results: list[PlanResult] = []

    def on_part(self, event: PartEvent) -> None:
        """Keep it."""
        self.parts.append(event)

    def on_level(self, event: LevelEvent) -> None:
        """Keep it."""
        self.levels.append(event)

    def on_candidates(self, batch: CandidateBatch) -> None:
        """Keep it."""
        self.candidates.append(batch)

    def on_choice(self, event: ChoiceEvent) -> None:
        """Keep it."""
        self.choices.append(event)

    def on_result(self, result: PlanResult) -> None:
        """Keep it."""
        self.results.append(result)
