"""``plan_grasp``: segmentation, encoding, quadtree levels, scoring and early stopping."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from planner_core.collision import ObstacleMap, finger_hits_at
from planner_core.config import Gripper, PlannerConfig
from planner_core.encoding import BACKGROUND, INTERIOR, code_to_theta, encode_part
from planner_core.errors import InvalidConfigError
from planner_core.features import (
    NORMAL_HALF_PX,
    OrientationTables,
    axial_difference,
    axis_offset,
    cost,
    mean_orientation,
    spread_of,
)
from planner_core.image import as_grey
from planner_core.opposite import EDGE_RESOLUTION_PX, InsideMap, inward_sign, opposite_contacts
from planner_core.quadtree import IntArray, Root, distinct_cells
from planner_core.ranking import distinct_best
from planner_core.result import (
    Grasp,
    GraspFeatures,
    LevelStats,
    Part,
    PlanResult,
    Point,
    Timing,
    plan_status,
    sum_levels,
)
from planner_core.sampling import LevelPlan, level_plan
from planner_core.segmentation import PartRegion, segment
from planner_core.trace import (
    CandidateBatch,
    ChoiceEvent,
    KeptWindows,
    LevelEvent,
    PartEvent,
    Reason,
    ScoredCandidates,
    TraceObserver,
    emit,
)

FloatArray = NDArray[np.float64]

# Candidates worth scoring that a batch of levels holds at least (see _Candidates.batch_end).
_MIN_BATCH = 30
# Slack on the cost bound (see _Candidates.of): it and the cost take the axis offset from
# different points of the same line, which differ in the last bits: by a few ulps of the
# part's reach, in part radii; times the weight of that term.
_BOUND_SLACK = 1e-9
# Opposite points closer than this along the ray mean a sliver thinner than a pixel.
_MIN_THICKNESS_PX = 1.0
# 16 unit directions over a half turn, for the part's extent (see _reach_px).
_DIRECTIONS = np.array([np.cos(np.arange(16) * math.pi / 16), np.sin(np.arange(16) * math.pi / 16)])
# Reasons as uint8 scalars: numpy converts an IntEnum member slowly (~10 us per array call).
_ACCEPTED, _WIDTH, _COST, _COLLISION = (
    np.uint8(r) for r in (Reason.ACCEPTED, Reason.WIDTH, Reason.COST, Reason.COLLISION)
)
# The defaults, validated once (both are frozen).
_DEFAULT_GRIPPER = Gripper()
_DEFAULT_CONFIG = PlannerConfig()


@dataclass(frozen=True)
class _PartContext:
    """Everything one part's levels look up, built once per part (crop coordinates)."""

    region: PartRegion
    encoded: NDArray[np.uint8]
    inside: InsideMap
    tables: OrientationTables
    origin: tuple[int, int]
    root: Root
    centroid: tuple[float, float]
    radius_px: float
    max_t_px: float
    plan: LevelPlan
    # Per boundary pixel (BoundaryImage order): its column and row; the same as floats with
    # the unit inward normal (rows x, y, nx, ny; the normal is 0 where the inward side is
    # unclear); and whether it is clear.
    xy: IntArray
    rays: FloatArray
    clear: NDArray[np.bool_]


@dataclass(frozen=True)
class _Scored:
    """Scored candidates of a batch (crop coordinates), compact: the per-candidate values are
    kept only for the ``k`` candidates with an opposite point, at batch positions ``f``."""

    n: int
    idx: IntArray  # (n,) boundary-pixel index of every candidate
    f: IntArray  # (k,) positions, increasing
    p1: FloatArray  # (2, k) rows x, y
    p2: FloatArray  # (2, k)
    u: FloatArray  # (2, k) unit axis direction p1 -> p2
    width: FloatArray
    curvature: FloatArray
    parallelism: FloatArray
    com_distance: FloatArray
    cost: FloatArray
    reason_f: NDArray[np.uint8]  # (k,)

    def rows(self, a: int, b: int) -> _Scored:
        """Candidates ``a:b`` of the batch (one level), positions renumbered from 0."""
        lo, hi = np.searchsorted(self.f, [a, b])
        return _Scored(
            b - a,
            self.idx[a:b],
            self.f[lo:hi] - a,
            self.p1[:, lo:hi],
            self.p2[:, lo:hi],
            self.u[:, lo:hi],
            self.width[lo:hi],
            self.curvature[lo:hi],
            self.parallelism[lo:hi],
            self.com_distance[lo:hi],
            self.cost[lo:hi],
            self.reason_f[lo:hi],
        )


@dataclass(frozen=True)
class _Candidates:
    """A part's first contacts (all levels, in level-plan order) as the scoring takes them:
    each one's curvature-window half side, and whether it is worth scoring (``work``).
    Without an observer, also each one's orientation spread in that window (``spread1``: its
    cost bound needs it); with one, each batch takes its own (see :meth:`spread`)."""

    starts: IntArray  # the level plan's
    half: IntArray
    spread1: FloatArray | None
    work: NDArray[np.bool_]
    # work_before[i]: candidates worth scoring among the first i.
    work_before: IntArray

    @staticmethod
    def of(ctx: _PartContext, config: PlannerConfig, *, every: bool) -> _Candidates:
        """Worth scoring: a clear inward side, and unless ``every`` (an observer, told why each
        candidate failed, needs them all) a cost bound within ``accept_cost``. The bound is
        what the first contact alone gives: its half of the curvature term and the axis's
        offset from the centre (taken from the first contact, on the same line as p1: the
        slack covers the last bits). The opposite contact only adds to the cost, so a
        candidate left out would be rejected for its cost (or earlier), and the grasps found
        are the same."""
        starts, idx = ctx.plan.starts, ctx.plan.order
        halves = [
            max(round(ctx.root.side / (1 << lv)), config.curvature_window_px) // 2
            for lv in range(1, config.max_level + 1)
        ]
        half = np.repeat(np.array(halves, np.int64), starts[2:] - starts[1:-1])
        work = ctx.clear[idx]
        spread1 = None
        if not every:
            xy = ctx.xy[:, idx]
            spread1 = spread_of(ctx.tables.box_moments(xy[0], xy[1], half=half))
            x, y, ux, uy = ctx.rays[:, idx]
            com = axis_offset(x, y, ux, uy, ctx.centroid) / ctx.radius_px
            floor = config.a_curvature * (0.5 * spread1) + config.c_com_distance * com
            slack = _BOUND_SLACK * (1.0 + config.c_com_distance * ctx.max_t_px / ctx.radius_px)
            work &= floor <= config.accept_cost + slack
        work_before = np.zeros(idx.size + 1, np.int64)
        np.cumsum(work, out=work_before[1:])
        return _Candidates(starts, half, spread1, work, work_before)

    def spread(self, ctx: _PartContext, a: int, b: int) -> FloatArray:
        """The orientation spread in the curvature windows of candidates ``a:b``."""
        if self.spread1 is not None:
            return self.spread1[a:b]
        idx = ctx.plan.order[a:b]
        return spread_of(
            ctx.tables.box_moments(ctx.xy[0, idx], ctx.xy[1, idx], half=self.half[a:b])
        )

    def batch_end(self, first: int, config: PlannerConfig) -> int:
        """The last level scored together with level ``first``. With early stopping: two
        levels at a time when every candidate is searched (for an observer), else levels are
        added until the batch holds ``_MIN_BATCH`` candidates worth scoring (a call costs as
        much as some fifty candidates do, and on concave parts the first levels may have
        none). Early stopping still returns exactly the first level's best grasp. Without
        early stopping, every level at once."""
        if not config.early_stop:
            return config.max_level
        if self.spread1 is None:
            return min(first + 1, config.max_level)
        starts = self.starts
        base = self.work_before[starts[first]]
        last = first
        while last < config.max_level and self.work_before[starts[last + 1]] - base < _MIN_BATCH:
            last += 1
        return last


# Boundary codes (1..254) are where an opposite normal can be read.
_IS_BOUNDARY = np.ones(256, bool)
_IS_BOUNDARY[BACKGROUND] = _IS_BOUNDARY[INTERIOR] = False
# The unit normal (mod pi) of every code, 0 for background and interior.
_CODE_COS = np.nan_to_num(np.cos(code_to_theta(np.arange(256, dtype=np.uint8))))
_CODE_SIN = np.nan_to_num(np.sin(code_to_theta(np.arange(256, dtype=np.uint8))))


def _score(
    ctx: _PartContext,
    idx: IntArray,
    c: IntArray,
    half: IntArray,
    spread1: FloatArray,
    obstacles: ObstacleMap,
    gripper: Gripper,
    config: PlannerConfig,
) -> _Scored:
    """Opposite points, features, cost, opening and collision checks for a batch of candidates.

    ``idx`` are boundary-pixel indices (the first contacts, in order); ``c`` the positions in
    it of those to score (increasing; the others count as without an opposite point, see
    :class:`_Candidates`); ``half`` is each candidate's curvature-window half side (px), which
    depends on its level, and ``spread1`` the orientation spread in that window at its first
    contact.
    """
    # Work on the candidates ``c``, then on those with an opposite point ("f"), in compact
    # (2, m) arrays of x and y rows.
    bc = idx[c]
    rays = ctx.rays[:, bc]
    o, u = rays[:2], rays[2:]
    t1, t_exit, t2 = opposite_contacts(ctx.inside, o, u, max_t_px=ctx.max_t_px)
    ok = (t_exit > _MIN_THICKNESS_PX) & (t_exit < np.inf) & (t1 >= 0)
    # The pixel just inside the edge crossing is the last one the axis passes through before
    # leaving the part, so a boundary pixel (an 8-neighbour of the outside one after it): its
    # code is the opposite normal.
    q = np.rint(o + np.where(ok, t2 - EDGE_RESOLUTION_PX / 2, 0.0) * u).astype(np.int64)
    ok &= _IS_BOUNDARY[ctx.encoded.ravel()[q[1] * ctx.encoded.shape[1] + q[0]]]
    g = ok.nonzero()[0]
    f = c[g]
    k = f.size
    o, u, t1, t2, q = o[:, g], u[:, g], t1[g], t2[g], q[:, g]
    # Contacts sit on the part's pixel edge, behind the first contact and beyond the opposite.
    p1 = o - t1 * u
    p2 = o + t2 * u
    # Box moments: the opposite contact's curvature window, then the normal's 7x7 box at both.
    centres = np.concatenate([q, ctx.xy[:, bc[g]], q], axis=1)
    box = ctx.tables.box_moments(
        centres[0], centres[1], half=np.concatenate([half[f], np.full(2 * k, NORMAL_HALF_PX)])
    )
    curvature = 0.5 * (spread1[f] + spread_of(box[:k]))
    normal = mean_orientation(box[k:])
    parallelism = axial_difference(normal[:k], normal[k:])
    com = axis_offset(p1[0], p1[1], u[0], u[1], ctx.centroid) / ctx.radius_px
    total = cost(curvature, parallelism, com, config)
    width = t1 + t2

    reason = np.full(k, _ACCEPTED, np.uint8)
    wide = width > gripper.max_opening_px
    reason[wide] = _WIDTH
    reason[~wide & (total > config.accept_cost)] = _COST
    check = (reason == _ACCEPTED).nonzero()[0]
    if check.size:
        # Both fingers of every candidate in one batch: finger 1 outward from p1, 2 from p2.
        m = check.size
        uc = u[:, check]
        hits = finger_hits_at(
            obstacles,
            np.concatenate([p1[:, check], p2[:, check]], axis=1)
            + np.array([[ctx.origin[0]], [ctx.origin[1]]]),
            np.concatenate([-uc, uc], axis=1),
            gripper=gripper,
        )
        tol = config.collision_tolerance_px
        reason[check[(hits[:m] > tol) | (hits[m:] > tol)]] = _COLLISION
    return _Scored(idx.size, idx, f, p1, p2, u, width, curvature, parallelism, com, total, reason)


def _context(region: PartRegion, config: PlannerConfig) -> _PartContext:
    """Crop, encode and tabulate one part."""
    mask, origin = region.mask, region.origin_xy
    boundary = encode_part(mask, normal_sigma_px=config.normal_sigma_px)
    x, y, w, h = region.bbox
    ox, oy = origin
    root = Root.around((x - ox, y - oy, w, h))
    xy = np.array([boundary.xs, boundary.ys])
    rays = np.empty((4, xy.shape[1]))
    rays[:2] = xy
    rays[2], rays[3] = _CODE_COS[boundary.codes], _CODE_SIN[boundary.codes]
    # The inward side of every boundary pixel, once per part (a level's candidates are a few
    # of them, and the cost of this is per call, not per pixel).
    sign = inward_sign(boundary.encoded, rays[0], rays[1], rays[2], rays[3])
    rays[2:] *= sign
    return _PartContext(
        region=region,
        encoded=boundary.encoded,
        # The region's mask is 1 on the part and 0 elsewhere: the inside map as it is.
        inside=InsideMap(mask),
        tables=OrientationTables.of(boundary),
        origin=origin,
        root=root,
        centroid=(region.centroid_xy[0] - ox, region.centroid_xy[1] - oy),
        radius_px=math.sqrt(region.area_px / math.pi),
        max_t_px=_reach_px(region) + 2.0,
        plan=level_plan(
            boundary.xs, boundary.ys, root=root, shape=mask.shape, max_level=config.max_level
        ),
        xy=xy,
        rays=rays,
        clear=sign != 0,
    )


def _reach_px(region: PartRegion) -> float:
    """An upper bound of the part's diameter (px between pixel centres): the longest axis a
    ray across it can have, so the opposite search need look no farther.

    The largest extent of the outline's points over 16 directions, divided by cos(pi/32)
    (every direction is within pi/32 of one of them); never more than the bbox's diagonal.
    The extremes along a direction are vertices of the convex hull, so only those are
    projected (a few dozen points instead of the outline's hundreds).
    """
    _, _, w, h = region.bbox
    points = cv2.convexHull(region.contour).reshape(-1, 2).astype(np.float64)
    along = points @ _DIRECTIONS
    reach = float((along.max(axis=0) - along.min(axis=0)).max()) / math.cos(math.pi / 32)
    return min(reach, math.hypot(w, h))


def _grasp(ctx: _PartContext, s: _Scored, i: int, level: int) -> Grasp:
    """The grasp of compact candidate ``i``, in image coordinates."""
    ox, oy = ctx.origin
    p1 = (float(s.p1[0, i] + ox), float(s.p1[1, i] + oy))
    p2 = (float(s.p2[0, i] + ox), float(s.p2[1, i] + oy))
    return Grasp(
        p1=p1,
        p2=p2,
        center=((p1[0] + p2[0]) / 2.0, (p1[1] + p2[1]) / 2.0),
        angle_rad=float(math.atan2(s.u[1, i], s.u[0, i]) % math.pi),
        width_px=float(s.width[i]),
        cost=float(s.cost[i]),
        features=GraspFeatures(
            float(s.curvature[i]), float(s.parallelism[i]), float(s.com_distance[i])
        ),
        level=level,
        part_index=ctx.region.index,
    )


@dataclass
class _Pool:
    """The accepted candidates of the levels scored so far, for ranked alternatives."""

    rows: list[tuple[_Scored, IntArray, int]]

    def ranked(self, ctx: _PartContext, *, k: int, min_separation_px: float) -> tuple[Grasp, ...]:
        """Up to ``k`` distinct grasps, best first (see :mod:`planner_core.ranking`)."""
        if not self.rows:
            return ()
        # Concatenated in candidate order (level, then sampling order) for the tie-break.
        costs = np.concatenate([s.cost[a] for s, a, _ in self.rows])
        p1 = np.concatenate([s.p1[:, a].T for s, a, _ in self.rows])
        p2 = np.concatenate([s.p2[:, a].T for s, a, _ in self.rows])
        which = np.concatenate([np.full(a.size, j) for j, (_, a, _) in enumerate(self.rows)])
        at = np.concatenate([a for _, a, _ in self.rows])
        out = []
        for i in distinct_best(costs, p1, p2, k=k, min_separation_px=min_separation_px).tolist():
            s, _, level = self.rows[int(which[i])]
            out.append(_grasp(ctx, s, int(at[i]), level))
        return tuple(out)


def _plan_part(
    region: PartRegion,
    obstacles: ObstacleMap,
    gripper: Gripper,
    config: PlannerConfig,
    trace: TraceObserver | None,
) -> Part:
    """Quadtree levels over one part until a level has an acceptable grasp (or max_level);
    with ``top_k > 1``, until the levels so far have ``top_k`` distinct ones."""
    t_start = time.perf_counter()
    ctx = _context(region, config)
    if trace is not None:
        emit(
            trace,
            "on_part",
            PartEvent(
                region.index,
                region.bbox,
                region.centroid_xy,
                region.area_px,
                _read_only(ctx.encoded),
                ctx.origin,
            ),
        )
    top_k = config.top_k
    best: Grasp | None = None
    ranked: tuple[Grasp, ...] = ()
    pool = _Pool([])
    levels: list[LevelStats] = []
    level = 0
    starts = ctx.plan.starts
    cand = _Candidates.of(ctx, config, every=trace is not None)
    stop = False
    first = 1
    while not stop and first <= config.max_level:
        last = cand.batch_end(first, config)
        t0 = time.perf_counter()
        counts = starts[first + 1 : last + 2] - starts[first : last + 1]
        a, b = int(starts[first]), int(starts[last + 1])
        scored = _score(
            ctx,
            ctx.plan.order[a:b],
            cand.work[a:b].nonzero()[0],
            cand.half[a:b],
            cand.spread(ctx, a, b),
            obstacles,
            gripper,
            config,
        )
        windows = ctx.plan.window_counts(first, last)
        t1 = time.perf_counter()
        # The batch's time (and the part's setup, with the first batch) is shared out by
        # candidate count.
        batch_s = t1 - (t_start if first == 1 else t0)
        total = max(scored.n, 1)
        # Each level's candidates: batch positions bounds[j]:bounds[j + 1], compact rows
        # spans[j]:spans[j + 1].
        bounds = starts[first : last + 2] - starts[first]
        spans = np.searchsorted(scored.f, bounds).tolist()
        for j, level in enumerate(range(first, last + 1)):
            n = int(counts[j])
            lo, hi = spans[j], spans[j + 1]
            accepted = lo + (scored.reason_f[lo:hi] == _ACCEPTED).nonzero()[0]
            if top_k == 1:
                if accepted.size:
                    # argmin takes the first of equal costs: sampling order is deterministic.
                    i = int(accepted[scored.cost[accepted].argmin()])
                    if best is None or scored.cost[i] < best.cost:
                        best = _grasp(ctx, scored, i, level)
                found = best is not None
            else:
                if accepted.size:
                    pool.rows.append((scored, accepted, level))
                    ranked = pool.ranked(ctx, k=top_k, min_separation_px=gripper.finger_width_px)
                found = len(ranked) >= top_k
            n_windows = windows[j]
            levels.append(
                LevelStats(level, n_windows, n, int(accepted.size), batch_s * n / total * 1e3)
            )
            if trace is not None:
                _emit_level(trace, ctx, scored.rows(int(bounds[j]), int(bounds[j + 1])), levels[-1])
            stop = (config.early_stop and found) or n_windows == 0
            if stop:
                break
        first = last + 1
    if top_k == 1:
        ranked = () if best is None else (best,)
    else:
        best = ranked[0] if ranked else None
    if trace is not None:
        emit(trace, "on_choice", ChoiceEvent(region.index, best, level, ranked))
    return Part(
        region.index,
        region.centroid_xy,
        region.area_px,
        region.bbox,
        best,
        tuple(levels),
        ranked,
        top_k,
    )


def _read_only(a: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """A read-only view of one of the planner's arrays, for an observer (who could otherwise
    change the plan by writing to it)."""
    view = a.view()
    view.flags.writeable = False
    return view


def _emit_level(trace: TraceObserver, ctx: _PartContext, s: _Scored, stats: LevelStats) -> None:
    """Send one level's window and candidate events; they hold the planner's compact arrays and
    build their image-coordinate arrays only when an observer reads them."""
    idx = ctx.region.index
    cells = distinct_cells(ctx.plan.cells(stats.level), stats.level)
    windows = KeptWindows(stats.level, cells, ctx.root, ctx.encoded.shape, ctx.origin)
    size_px = ctx.root.side / (1 << stats.level)
    emit(
        trace,
        "on_level",
        LevelEvent(
            idx,
            stats.level,
            windows,
            size_px,
            stats.candidates,
            stats.accepted,
            stats.time_ms,
        ),
    )
    values = np.concatenate(
        [s.p1, s.p2, np.stack([s.width, s.curvature, s.parallelism, s.com_distance, s.cost])]
    )
    scored = ScoredCandidates(
        s.n, s.f, ctx.rays[:, s.idx], values, _read_only(s.reason_f), ctx.origin
    )
    emit(trace, "on_candidates", CandidateBatch(idx, stats.level, scored))


def plan_grasp(
    image: NDArray[np.uint8],
    *,
    gripper: Gripper | Callable[[Point], Gripper] | None = None,
    config: PlannerConfig | None = None,
    trace: TraceObserver | None = None,
) -> PlanResult:
    """Plan a parallel-jaw grasp for every part in an image (the paper's planner).

    Parameters
    ----------
    image : numpy.ndarray
        HxW uint8 grey or HxWx3 uint8 BGR, the camera looking down on the parts. Parts must not
        touch the image border.
    gripper : Gripper or callable, optional
        Jaw opening and finger rectangles in pixels; default ``Gripper()``. Or a function of a
        part's centroid (x, y) px giving that part's gripper (a caller whose pixel scale varies
        across the image, e.g. a gripper sized in mm seen in perspective).
    config : PlannerConfig, optional
        Cost weights, acceptance, levels, segmentation; default ``PlannerConfig()``.
    trace : TraceObserver, optional
        Receives every part, level, candidate batch and choice. None costs nothing.

    Returns
    -------
    PlanResult
        Deterministic: the same image, gripper and config give the same result, timing aside.

    Raises
    ------
    InvalidImageError
        Wrong type, dtype, shape, an empty image, or a side outside [8, 32768] px.
    InvalidConfigError
        ``gripper`` or ``config`` of the wrong type, or a gripper function that gives something
        other than a ``Gripper`` (their fields are checked on construction).
    PartClippedError
        A part touches the image edge (unless ``config.on_clipped_part == "skip"``).
    """
    t0 = time.perf_counter()
    gripper = _DEFAULT_GRIPPER if gripper is None else gripper
    config = _DEFAULT_CONFIG if config is None else config
    if not (isinstance(gripper, Gripper) or callable(gripper)):
        raise InvalidConfigError(
            "plan_grasp", "gripper", gripper, "must be a Gripper or a function giving one"
        )
    if not isinstance(config, PlannerConfig):
        raise InvalidConfigError("plan_grasp", "config", config, "must be a PlannerConfig")
    grey = as_grey(image)
    seg = segment(grey, config)
    t1 = time.perf_counter()
    # One map for every part and gripper: lookups off it are free, so no gripper needs a margin.
    obstacles = ObstacleMap.of(seg.obstacles)
    parts = []
    for region in seg.parts:
        g = gripper if isinstance(gripper, Gripper) else gripper(region.centroid_xy)
        if not isinstance(g, Gripper):
            raise InvalidConfigError(
                "plan_grasp", "gripper", g, f"the function gave no Gripper for part {region.index}"
            )
        parts.append(_plan_part(region, obstacles, g, config, trace))
    parts.sort(key=lambda p: (p.grasp is None, p.grasp.cost if p.grasp else 0.0, p.index))
    t2 = time.perf_counter()
    result = PlanResult(
        status=plan_status(parts),
        grasp=parts[0].grasp if parts else None,
        parts=tuple(parts),
        levels=sum_levels(parts),
        timing=Timing((t1 - t0) * 1e3, (t2 - t1) * 1e3, (t2 - t0) * 1e3),
    )
    if trace is not None:
        emit(trace, "on_result", result)
    return result
