"""``plan_grasp``: segmentation, encoding, quadtree levels, scoring and early stopping."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from planner_core.collision import ObstacleMap, finger_hits
from planner_core.config import Gripper, PlannerConfig
from planner_core.encoding import BACKGROUND, INTERIOR, code_to_theta, encode_part
from planner_core.errors import InvalidConfigError
from planner_core.features import OrientationTables, axial_difference, axis_offset, cost
from planner_core.image import as_grey
from planner_core.opposite import (
    DistanceMap,
    edge_crossing,
    first_exit,
    first_exit_back,
    inside_distance,
    inward_sign,
)
from planner_core.quadtree import Root, Windows, expand
from planner_core.result import (
    Grasp,
    GraspFeatures,
    LevelStats,
    Part,
    PlanResult,
    Status,
    Timing,
)
from planner_core.sampling import Samples, midline_samples
from planner_core.segmentation import PartRegion, segment
from planner_core.trace import (
    CandidateBatch,
    ChoiceEvent,
    LevelEvent,
    PartEvent,
    Reason,
    TraceObserver,
    emit,
)

FloatArray = NDArray[np.float64]

# Levels scored together when early stopping is on (see _plan_part).
_LEVELS_PER_BATCH = 2
# Opposite points closer than this along the ray mean a sliver thinner than a pixel.
_MIN_THICKNESS_PX = 1.0


@dataclass(frozen=True)
class _PartContext:
    """Everything one part's levels look up, built once per part."""

    region: PartRegion
    encoded: NDArray[np.uint8]
    dist: DistanceMap
    tables: OrientationTables
    origin: tuple[int, int]
    root: Root
    centroid: tuple[float, float]  # crop coordinates
    radius_px: float
    max_t_px: float


@dataclass(frozen=True)
class _Scored:
    """Scored candidates of one level, crop coordinates; NaN where not computed."""

    p1: FloatArray  # (N, 2)
    p2: FloatArray  # (N, 2)
    nx: FloatArray
    ny: FloatArray
    width: FloatArray
    curvature: FloatArray
    parallelism: FloatArray
    com_distance: FloatArray
    cost: FloatArray
    reason: NDArray[np.uint8]

    def rows(self, a: int, b: int) -> _Scored:
        """Candidates ``a:b`` (one level of a batch)."""
        return _Scored(*(getattr(self, f.name)[a:b] for f in fields(self)))


def _score(
    ctx: _PartContext,
    samples: Samples,
    half: NDArray[np.int64],
    obstacles: ObstacleMap,
    gripper: Gripper,
    config: PlannerConfig,
) -> _Scored:
    """Opposite points, features, cost, opening and collision checks for a batch of samples.

    ``half`` is each sample's curvature-window half side (px), which depends on its level.
    """
    n = len(samples)
    cx = samples.x.astype(np.float64)
    cy = samples.y.astype(np.float64)
    theta1 = code_to_theta(ctx.encoded[samples.y, samples.x])
    sign = inward_sign(ctx.encoded, cx, cy, np.cos(theta1), np.sin(theta1)).astype(np.float64)
    nx, ny = sign * np.cos(theta1), sign * np.sin(theta1)

    # Work on the candidates with a clear inward side, then on those with an opposite point
    # ("f"), in compact arrays; the full (N,) outputs are NaN elsewhere.
    c = np.flatnonzero(sign != 0)
    cxc, cyc, nxc, nyc = cx[c], cy[c], nx[c], ny[c]
    t_exit = first_exit(ctx.dist, cxc, cyc, nxc, nyc, max_t_px=ctx.max_t_px)
    t_back = first_exit_back(ctx.dist, cxc, cyc, nxc, nyc)
    ok = np.isfinite(t_exit) & (t_exit > _MIN_THICKNESS_PX) & np.isfinite(t_back)
    # The last inside sample is 0.5 px before the exit; its pixel is a boundary pixel (it is an
    # 8-neighbour of the outside pixel), whose code is the opposite normal.
    t_in = np.where(ok, t_exit - 0.5, 0.0)
    qx = np.rint(cxc + t_in * nxc).astype(np.int64)
    qy = np.rint(cyc + t_in * nyc).astype(np.int64)
    code2 = ctx.encoded[qy, qx]
    ok &= (code2 != BACKGROUND) & (code2 != INTERIOR)
    g = np.flatnonzero(ok)
    f = c[g]
    k = f.size
    theta2f = code_to_theta(code2[g])
    # Contacts sit on the part's pixel edge: where the axis crosses out of the part behind the
    # first contact and beyond the opposite one, each found by bisection (both in one batch).
    t_out = np.concatenate([t_back[g], t_exit[g]])
    crossing = edge_crossing(
        ctx.dist,
        np.tile(cx[f], 2),
        np.tile(cy[f], 2),
        np.concatenate([-nx[f], nx[f]]),
        np.concatenate([-ny[f], ny[f]]),
        t_out - 0.5,
        t_out,
    )
    t1, t2 = crossing[:k], crossing[k:]
    p1f = np.stack([cx[f] - t1 * nx[f], cy[f] - t1 * ny[f]], axis=1)
    p2f = np.stack([cx[f] + t2 * nx[f], cy[f] + t2 * ny[f]], axis=1)
    spread = ctx.tables.spread(
        np.concatenate([samples.x[f], qx[g]]),
        np.concatenate([samples.y[f], qy[g]]),
        np.tile(half[f], 2),
    )
    curvature_f = 0.5 * (spread[:k] + spread[k:])
    parallelism_f = axial_difference(theta1[f], theta2f)
    com_f = axis_offset(p1f[:, 0], p1f[:, 1], nx[f], ny[f], ctx.centroid) / ctx.radius_px
    cost_f = cost(curvature_f, parallelism_f, com_f, config)
    width_f = t1 + t2

    reason_f = np.full(k, Reason.ACCEPTED, np.uint8)
    wide = width_f > gripper.max_opening_px
    reason_f[wide] = Reason.WIDTH
    reason_f[~wide & (cost_f > config.accept_cost)] = Reason.COST
    check = np.flatnonzero(reason_f == Reason.ACCEPTED)
    if check.size:
        # Both fingers of every candidate in one batch: finger 1 outward from p1, 2 from p2.
        ox, oy = ctx.origin
        m = check.size
        ux, uy = nx[f[check]], ny[f[check]]
        hits = finger_hits(
            obstacles,
            np.concatenate([p1f[check, 0], p2f[check, 0]]) + ox,
            np.concatenate([p1f[check, 1], p2f[check, 1]]) + oy,
            np.concatenate([-ux, ux]),
            np.concatenate([-uy, uy]),
            gripper,
        )
        tol = config.collision_tolerance_px
        reason_f[check[(hits[:m] > tol) | (hits[m:] > tol)]] = Reason.COLLISION

    def full(values: FloatArray) -> FloatArray:
        out = np.full(n, np.nan)
        out[f] = values
        return out

    # Without an opposite point, p1 is drawn half a pixel out from its boundary pixel.
    p1 = np.stack([cx - 0.5 * nx, cy - 0.5 * ny], axis=1)
    p1[f] = p1f
    p2 = np.full((n, 2), np.nan)
    p2[f] = p2f
    reason = np.full(n, Reason.NO_OPPOSITE, np.uint8)
    reason[f] = reason_f
    return _Scored(
        p1,
        p2,
        nx,
        ny,
        full(width_f),
        full(curvature_f),
        full(parallelism_f),
        full(com_f),
        full(cost_f),
        reason,
    )


def _context(region: PartRegion, config: PlannerConfig) -> _PartContext:
    """Crop, encode and tabulate one part."""
    mask, origin = region.mask, region.origin_xy
    boundary = encode_part(mask, normal_sigma_px=config.normal_sigma_px)
    x, y, w, h = region.bbox
    ox, oy = origin
    return _PartContext(
        region=region,
        encoded=boundary.encoded,
        dist=inside_distance(mask),
        tables=OrientationTables.of(boundary),
        origin=origin,
        root=Root.around((x - ox, y - oy, w, h)),
        centroid=(region.centroid_xy[0] - ox, region.centroid_xy[1] - oy),
        radius_px=math.sqrt(region.area_px / math.pi),
        max_t_px=math.hypot(w, h) + 2.0,
    )


def _grasp(ctx: _PartContext, s: _Scored, i: int, level: int) -> Grasp:
    """The grasp of candidate ``i``, in image coordinates."""
    ox, oy = ctx.origin
    p1 = (float(s.p1[i, 0] + ox), float(s.p1[i, 1] + oy))
    p2 = (float(s.p2[i, 0] + ox), float(s.p2[i, 1] + oy))
    return Grasp(
        p1=p1,
        p2=p2,
        center=((p1[0] + p2[0]) / 2.0, (p1[1] + p2[1]) / 2.0),
        angle_rad=float(math.atan2(s.ny[i], s.nx[i]) % math.pi),
        width_px=float(s.width[i]),
        cost=float(s.cost[i]),
        features=GraspFeatures(
            float(s.curvature[i]), float(s.parallelism[i]), float(s.com_distance[i])
        ),
        level=level,
        part_index=ctx.region.index,
    )


def _window_boxes(ctx: _PartContext, windows: Windows) -> FloatArray:
    """(K, 4) pixel-edge boxes of the windows in image coordinates."""
    ox, oy = ctx.origin
    return np.stack(
        [
            windows.x0 + ox - 0.5,
            windows.y0 + oy - 0.5,
            windows.x1 + ox - 0.5,
            windows.y1 + oy - 0.5,
        ],
        axis=1,
    ).astype(np.float64)


def _plan_part(
    region: PartRegion,
    obstacles: ObstacleMap,
    gripper: Gripper,
    config: PlannerConfig,
    trace: TraceObserver | None,
) -> Part:
    """Quadtree levels over one part until a level has an acceptable grasp (or max_level)."""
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
                ctx.encoded,
                ctx.origin,
            ),
        )
    seen = np.zeros(ctx.encoded.shape, bool)
    windows: Windows | None = None
    best: Grasp | None = None
    levels: list[LevelStats] = []
    level = 0
    # Levels are scored in batches (two at a time with early stopping, all at once without):
    # a level costs mostly fixed per-call overhead, so scoring the next level alongside is
    # nearly free, and early stopping still returns exactly the first level's best grasp.
    batch = _LEVELS_PER_BATCH if config.early_stop else config.max_level
    for first in range(1, config.max_level + 1, batch):
        expanded: list[tuple[Windows, Samples, float]] = []
        for _ in range(first, min(first + batch, config.max_level + 1)):
            t0 = time.perf_counter()
            windows = expand(
                windows, root=ctx.root, count_table=ctx.tables.count, shape=ctx.encoded.shape
            )
            samples = midline_samples(ctx.encoded, windows, seen)
            expanded.append((windows, samples, time.perf_counter() - t0))
            if len(windows) == 0:
                break
        half = np.concatenate(
            [
                np.full(len(smp), max(round(win.size_px), config.curvature_window_px) // 2)
                for win, smp, _ in expanded
            ]
        )
        t0 = time.perf_counter()
        scored = _score(
            ctx, Samples.concat([smp for _, smp, _ in expanded]), half, obstacles, gripper, config
        )
        score_s = time.perf_counter() - t0
        total = max(len(scored.reason), 1)
        offset = 0
        stop = False
        for win, smp, expand_s in expanded:
            level, n = win.level, len(smp)
            rows = scored.rows(offset, offset + n)
            offset += n
            accepted = np.flatnonzero(rows.reason == Reason.ACCEPTED)
            if accepted.size:
                # argmin takes the first of equal costs: sampling order is deterministic.
                i = int(accepted[np.argmin(rows.cost[accepted])])
                if best is None or rows.cost[i] < best.cost:
                    best = _grasp(ctx, rows, i, level)
            # The batch's scoring time is shared out by candidate count.
            time_ms = (expand_s + score_s * n / total) * 1e3
            levels.append(LevelStats(level, len(win), n, int(accepted.size), time_ms))
            if trace is not None:
                _emit_level(trace, ctx, win, rows, levels[-1])
            stop = (config.early_stop and best is not None) or len(win) == 0
            if stop:
                break
        if stop:
            break
    if trace is not None:
        emit(trace, "on_choice", ChoiceEvent(region.index, best, level))
    return Part(region.index, region.centroid_xy, region.area_px, region.bbox, best, tuple(levels))


def _emit_level(
    trace: TraceObserver, ctx: _PartContext, windows: Windows, s: _Scored, stats: LevelStats
) -> None:
    """Send one level's window and candidate events, in image coordinates."""
    offset = np.array(ctx.origin, np.float64)
    idx = ctx.region.index
    emit(
        trace,
        "on_level",
        LevelEvent(
            idx,
            stats.level,
            _window_boxes(ctx, windows),
            windows.size_px,
            stats.candidates,
            stats.accepted,
            stats.time_ms,
        ),
    )
    emit(
        trace,
        "on_candidates",
        CandidateBatch(
            idx,
            stats.level,
            s.p1 + offset,
            s.p2 + offset,
            s.width,
            s.curvature,
            s.parallelism,
            s.com_distance,
            s.cost,
            s.reason,
        ),
    )


def _sum_levels(parts: list[Part]) -> tuple[LevelStats, ...]:
    """Per-level sums over parts."""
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


def plan_grasp(
    image: NDArray[np.uint8],
    *,
    gripper: Gripper | None = None,
    config: PlannerConfig | None = None,
    trace: TraceObserver | None = None,
) -> PlanResult:
    """Plan a parallel-jaw grasp for every part in an image (the paper's planner).

    Parameters
    ----------
    image : numpy.ndarray
        HxW uint8 grey or HxWx3 uint8 BGR, the camera looking down on the parts. Parts must not
        touch the image border.
    gripper : Gripper, optional
        Jaw opening and finger rectangles in pixels; default ``Gripper()``.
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
        Wrong type, dtype, shape, or an empty image.
    InvalidConfigError
        ``gripper`` or ``config`` of the wrong type (their fields are checked on construction).
    PartClippedError
        A part touches the image edge (unless ``config.on_clipped_part == "skip"``).
    """
    t0 = time.perf_counter()
    gripper = Gripper() if gripper is None else gripper
    config = PlannerConfig() if config is None else config
    if not isinstance(gripper, Gripper):
        raise InvalidConfigError("plan_grasp", "gripper", gripper, "must be a Gripper")
    if not isinstance(config, PlannerConfig):
        raise InvalidConfigError("plan_grasp", "config", config, "must be a PlannerConfig")
    grey = as_grey(image)
    seg = segment(grey, config)
    t1 = time.perf_counter()
    obstacles = ObstacleMap.of(seg.obstacles, gripper)
    parts = [_plan_part(r, obstacles, gripper, config, trace) for r in seg.parts]
    parts.sort(key=lambda p: (p.grasp is None, p.grasp.cost if p.grasp else 0.0, p.index))
    best = parts[0].grasp if parts else None
    status: Status = "no_part" if not parts else ("ok" if best is not None else "no_grasp")
    t2 = time.perf_counter()
    result = PlanResult(
        status=status,
        grasp=best,
        parts=tuple(parts),
        levels=_sum_levels(parts),
        timing=Timing((t1 - t0) * 1e3, (t2 - t1) * 1e3, (t2 - t0) * 1e3),
    )
    if trace is not None:
        emit(trace, "on_result", result)
    return result
