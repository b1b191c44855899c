"""Synthetic camera images of planar parts with known geometry.

Used by tests, benchmarks and the demo camera.  Every scene carries its ground truth: the
part polygons, a high-resolution truth mask, and dense boundary polylines extracted from that
mask, so that a planner's contacts, normals and finger collisions can be checked against
exact values.

Coordinates follow the project convention: pixel ``x`` is the column, ``y`` the row, and the
origin is the *centre* of the top-left pixel, so pixel ``(r, c)`` covers
``[c - 0.5, c + 0.5] x [r - 0.5, r + 0.5]``.  At supersample factor ``ss`` the high-resolution
pixel ``(R, C)`` has its centre at image coordinates ``x = (C + 0.5) / ss - 0.5``,
``y = (R + 0.5) / ss - 0.5``; a high-resolution pixel belongs to the part iff its centre lies
inside the part (half-open scanline rule), so areas are exact to ``O(perimeter / ss)`` with no
systematic bias.

All polygons are implicitly closed: the last vertex connects back to the first and is not
repeated.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "SHAPE_CLASSES",
    "SHAPE_NAMES",
    "PartShape",
    "Scene",
    "demo_scene",
    "make_part",
    "render_scene",
]

SHAPE_NAMES: tuple[str, ...] = (
    "square",
    "rectangle",
    "hexagon",
    "circle",
    "ellipse",
    "l_shape",
    "u_shape",
    "brace",
    "merged_ellipses",
    "washer",
)

SHAPE_CLASSES: dict[str, str] = {
    "square": "straight_convex",
    "rectangle": "straight_convex",
    "hexagon": "straight_convex",
    "circle": "curved_convex",
    "ellipse": "curved_convex",
    "l_shape": "straight_concave",
    "u_shape": "straight_concave",
    "brace": "straight_concave",
    "merged_ellipses": "curved_concave",
    "washer": "with_hole",
}

_CURVE_VERTICES = 720
"""Vertices used for circles and ellipses."""

# Merged-ellipses blob, in units of the part size before normalisation:
# (centre x, centre y, semi-axis a, semi-axis b, orientation in degrees).
_MERGED_ELLIPSES: tuple[tuple[float, float, float, float, float], ...] = (
    (0.00, 0.00, 0.30, 0.17, 0.0),
    (0.22, 0.12, 0.18, 0.10, 55.0),
    (-0.24, 0.10, 0.18, 0.10, -50.0),
    (0.00, -0.17, 0.15, 0.09, 90.0),
    (-0.05, 0.20, 0.16, 0.08, 15.0),
)

_NORMAL_ARC_PX = 1.5
"""Half-width, in image px of arc length, of the window used to estimate boundary normals."""

_DIST_CHUNK_ELEMS = 1 << 22
"""Maximum number of point-vertex pairs evaluated at once by the brute-force search."""


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return a C-contiguous float64 copy of ``a`` marked read-only."""
    out = np.array(a, dtype=np.float64, order="C", copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class PartShape:
    """A planar part as polygons in image pixel coordinates.

    Attributes
    ----------
    name : str
        Shape name, one of `SHAPE_NAMES` (or any label for hand-made parts).
    outers : tuple of ndarray, each (N, 2) float64
        Closed polygons, ``x, y`` in image px.  They are filled and *unioned*.
    holes : tuple of ndarray, each (N, 2) float64
        Closed polygons cut out of this part after the outers are filled (e.g. a washer's
        hole).  Holes only affect their own part.
    """

    name: str
    outers: tuple[NDArray[np.float64], ...]
    holes: tuple[NDArray[np.float64], ...] = ()


def _ellipse_local(
    a: float,
    b: float,
    theta: float = 0.0,
    cx: float = 0.0,
    cy: float = 0.0,
    n: int = _CURVE_VERTICES,
) -> NDArray[np.float64]:
    """Vertices of an ellipse with semi-axes ``a, b`` rotated by ``theta`` about its centre."""
    t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    ex = a * np.cos(t)
    ey = b * np.sin(t)
    c, s = math.cos(theta), math.sin(theta)
    return np.stack([cx + c * ex - s * ey, cy + s * ex + c * ey], axis=1)


def _box_local(w: float, h: float) -> NDArray[np.float64]:
    """Axis-aligned ``w x h`` rectangle centred on the origin."""
    hw, hh = 0.5 * w, 0.5 * h
    return np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]], dtype=np.float64)


def _local_shape(
    name: str, s: float
) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    """Outer and hole polygons of shape ``name`` with size ``s``, centred on its bounding box."""
    h = 0.5 * s
    if name == "square":
        return [_box_local(s, s)], []
    if name == "rectangle":
        return [_box_local(s, 0.55 * s)], []
    if name == "hexagon":
        ang = np.arange(6) * (math.pi / 3.0)
        return [np.stack([h * np.cos(ang), h * np.sin(ang)], axis=1)], []
    if name == "circle":
        return [_ellipse_local(h, h)], []
    if name == "ellipse":
        return [_ellipse_local(h, 0.3 * s)], []
    if name == "l_shape":
        t = 0.35 * s
        pts = [(-h, -h), (-h + t, -h), (-h + t, h - t), (h, h - t), (h, h), (-h, h)]
        return [np.array(pts, dtype=np.float64)], []
    if name == "u_shape":
        v, a, d = 0.4 * s, 0.28 * s, 0.55 * s
        pts = [
            (-h, -v),
            (-h + a, -v),
            (-h + a, -v + d),
            (h - a, -v + d),
            (h - a, -v),
            (h, -v),
            (h, v),
            (-h, v),
        ]
        return [np.array(pts, dtype=np.float64)], []
    if name == "brace":
        bh, tb, bl = 0.16 * s, 0.08 * s, 0.24 * s
        pts = [
            (-h, -bh),
            (-h + bl, -bh),
            (-h + bl, -tb),
            (h - bl, -tb),
            (h - bl, -bh),
            (h, -bh),
            (h, bh),
            (h - bl, bh),
            (h - bl, tb),
            (-h + bl, tb),
            (-h + bl, bh),
            (-h, bh),
        ]
        return [np.array(pts, dtype=np.float64)], []
    if name == "merged_ellipses":
        polys = [
            _ellipse_local(a, b, math.radians(deg), cx, cy)
            for cx, cy, a, b, deg in _MERGED_ELLIPSES
        ]
        allp = np.concatenate(polys, axis=0)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        scale = s / float(np.max(hi - lo))
        mid = 0.5 * (lo + hi)
        return [(p - mid) * scale for p in polys], []
    if name == "washer":
        return [_ellipse_local(h, h)], [_ellipse_local(0.225 * s, 0.225 * s)]
    raise ValueError(f"unknown shape name {name!r}; valid names: {', '.join(SHAPE_NAMES)}")


def make_part(
    name: str, *, center_xy: tuple[float, float], size_px: float, angle_rad: float = 0.0
) -> PartShape:
    """Build one part of a named shape class.

    Parameters
    ----------
    name : str
        One of `SHAPE_NAMES`:

        - ``square``: side ``size_px``.
        - ``rectangle``: ``size_px x 0.55 size_px``.
        - ``hexagon``: regular, circumdiameter ``size_px``.
        - ``circle``: diameter ``size_px`` (720-gon).
        - ``ellipse``: axes ``size_px x 0.6 size_px``.
        - ``l_shape``: ``size_px x size_px`` L, legs ``0.35 size_px`` thick.
        - ``u_shape``: ``size_px x 0.8 size_px`` U, arms ``0.28 size_px`` thick, gap
          ``0.44 size_px`` wide and ``0.55 size_px`` deep.
        - ``brace``: bar of length ``size_px`` and thickness ``0.16 size_px`` with end blocks
          ``0.24 size_px`` long and ``0.32 size_px`` wide; the central 52 % is a plain bar.
        - ``merged_ellipses``: union of five fixed overlapping ellipses, bounding box longest
          side ``size_px``.
        - ``washer``: outer diameter ``size_px``, concentric hole diameter ``0.45 size_px``.
    center_xy : tuple of float
        ``(x, y)`` in image px of the centre of the shape's unrotated bounding box.
    size_px : float
        Overall extent (long side / diameter) in image px; must be positive.
    angle_rad : float, optional
        Rotation about the centre in radians, positive turning +x toward +y (clockwise on
        screen, since y points down).

    Returns
    -------
    PartShape
        Polygons as read-only (N, 2) float64 arrays of ``x, y`` image px.

    Raises
    ------
    ValueError
        If ``name`` is unknown, or ``size_px``, ``center_xy`` or ``angle_rad`` is not a
        finite number (``size_px`` must also be positive).
    """
    if name not in SHAPE_CLASSES:
        raise ValueError(f"unknown shape name {name!r}; valid names: {', '.join(SHAPE_NAMES)}")
    size = float(size_px)
    if not (math.isfinite(size) and size > 0.0):
        raise ValueError(f"size_px must be a positive finite number, got {size_px!r}")
    cx, cy = (float(v) for v in center_xy)
    ang = float(angle_rad)
    if not all(math.isfinite(v) for v in (cx, cy, ang)):
        raise ValueError("center_xy and angle_rad must be finite")
    outers, holes = _local_shape(name, size)
    c, s = math.cos(ang), math.sin(ang)
    rot = np.array([[c, s], [-s, c]], dtype=np.float64)  # row-vector form of [[c,-s],[s,c]]
    off = np.array([cx, cy], dtype=np.float64)

    def place(p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Rotate about the origin, then translate to the centre."""
        return _readonly(p @ rot + off)

    return PartShape(
        name=name, outers=tuple(place(p) for p in outers), holes=tuple(place(p) for p in holes)
    )


# --------------------------------------------------------------------------- rasterisation


def _to_hr(pts: NDArray[np.float64], ss: int) -> NDArray[np.float64]:
    """Map image px coordinates to high-res pixel-centre coordinates."""
    return (pts + 0.5) * ss - 0.5


def _fill_polygon(mask: NDArray[np.bool_], poly: NDArray[np.float64], value: bool) -> None:
    """Set pixels whose centres are inside ``poly`` to ``value`` (even-odd, half-open rule)."""
    # Row r is crossed by an edge when ymin <= r < ymax; column c is filled when xl <= c < xr.
    h, w = mask.shape
    if poly.shape[0] < 3:
        return
    x0, y0 = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    ylo, yhi = np.minimum(y0, y1), np.maximum(y0, y1)
    r0 = np.clip(np.ceil(ylo), 0, h).astype(np.int64)
    r1 = np.clip(np.ceil(yhi), 0, h).astype(np.int64)
    k = np.maximum(r1 - r0, 0)
    total = int(k.sum())
    if total == 0:
        return
    e = np.repeat(np.arange(k.size), k)
    first = np.cumsum(k) - k
    rows = r0[e] + (np.arange(total) - first[e])
    dy = y1[e] - y0[e]  # never zero: horizontal edges span no rows
    xs = x0[e] + (rows - y0[e]) * ((x1[e] - x0[e]) / dy)
    order = np.lexsort((xs, rows))
    rows, xs = rows[order], xs[order]
    if rows.size % 2:  # cannot happen for a closed polygon; guard against degenerate input
        return
    ra = rows[0::2]
    ca = np.clip(np.ceil(xs[0::2]), 0, w).astype(np.int64)
    cb = np.clip(np.ceil(xs[1::2]), 0, w).astype(np.int64)
    keep = cb > ca
    for r, a, b in zip(ra[keep].tolist(), ca[keep].tolist(), cb[keep].tolist(), strict=True):
        mask[r, a:b] = value


def _hr_bbox(
    polys: Sequence[NDArray[np.float64]], hr_h: int, hr_w: int
) -> tuple[int, int, int, int] | None:
    """Clipped half-open high-res bbox ``(y0, y1, x0, x1)`` of ``polys`` (hr coords), or None."""
    allp = np.concatenate([p for p in polys if p.size], axis=0)
    lo = np.floor(allp.min(axis=0)) - 1
    hi = np.ceil(allp.max(axis=0)) + 2
    x0, y0 = int(max(lo[0], 0)), int(max(lo[1], 0))
    x1, y1 = int(min(hi[0], hr_w)), int(min(hi[1], hr_h))
    if x1 <= x0 or y1 <= y0:
        return None
    return y0, y1, x0, x1


def _merge_boxes(boxes: list[tuple[int, int, int, int]]) -> list[tuple[int, int, int, int]]:
    """Merge overlapping or touching half-open boxes until they are pairwise disjoint."""
    out = list(boxes)
    changed = True
    while changed:
        changed = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if a[0] <= b[1] and b[0] <= a[1] and a[2] <= b[3] and b[2] <= a[3]:
                    out[i] = (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))
                    del out[j]
                    changed = True
                    break
            if changed:
                break
    return out


def _extract_contours(
    mask_hr: NDArray[np.bool_], box: tuple[int, int, int, int], ss: int
) -> tuple[list[NDArray[np.float64]], list[bool]]:
    """Boundary polylines (image px) of the mask inside ``box`` and whether each is outer."""
    y0, y1, x0, x1 = box
    crop = np.ascontiguousarray(mask_hr[y0:y1, x0:x1]).view(np.uint8)
    padded = cv2.copyMakeBorder(crop, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    found, hier = cv2.findContours(padded, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    polys: list[NDArray[np.float64]] = []
    is_outer: list[bool] = []
    for i, cnt in enumerate(found):
        pix = cnt.reshape(-1, 2).astype(np.float64)
        pix[:, 0] += x0 - 1
        pix[:, 1] += y0 - 1
        outer = bool(hier[0][i][3] < 0)
        pix = _debias_contour(pix, outer)
        polys.append((pix + 0.5) / ss - 0.5)
        is_outer.append(outer)
    return polys, is_outer


def _debias_contour(pix: NDArray[np.float64], outer: bool) -> NDArray[np.float64]:
    """Push border-pixel centres (hr px) outward by their mean half-pixel inset."""
    n = pix.shape[0]
    if n < 8:
        return pix
    xs, ys = pix[:, 0], pix[:, 1]
    area2 = float(np.sum(xs * np.roll(ys, -1) - np.roll(xs, -1) * ys))
    if abs(area2) < 8.0:
        return pix
    k = 3
    t = np.roll(pix, -k, axis=0) - np.roll(pix, k, axis=0)
    tn = np.hypot(t[:, 0], t[:, 1])
    tn[tn == 0] = 1.0
    t /= tn[:, None]
    # Outward normal of a positively oriented polygon is (ty, -tx).
    sign = 1.0 if area2 > 0 else -1.0
    if not outer:
        sign = -sign
    nx, ny = sign * t[:, 1], -sign * t[:, 0]
    # Border pixels of a straight edge sit uniformly in [0, max(|nx|, |ny|)) inside it.
    shift = 0.5 * np.maximum(np.abs(nx), np.abs(ny))
    return np.stack([xs + shift * nx, ys + shift * ny], axis=1)


# --------------------------------------------------------------------------- scene


@dataclass(frozen=True, eq=False)
class Scene:
    """A rendered image together with its exact geometry.

    Attributes
    ----------
    image : ndarray, (H, W) uint8 or (H, W, 3) uint8
        Grey image, or BGR when rendered with ``color=True``.  Read-only.
    parts : tuple of PartShape
        The parts that were rendered.
    contours : tuple of ndarray, each (N, 2) float64
        Closed boundary polylines of the union of all parts, outer *and* hole boundaries,
        ``x, y`` image px, one vertex per high-resolution boundary pixel (spacing 1/ss to
        1.41/ss px), accurate to about ``0.5 / ss`` px.
    outer_contours : tuple of ndarray, each (N, 2) float64
        The outer boundaries only (subset of `contours`).
    mask_hr : ndarray, (H * ss, W * ss) bool
        High-resolution truth mask: True where the high-res pixel centre is inside a part
        (holes excluded).  Read-only.
    supersample : int
        The supersample factor ``ss``.
    """

    image: NDArray[np.uint8]
    parts: tuple[PartShape, ...]
    contours: tuple[NDArray[np.float64], ...]
    outer_contours: tuple[NDArray[np.float64], ...]
    mask_hr: NDArray[np.bool_]
    supersample: int
    _verts: NDArray[np.float64] = field(init=False, repr=False)
    _start: NDArray[np.int64] = field(init=False, repr=False)
    _length: NDArray[np.int64] = field(init=False, repr=False)
    _local: NDArray[np.int64] = field(init=False, repr=False)
    _step: NDArray[np.float64] = field(init=False, repr=False)
    _normal_cache: NDArray[np.float64] | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        """Concatenate the contours into flat arrays for vectorised queries."""
        cs = [np.asarray(c, dtype=np.float64).reshape(-1, 2) for c in self.contours]
        cs = [c for c in cs if c.shape[0] > 0]
        if cs:
            verts = np.concatenate(cs, axis=0)
            lens = np.array([c.shape[0] for c in cs], dtype=np.int64)
        else:
            verts = np.zeros((0, 2), dtype=np.float64)
            lens = np.zeros(0, dtype=np.int64)
        starts = np.cumsum(lens) - lens
        start = np.repeat(starts, lens)
        length = np.repeat(lens, lens)
        local = np.arange(verts.shape[0], dtype=np.int64) - start
        nxt = verts[start + (local + 1) % np.maximum(length, 1)] if verts.size else verts
        step = np.hypot(*(nxt - verts).T) if verts.size else np.zeros(0, dtype=np.float64)
        object.__setattr__(self, "_verts", verts)
        object.__setattr__(self, "_start", start)
        object.__setattr__(self, "_length", length)
        object.__setattr__(self, "_local", local)
        object.__setattr__(self, "_step", np.asarray(step, dtype=np.float64))
        object.__setattr__(self, "_normal_cache", None)

    @property
    def size_hw(self) -> tuple[int, int]:
        """Image size ``(H, W)`` in px."""
        return int(self.image.shape[0]), int(self.image.shape[1])

    def true_mask(self) -> NDArray[np.bool_]:
        """Truth mask at image resolution.

        Returns
        -------
        ndarray, (H, W) bool
            True where the pixel centre is inside the part (holes excluded): the high-res
            pixel at index ``r * ss + ss // 2, c * ss + ss // 2`` (the one containing the
            centre, ties broken downward/rightward) is sampled.
        """
        ss = self.supersample
        off = ss // 2
        return np.ascontiguousarray(self.mask_hr[off::ss, off::ss])

    def _nearest(self, points_xy: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Points as (N, 2) float64 and the global index of each one's nearest contour vertex."""
        pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
        return pts, _nearest_index(pts, self._verts)

    def boundary_distance(self, points_xy: ArrayLike) -> NDArray[np.float64]:
        """Distance from each point to the nearest true boundary.

        Parameters
        ----------
        points_xy : array_like, (N, 2) or (2,)
            Query points ``x, y`` in image px.

        Returns
        -------
        ndarray, (N,) float64
            Unsigned distance in image px to the nearest contour (outer or hole), measured to
            the polyline segments adjacent to the nearest contour vertex.  ``inf`` if the
            scene has no boundary.
        """
        pts, idx = self._nearest(points_xy)
        if self._verts.shape[0] == 0:
            return np.full(pts.shape[0], np.inf, dtype=np.float64)
        v = self._verts
        start, length, local = self._start[idx], self._length[idx], self._local[idx]
        prv = start + (local - 1) % length
        nxt = start + (local + 1) % length
        d = np.minimum(_seg_dist(pts, v[prv], v[idx]), _seg_dist(pts, v[idx], v[nxt]))
        return np.asarray(d, dtype=np.float64)

    def boundary_normal_angle(self, points_xy: ArrayLike) -> NDArray[np.float64]:
        """Axial angle of the true surface normal at the boundary point nearest each point.

        Parameters
        ----------
        points_xy : array_like, (N, 2) or (2,)
            Query points ``x, y`` in image px.

        Returns
        -------
        ndarray, (N,) float64
            Normal direction in radians in ``[0, pi)`` (``atan2(ny, nx)`` mod pi, image axes)
            at the contour vertex nearest each point.  Where a part polygon edge runs within
            ``1.5 / ss`` px of that vertex, the normal is that edge's exact normal (a 720-gon
            circle is within 0.25 deg of the analytic circle); elsewhere (e.g. where a part is
            clipped by the image edge, or for a `Scene` built without parts) the tangent is
            the principal axis of the contour vertices within 1.5 px of arc either side,
            rotated by 90 degrees.  ``nan`` if the scene has no boundary.
        """
        pts, idx = self._nearest(points_xy)
        if self._verts.shape[0] == 0:
            return np.full(pts.shape[0], np.nan, dtype=np.float64)
        ang = self._vertex_normals()[idx]
        miss = np.isnan(ang)
        if np.any(miss):
            ang[miss] = self._pca_normals(idx[miss])
        return np.asarray(ang, dtype=np.float64)

    def _vertex_normals(self) -> NDArray[np.float64]:
        """Cached exact polygon-edge normal per contour vertex (nan where no edge is close)."""
        if self._normal_cache is None:
            v = self._verts
            out = np.full(v.shape[0], np.nan, dtype=np.float64)
            dense, e_prev, e_this, ea, eb = _dense_edges(self.parts)
            if dense.shape[0] and v.shape[0]:
                j = _nearest_index(v, dense)
                d_prev = _seg_dist(v, ea[e_prev[j]], eb[e_prev[j]])
                d_this = _seg_dist(v, ea[e_this[j]], eb[e_this[j]])
                edge = np.where(d_prev < d_this, e_prev[j], e_this[j])
                dist = np.minimum(d_prev, d_this)
                t = eb[edge] - ea[edge]
                normal = np.mod(np.arctan2(t[:, 1], t[:, 0]) + 0.5 * math.pi, math.pi)
                normal = np.where(normal >= math.pi, 0.0, normal)
                ok = dist <= 1.5 / self.supersample
                out[ok] = normal[ok]
            out.setflags(write=False)
            object.__setattr__(self, "_normal_cache", out)
        assert self._normal_cache is not None
        return self._normal_cache.copy()

    def _pca_normals(self, idx: NDArray[np.int64]) -> NDArray[np.float64]:
        """Normal angles from the principal axis of contour vertices around ``idx``."""
        n = idx.shape[0]
        ss = self.supersample
        half = math.ceil(_NORMAL_ARC_PX * ss) + 1
        offs = np.arange(-half, half + 1, dtype=np.int64)
        start, length, local = self._start[idx], self._length[idx], self._local[idx]
        win = start[:, None] + (local[:, None] + offs[None, :]) % length[:, None]
        wpts = self._verts[win]  # (N, 2*half+1, 2)
        steps = self._step[win]  # arc length from win[:, j] to win[:, j + 1]
        fwd = np.cumsum(steps[:, half:-1], axis=1)
        bwd = np.cumsum(steps[:, half - 1 :: -1], axis=1)[:, ::-1]
        arc = np.concatenate([bwd, np.zeros((n, 1)), fwd], axis=1)
        wgt = (arc <= _NORMAL_ARC_PX + 1e-9).astype(np.float64)
        mean = np.einsum("nk,nkd->nd", wgt, wpts) / wgt.sum(axis=1, keepdims=True)
        dx = wpts[:, :, 0] - mean[:, 0:1]
        dy = wpts[:, :, 1] - mean[:, 1:2]
        sxx = np.sum(wgt * dx * dx, axis=1)
        syy = np.sum(wgt * dy * dy, axis=1)
        sxy = np.sum(wgt * dx * dy, axis=1)
        tangent = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
        ang = np.mod(tangent + 0.5 * math.pi, math.pi)
        return np.asarray(np.where(ang >= math.pi, 0.0, ang), dtype=np.float64)

    def overlap_area_px(self, polygon_xy: ArrayLike) -> float:
        """Area of the intersection of a polygon with the true part.

        Parameters
        ----------
        polygon_xy : array_like, (K, 2)
            Closed simple polygon (e.g. a rotated finger rectangle, K = 4), ``x, y`` image px.

        Returns
        -------
        float
            Intersection area in image px^2, rasterised on the high-res grid (count of
            high-res pixels whose centres are inside both, divided by ``ss**2``).  Parts of the
            polygon outside the image contribute nothing.
        """
        poly = np.asarray(polygon_xy, dtype=np.float64).reshape(-1, 2)
        if poly.shape[0] < 3 or not np.all(np.isfinite(poly)):
            return 0.0
        ss = self.supersample
        hr = _to_hr(poly, ss)
        box = _hr_bbox([hr], self.mask_hr.shape[0], self.mask_hr.shape[1])
        if box is None:
            return 0.0
        y0, y1, x0, x1 = box
        win = np.zeros((y1 - y0, x1 - x0), dtype=np.bool_)
        _fill_polygon(win, hr - np.array([x0, y0], dtype=np.float64), True)
        count = int(np.count_nonzero(win & self.mask_hr[y0:y1, x0:x1]))
        return count / float(ss * ss)


def _nearest_index(pts: NDArray[np.float64], refs: NDArray[np.float64]) -> NDArray[np.int64]:
    """Index into ``refs`` (M, 2) of the nearest reference point to each of ``pts`` (N, 2)."""
    n, m = pts.shape[0], refs.shape[0]
    idx = np.zeros(n, dtype=np.int64)
    if m == 0 or n == 0:
        return idx
    mid = refs.mean(axis=0)
    rc = refs - mid
    pc = pts - mid
    rr = np.einsum("ij,ij->i", rc, rc)
    chunk = max(1, _DIST_CHUNK_ELEMS // m)
    for i in range(0, n, chunk):
        d2 = rr[None, :] - 2.0 * (pc[i : i + chunk] @ rc.T)  # |p|^2 omitted: constant per row
        idx[i : i + chunk] = np.argmin(d2, axis=1)
    return idx


def _dense_edges(
    parts: Sequence[PartShape],
) -> tuple[
    NDArray[np.float64],
    NDArray[np.int64],
    NDArray[np.int64],
    NDArray[np.float64],
    NDArray[np.float64],
]:
    """Part polygon edges sampled every <= 1 px: samples, edge before/after each, edge ends."""
    dense: list[NDArray[np.float64]] = []
    prev_l: list[NDArray[np.int64]] = []
    this_l: list[NDArray[np.int64]] = []
    a_l: list[NDArray[np.float64]] = []
    b_l: list[NDArray[np.float64]] = []
    base = 0
    for part in parts:
        for poly in (*part.outers, *part.holes):
            p = np.asarray(poly, dtype=np.float64).reshape(-1, 2)
            ne = p.shape[0]
            if ne < 3:
                continue
            q = np.roll(p, -1, axis=0)
            k = np.maximum(np.ceil(np.hypot(*(q - p).T)).astype(np.int64), 1)
            e = np.repeat(np.arange(ne), k)
            j = np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k)
            frac = (j / k[e])[:, None]
            dense.append(p[e] + frac * (q[e] - p[e]))
            this_l.append(base + e)
            prev_l.append(base + np.where(j == 0, (e - 1) % ne, e))
            a_l.append(p)
            b_l.append(q)
            base += ne
    if not dense:
        z2 = np.zeros((0, 2), dtype=np.float64)
        zi = np.zeros(0, dtype=np.int64)
        return z2, zi, zi, z2, z2
    return (
        np.concatenate(dense),
        np.concatenate(prev_l),
        np.concatenate(this_l),
        np.concatenate(a_l),
        np.concatenate(b_l),
    )


def _seg_dist(
    p: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Row-wise distance from points ``p`` to segments ``a``-``b`` (all (N, 2))."""
    ab = b - a
    ap = p - a
    den = np.einsum("ij,ij->i", ab, ab)
    t = np.einsum("ij,ij->i", ap, ab) / np.where(den > 0, den, 1.0)
    t = np.clip(t, 0.0, 1.0)
    q = a + t[:, None] * ab
    return np.asarray(np.hypot(p[:, 0] - q[:, 0], p[:, 1] - q[:, 1]), dtype=np.float64)


# BGR tints with unit grey weight (0.114 B + 0.587 G + 0.299 R = 1): warm part, cool background.
_PART_TINT = np.array([0.80, 1.00, 1.20]) / (0.114 * 0.80 + 0.587 * 1.00 + 0.299 * 1.20)
_BG_TINT = np.array([1.15, 1.00, 0.90]) / (0.114 * 1.15 + 0.587 * 1.00 + 0.299 * 0.90)


def render_scene(
    parts: Sequence[PartShape],
    *,
    size_hw: tuple[int, int] = (480, 640),
    part_level: float = 200.0,
    background_level: float = 50.0,
    light_gradient: float = 0.0,
    noise_sigma: float = 0.0,
    blur_sigma_px: float = 0.0,
    color: bool = False,
    seed: int = 0,
    supersample: int = 8,
) -> Scene:
    """Render parts into a synthetic camera image with exact ground truth.

    Parameters
    ----------
    parts : sequence of PartShape
        Parts to draw (may be empty; may overlap; may extend past the image edge).
    size_hw : tuple of int, optional
        Image size ``(H, W)`` in px.
    part_level, background_level : float, optional
        Grey levels (0..255) of the part and the background before illumination.  A dark part
        is simply ``part_level < background_level``.
    light_gradient : float, optional
        Both levels are multiplied by the illumination field
        ``1 + g (x / W - 0.5) + 0.5 g (y / H - 0.5)`` (x, y pixel coordinates).
    noise_sigma : float, optional
        Standard deviation of additive Gaussian noise, grey levels, added after the blur.
    blur_sigma_px : float, optional
        Gaussian blur sigma in image px (none if 0).
    color : bool, optional
        Return a BGR image: warm part tint, cool background tint, with the same grey value
        (``cv2.cvtColor(..., COLOR_BGR2GRAY)`` matches the grey rendering to about 1 level,
        except where a channel clips); the noise is shared by the three channels.
    seed : int, optional
        Seed for ``np.random.default_rng``; same inputs and seed give identical bytes.
    supersample : int, optional
        High-resolution factor ``ss`` for coverage and truth.

    Returns
    -------
    Scene
        Image (H, W) or (H, W, 3) uint8 plus truth geometry.

    Raises
    ------
    ValueError
        On a non-positive image size or supersample, negative noise or blur, non-finite
        levels, or a part with non-finite coordinates.
    """
    h, w = (int(v) for v in size_hw)
    ss = int(supersample)
    if h <= 0 or w <= 0:
        raise ValueError(f"size_hw must be positive, got {size_hw!r}")
    if ss < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample!r}")
    if not (noise_sigma >= 0.0 and blur_sigma_px >= 0.0):
        raise ValueError("noise_sigma and blur_sigma_px must be >= 0")
    levels = (part_level, background_level, light_gradient, noise_sigma, blur_sigma_px)
    if not all(math.isfinite(float(v)) for v in levels):
        raise ValueError("levels, light_gradient, noise_sigma and blur_sigma_px must be finite")
    hr_h, hr_w = h * ss, w * ss

    mask_hr = np.zeros((hr_h, hr_w), dtype=np.bool_)
    boxes: list[tuple[int, int, int, int]] = []
    for part in parts:
        outers = [_to_hr(np.asarray(p, dtype=np.float64).reshape(-1, 2), ss) for p in part.outers]
        holes = [_to_hr(np.asarray(p, dtype=np.float64).reshape(-1, 2), ss) for p in part.holes]
        if not any(p.shape[0] >= 3 for p in outers):
            continue
        if not all(np.all(np.isfinite(p)) for p in outers + holes):
            raise ValueError(f"part {part.name!r} has non-finite coordinates")
        box = _hr_bbox(outers, hr_h, hr_w)
        if box is None:
            continue
        y0, y1, x0, x1 = box
        org = np.array([x0, y0], dtype=np.float64)
        local = np.zeros((y1 - y0, x1 - x0), dtype=np.bool_)
        for p in outers:
            if p.shape[0] >= 3:
                single = np.zeros_like(local)
                _fill_polygon(single, p - org, True)
                local |= single
        for p in holes:
            _fill_polygon(local, p - org, False)
        mask_hr[y0:y1, x0:x1] |= local
        boxes.append(box)
    mask_hr.setflags(write=False)

    # Coverage fraction per image pixel, computed only inside (block-aligned) part boxes.
    cover = np.zeros((h, w), dtype=np.float32)
    contours: list[NDArray[np.float64]] = []
    outer_contours: list[NDArray[np.float64]] = []
    for y0, y1, x0, x1 in _merge_boxes(boxes):
        by0, by1 = y0 // ss, -(-y1 // ss)
        bx0, bx1 = x0 // ss, -(-x1 // ss)
        block = mask_hr[by0 * ss : by1 * ss, bx0 * ss : bx1 * ss].astype(np.float32)
        cover[by0:by1, bx0:bx1] = cv2.resize(
            block, (bx1 - bx0, by1 - by0), interpolation=cv2.INTER_AREA
        )
        polys, outer_flags = _extract_contours(mask_hr, (y0, y1, x0, x1), ss)
        for poly, is_outer in zip(polys, outer_flags, strict=True):
            ro = _readonly(poly)
            contours.append(ro)
            if is_outer:
                outer_contours.append(ro)

    g = float(light_gradient)
    xs = np.arange(w, dtype=np.float64) / w - 0.5
    ys = np.arange(h, dtype=np.float64) / h - 0.5
    illum = 1.0 + g * xs[None, :] + 0.5 * g * ys[:, None]
    f = cover.astype(np.float64)
    pl, bl = float(part_level), float(background_level)
    if color:
        img = illum[:, :, None] * (
            bl * _BG_TINT[None, None, :] + f[:, :, None] * (pl * _PART_TINT - bl * _BG_TINT)
        )
    else:
        img = illum * (bl + f * (pl - bl))
    if blur_sigma_px > 0.0:
        img = np.asarray(
            cv2.GaussianBlur(
                img,
                (0, 0),
                sigmaX=float(blur_sigma_px),
                sigmaY=float(blur_sigma_px),
                borderType=cv2.BORDER_REFLECT_101,
            ),
            dtype=np.float64,
        )
    if noise_sigma > 0.0:
        rng = np.random.default_rng(seed)
        noise = rng.standard_normal((h, w)) * float(noise_sigma)
        img = img + (noise[:, :, None] if color else noise)
    image = np.clip(np.rint(img), 0.0, 255.0).astype(np.uint8)
    image.setflags(write=False)
    return Scene(
        image=image,
        parts=tuple(parts),
        contours=tuple(contours),
        outer_contours=tuple(outer_contours),
        mask_hr=mask_hr,
        supersample=ss,
    )


def demo_scene(
    name: str,
    *,
    size_hw: tuple[int, int] = (480, 640),
    angle_rad: float = 0.3,
    scale: float = 1.0,
    bright: bool = True,
    noise_sigma: float = 2.0,
    blur_sigma_px: float = 0.8,
    seed: int = 0,
) -> Scene:
    """One part of a named shape class, centred in the image.

    Parameters
    ----------
    name : str
        One of `SHAPE_NAMES`.
    size_hw : tuple of int, optional
        Image size ``(H, W)`` in px.
    angle_rad : float, optional
        Part rotation in radians.
    scale : float, optional
        The part's ``size_px`` is ``0.45 * min(H, W) * scale`` (216 px at 640 x 480).
    bright : bool, optional
        Bright part (200 on 50) if True, dark part (40 on 190) otherwise.
    noise_sigma, blur_sigma_px : float, optional
        Passed to `render_scene`.
    seed : int, optional
        Noise seed.

    Returns
    -------
    Scene
        Grey scene at supersample 8, centre ``((W - 1) / 2, (H - 1) / 2)``.
    """
    h, w = (int(v) for v in size_hw)
    part = make_part(
        name,
        center_xy=((w - 1) / 2.0, (h - 1) / 2.0),
        size_px=0.45 * min(h, w) * float(scale),
        angle_rad=angle_rad,
    )
    part_level, background_level = (200.0, 50.0) if bright else (40.0, 190.0)
    return render_scene(
        [part],
        size_hw=(h, w),
        part_level=part_level,
        background_level=background_level,
        noise_sigma=noise_sigma,
        blur_sigma_px=blur_sigma_px,
        seed=seed,
    )
