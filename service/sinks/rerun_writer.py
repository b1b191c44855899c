"""Every plan to Rerun: the camera image, each quadtree level, every candidate, the choice.

Entities (image pixel coordinates throughout), each camera's under ``camera/{name}/``, so
that two cameras never draw over each other (their frame ids may well be the same). Rerun puts
the top-left pixel's centre at (0.5, 0.5) and the planner at (0, 0): every point and box is
logged +0.5 px (:func:`_in_viewer`), so the overlays land on the pixels they name, as in the
MCAP overlays.

- ``camera/{name}/image``: the frame; ``camera/{name}/boundary``: the paper's encoded boundary
  image of the parts (0 background, 255 interior, 1..254 normal orientation).
- ``camera/{name}/windows/level_{L}``: the kept quadtree windows of level L (Boxes2D).
- ``camera/{name}/candidates/level_{L}``: every candidate's first contact (Points2D, coloured
  by cost; class id = :class:`planner_core.Reason`, whose name the viewer shows).
- ``camera/{name}/pairs/level_{L}``: each candidate's contact pair (LineStrips2D).
- ``camera/{name}/grasp``: the chosen grasp of every part: its axis and both finger
  rectangles, labelled with the part, its cost and level.
- ``timing/level_{L}`` and ``timing/total``: milliseconds (Scalars); ``log``: TextLog.

Timelines: ``frame`` (the camera's frame id), ``query`` (the plan's sequence number),
``level`` (the quadtree level, to scrub level by level) and ``stamp`` (capture time).

The layout (:func:`blueprint`) has one set of image views per camera, for the first
:data:`MAX_LAYOUT_CAMERAS` cameras seen; it is sent again whenever one of them is seen for the
first time. Later cameras are recorded all the same (the viewer's entity tree has them, and a
view of one is a drag away); their views are left out because the whole layout is sent again
for each new camera: a client naming each query's own image afresh would otherwise make every
plan send a larger layout.

One long-lived RecordingStream per writer (each keeps threads and memory for the life of the
process); the file is rotated by size with ``save(new_path)``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

from planner_core import Reason
from planner_core.collision import finger_corners
from planner_core.overlay import REASON_COLOURS
from service.sinks.base import PlanBundle
from service.sinks.files import drop_oldest, rotated_path

_log = logging.getLogger("service.sinks.rerun")
APPLICATION_ID = "quadgrasp"
MAX_LAYOUT_CAMERAS = 16
"""Cameras that get views in the layout (the first seen); beyond a grid of 16 views of three
tabs each a layout is of little use, and it is sent whole for each new camera."""


def camera_root(camera: str) -> str:
    """The entity path under which a camera's plans are logged."""
    return f"camera/{rr.escape_entity_path_part(camera)}"


def _camera_views(camera: str) -> rrb.Tabs:
    """One camera's image with overlays, as tabs: the plan, the contact pairs, the boundary
    image."""
    root = "/" + camera_root(camera)
    grasps = f"+ {root}/grasp"
    return rrb.Tabs(
        rrb.Spatial2DView(
            origin=root,
            name=f"{camera}: plan",
            contents=[f"+ {root}/image", f"+ {root}/windows/**", f"+ {root}/candidates/**", grasps],
        ),
        rrb.Spatial2DView(
            origin=root,
            name=f"{camera}: contact pairs",
            contents=[f"+ {root}/image", f"+ {root}/pairs/**", grasps],
        ),
        rrb.Spatial2DView(
            origin=root, name=f"{camera}: boundary image", contents=[f"+ {root}/boundary", grasps]
        ),
    )


def blueprint(cameras: Sequence[str] = ()) -> rrb.Blueprint:
    """The layout the viewer opens on: each camera's image with overlays (a grid of them for
    several cameras), the timings and the log."""
    side = rrb.Vertical(
        rrb.TimeSeriesView(origin="timing", name="timing (ms)"),
        rrb.TextLogView(origin="log", name="log"),
        row_shares=[2, 1],
    )
    if not cameras:
        return rrb.Blueprint(side, collapse_panels=True)
    tabs = [_camera_views(c) for c in cameras]
    views = tabs[0] if len(tabs) == 1 else rrb.Grid(*tabs)
    return rrb.Blueprint(rrb.Horizontal(views, side, column_shares=[3, 1]), collapse_panels=True)


def _annotations() -> rr.AnnotationContext:
    """Class ids = Reason values, with their names and overlay colours (RGB)."""
    return rr.AnnotationContext(
        [
            rr.ClassDescription(
                info=rr.AnnotationInfo(id=int(r), label=r.label, color=REASON_COLOURS[r][::-1])
            )
            for r in Reason
        ]
    )


# Colours packed 0xRRGGBBAA: the kept windows; a grasp's axis and its two fingers.
_WINDOW_RGBA = np.array([0x4682FFFF], np.uint32)
_GRASP_RGBA = np.array([0x3CFF3CFF, 0x00A0FFFF, 0x00A0FFFF], np.uint32)


def _in_viewer(xy: NDArray[np.float64]) -> NDArray[np.float32]:
    """Planner coordinates (pixel centres at integers) as Rerun's (centres at +0.5), in the
    float32 Rerun stores: any array of x, y values (points, XYXY boxes, strips)."""
    return (np.asarray(xy, np.float64) + 0.5).astype(np.float32)


def _cost_colours(cost: NDArray[np.float64]) -> NDArray[np.uint32]:
    """Green (cost 0) to red (cost >= 1.4); grey where there is no cost. Packed 0xRRGGBBAA,
    as rerun stores colours (it takes these without converting them)."""
    t = np.clip(np.nan_to_num(cost, nan=-1.0) / 1.4, 0.0, 1.0)
    r = np.rint(255 * t).astype(np.uint32)
    g = np.rint(255 * (1 - t)).astype(np.uint32)
    rgba = (r << np.uint32(24)) | (g << np.uint32(16)) | np.uint32(40 << 8 | 0xFF)
    rgba[np.isnan(cost)] = 0x969696FF
    return rgba


class RerunWriter:
    """Writes plan bundles to an .rrd file (rotated by size) and/or a live viewer.

    Parameters
    ----------
    path : Path, optional
        The .rrd file; rotated files are ``name-0001.rrd``, ``name-0002.rrd``, ...
    connect_url : str, optional
        A viewer's gRPC URL (e.g. ``rerun+http://127.0.0.1:9876/proxy``) to stream to.
    max_bytes : int
        Rotate the file once about this much was logged to it (checked after each plan).
    keep_files : int
        Besides the file being written, keep only the newest this many finished files of this
        writer (0: every file, the default): a new file deletes the oldest beyond that, so the
        recording takes at most about ``(keep_files + 1) * max_bytes`` of disk.
    """

    def __init__(
        self,
        path: str | Path | None = None,
        *,
        connect_url: str | None = None,
        max_bytes: int = 512 * 1024 * 1024,
        keep_files: int = 0,
    ) -> None:
        if path is None and connect_url is None:
            raise ValueError("RerunWriter needs a path or a connect_url")
        if keep_files < 0:
            raise ValueError(f"keep_files must be >= 0, got {keep_files}")
        self.keep_files = keep_files
        self.path = None if path is None else Path(path)
        self.max_bytes = max_bytes
        self.files: list[Path] = []  # every file opened so far, in order (deleted ones too)
        self._bytes_in_file = 0
        # Per camera, the level entities its last plan drew on: what a plan that draws fewer
        # must clear (the viewer shows an entity's latest value, an older plan's windows
        # included).
        self._drawn: dict[str, set[str]] = {}
        # The first MAX_LAYOUT_CAMERAS cameras seen, in order: the layout has views for each.
        self._cameras: list[str] = []
        self._left_out: str | None = None  # the first camera without views, once there is one
        self._place = (0, 0)  # the last plan's frame and query, where log lines go
        self._connect_url = connect_url
        self._rec = rr.RecordingStream(APPLICATION_ID)
        if self.path is None:
            self._rec.connect_grpc(connect_url, default_blueprint=blueprint())
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._open(self.path)

    def _open(self, path: Path) -> None:
        """Start writing to ``path`` (and streaming to the viewer, if there is one: a second
        call of ``save`` or ``connect_grpc`` would replace the first sink, and the viewer got
        nothing), with the blueprint and the static data."""
        sinks: list[rr.FileSink | rr.GrpcSink] = [rr.FileSink(path)]
        if self._connect_url is not None:
            sinks.append(rr.GrpcSink(self._connect_url))
        self._rec.set_sinks(*sinks, default_blueprint=blueprint(self._cameras))
        self._rec.log("camera", _annotations(), static=True)
        self.files.append(path)
        self._bytes_in_file = 0
        drop_oldest(self.files, keep=self.keep_files)

    def _rotate_if_large(self, bundle: PlanBundle) -> None:
        """Continue in the next file once the current one holds about ``max_bytes``.

        The size is estimated from what was logged (images are stored raw and dominate it):
        asking the file itself would need a flush, which costs milliseconds per plan.
        """
        if self.path is None or not self.files:
            return
        image = bundle.context.image
        # The frame and the boundary image (one byte a pixel), as logged.
        self._bytes_in_file += (
            0 if image is None else image.nbytes + image.shape[0] * image.shape[1]
        )
        self._bytes_in_file += sum(40 * len(b) for b in bundle.candidates) + 4096
        if self._bytes_in_file > self.max_bytes:
            nxt = rotated_path(self.path, len(self.files))
            _log.info("rotating rerun recording to %s", nxt)
            self._open(nxt)

    def _at_plan_time(self, bundle: PlanBundle) -> None:
        """Log what follows at the bundle's frame, query and capture time (and no level); a
        service log line at the frame and query of the plan before it (it has none of its
        own: they were all at frame 0, query 0) and at its own time."""
        rec, ctx = self._rec, bundle.context
        rec.reset_time()
        if bundle.log_line is None:
            self._place = (ctx.frame_id, ctx.sequence)
        frame_id, sequence = self._place
        rec.set_time("frame", sequence=frame_id)
        rec.set_time("query", sequence=sequence)
        # As nanoseconds: float seconds round a stamp of today to ~0.2 us, and overflowed
        # converting back for a stamp near 2**63 (which the protocol allows).
        rec.set_time("stamp", timestamp=np.datetime64(ctx.stamp_ns, "ns"))

    def write(self, bundle: PlanBundle) -> None:
        """Log one plan."""
        rec, ctx = self._rec, bundle.context
        self._at_plan_time(bundle)
        if bundle.log_line is not None:
            level, name, message = bundle.log_line
            rec.log("log", rr.TextLog(f"{name}: {message}", level=level))
            return
        if bundle.error is not None:
            code, message = bundle.error
            rec.log(
                "log",
                rr.TextLog(
                    f"query={ctx.sequence} camera={ctx.camera} {code}: {message}",
                    level=rr.TextLogLevel.ERROR,
                ),
            )
        image = ctx.image
        if image is None:
            return
        if ctx.camera not in self._cameras:
            if len(self._cameras) < MAX_LAYOUT_CAMERAS:
                self._cameras.append(ctx.camera)
                rec.send_blueprint(blueprint(self._cameras))
            elif self._left_out is None:
                self._left_out = ctx.camera
                _log.warning(
                    "camera %r and later new cameras get no views in the Rerun layout (it "
                    "has %d); they are recorded under camera/<name>/ all the same",
                    ctx.camera,
                    MAX_LAYOUT_CAMERAS,
                )
        root = camera_root(ctx.camera)
        rec.log(
            f"{root}/image",
            rr.Image(image, color_model="BGR") if image.ndim == 3 else rr.Image(image),
        )
        if bundle.parts:
            h, w = int(image.shape[0]), int(image.shape[1])
            boundary = np.zeros((h, w), np.uint8)
            for part in bundle.parts:
                ox, oy = part.origin_xy
                ph, pw = part.encoded.shape
                x0, y0, x1, y1 = max(ox, 0), max(oy, 0), min(ox + pw, w), min(oy + ph, h)
                crop = part.encoded[y0 - oy : y1 - oy, x0 - ox : x1 - ox]
                boundary[y0:y1, x0:x1] = np.maximum(boundary[y0:y1, x0:x1], crop)
            rec.log(f"{root}/boundary", rr.Image(boundary))
        else:  # no part: the previous plan's boundary image must not stay over this frame
            rec.log(f"{root}/boundary", rr.Clear(recursive=False))
        self._log_levels(bundle)
        self._log_choice(bundle)
        self._rotate_if_large(bundle)

    def _log_levels(self, bundle: PlanBundle) -> None:
        """Windows, candidates and timings of every level (on the ``level`` timeline)."""
        rec = self._rec
        root = camera_root(bundle.context.camera)
        drawn: set[str] = set()
        by_level: dict[int, list[int]] = {}
        for i, ev in enumerate(bundle.levels):
            by_level.setdefault(ev.level, []).append(i)
        for level, indices in sorted(by_level.items()):
            rec.set_time("level", sequence=level)
            events = [bundle.levels[i] for i in indices]
            batches = [b for b in bundle.candidates if b.level == level]
            boxes = np.concatenate([e.windows_xyxy for e in events]) if events else np.zeros((0, 4))
            rec.log(
                f"{root}/windows/level_{level}",
                rr.Boxes2D(
                    array=_in_viewer(boxes), array_format=rr.Box2DFormat.XYXY, colors=_WINDOW_RGBA
                ),
            )
            drawn.add(f"{root}/windows/level_{level}")
            if batches:
                # The accepted candidates last: the viewer draws later points over earlier
                # ones, and no rejected neighbour's dot must hide them.
                reason = np.concatenate([b.reason for b in batches]).astype(np.uint16)
                order = np.argsort(reason == int(Reason.ACCEPTED), kind="stable")
                reason = reason[order]
                p1 = np.concatenate([b.p1 for b in batches])[order]
                p2 = np.concatenate([b.p2 for b in batches])[order]
                cost = np.concatenate([b.cost for b in batches])[order]
                # The reason's name comes from the annotation context (class ids): no
                # per-candidate strings to build on this thread.
                colours = _cost_colours(cost)
                rec.log(
                    f"{root}/candidates/level_{level}",
                    rr.Points2D(_in_viewer(p1), colors=colours, class_ids=reason, radii=2.0),
                )
                ok = np.isfinite(p2).all(axis=1)
                strips = np.stack([p1[ok], p2[ok]], axis=1)
                rec.log(
                    f"{root}/pairs/level_{level}",
                    rr.LineStrips2D(_in_viewer(strips), colors=colours[ok], radii=0.5),
                )
                drawn |= {f"{root}/candidates/level_{level}", f"{root}/pairs/level_{level}"}
            rec.log(f"timing/level_{level}", rr.Scalars(sum(e.time_ms for e in events)))
        # What the last plan drew and this one did not (deeper levels, a level without
        # candidates): cleared at this plan's time, so that it shows over no other frame.
        self._at_plan_time(bundle)
        for entity in sorted(self._drawn.get(root, set()) - drawn):
            rec.log(entity, rr.Clear(recursive=False))
        self._drawn[root] = drawn
        if bundle.result is not None:
            rec.log("timing/total", rr.Scalars(bundle.result.timing.total_ms))

    def _log_choice(self, bundle: PlanBundle) -> None:
        """The chosen grasp of each part, with both finger rectangles."""
        rec = self._rec
        root = camera_root(bundle.context.camera)
        self._at_plan_time(bundle)  # off the level timeline the levels were logged on
        # Every part's grasp in one entity, replaced by each plan: one call, and no grasp of a
        # part the previous plan had lingers.
        strips: list[NDArray[np.float64]] = []
        labels: list[str] = []
        for choice in bundle.choices:
            g = choice.grasp
            if g is None:
                continue
            d = np.subtract(g.p2, g.p1)
            u = d / max(float(np.hypot(*d)), 1e-9)
            strips.append(np.array([g.p1, g.p2]))
            for contact, out in ((g.p1, -u), (g.p2, u)):
                corners = finger_corners(
                    contact, (float(out[0]), float(out[1])), bundle.gripper_of(choice.part_index)
                )
                strips.append(np.vstack([corners, corners[:1]]))
            labels += [f"#{choice.part_index} c={g.cost:.2f} L{g.level}", "", ""]
        if strips:
            rec.log(
                f"{root}/grasp",
                rr.LineStrips2D(
                    [_in_viewer(strip) for strip in strips],
                    colors=np.tile(_GRASP_RGBA, len(strips) // 3),
                    labels=labels,
                    radii=1.0,
                ),
            )
        elif bundle.choices or bundle.result is not None:  # a plan without any grasp
            rec.log(f"{root}/grasp", rr.Clear(recursive=False))
        if bundle.result is not None:
            # A plan refused after planning (part_not_found, ...) was answered with its error,
            # not with the planner's status.
            status = bundle.result.status if bundle.error is None else bundle.error[0]
            rec.log(
                "log",
                rr.TextLog(
                    f"plan query={bundle.context.sequence} frame={bundle.context.frame_id} "
                    f"status={status} parts={len(bundle.result.parts)} "
                    f"total_ms={bundle.result.timing.total_ms:.2f}",
                    level=rr.TextLogLevel.INFO if bundle.error is None else rr.TextLogLevel.WARN,
                ),
            )

    def close(self) -> None:
        """Flush and disconnect (the file's footer is written)."""
        self._rec.flush()
        self._rec.disconnect()
