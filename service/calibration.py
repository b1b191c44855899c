"""Image pixels to table millimetres: the per-camera mapping and the checkerboard calibration.

The table frame: its origin and X axis come from the calibration (by default the checkerboard
inner corner nearest the image's bottom-left, X along the board's row towards the image's
right), Y lies in the table plane, and Z points up towards the camera (right-handed). Angles
about the table normal run from +X towards +Y.

A mapping is given one of two ways (``[cameras.NAME]`` in the service TOML):

- ``table_from_image``: a 3x3 homography from pixels to table mm (no lens distortion), or
- ``camera_matrix`` (3x3 K), ``dist_coeffs`` (OpenCV order k1, k2, p1, p2[, k3...]) and the
  table's pose in the camera, ``camera_from_table_rvec`` (Rodrigues, rad) and
  ``camera_from_table_tvec_mm``, from which the homography of undistorted pixels is derived.
  Distortion is removed from the points mapped (``cv2.undistortPoints``), never from frames.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from quadgrasp_client.errors import ProtocolError
from quadgrasp_client.protocol import check_name

from service.errors import ConfigError, GraspServiceError

FloatArray = NDArray[np.float64]


class UnmappablePointError(GraspServiceError, ValueError):
    """A point the mapping cannot take to the other plane: beyond its horizon (the plane's
    image there is behind the camera), or where the mapping degenerates."""


# Half the step of the numerical Jacobian for the local scale, px.
_SCALE_STEP_PX = 0.5


def _matrix(owner: str, value: Any, shape: tuple[int, ...]) -> FloatArray:
    """A finite float64 array of this shape from nested lists, or ConfigError."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(owner, f"must be numbers of shape {shape}: {exc}") from exc
    if arr.shape != shape:
        raise ConfigError(owner, f"must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ConfigError(owner, "must be finite numbers")
    return arr


def _intrinsics(value: Any) -> FloatArray:
    """A camera matrix K, or ConfigError."""
    k = _matrix("camera_matrix", value, (3, 3))
    if not (k[0, 0] > 0 and k[1, 1] > 0 and np.array_equal(k[2], [0.0, 0.0, 1.0])):
        raise ConfigError(
            "camera_matrix", "must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], fx, fy > 0"
        )
    return k


def _coefficients(value: Any) -> FloatArray:
    """Distortion coefficients as a flat float64 array, or ConfigError."""
    try:
        return np.asarray(value, np.float64).ravel()
    except (TypeError, ValueError) as exc:
        raise ConfigError("dist_coeffs", f"must be numbers: {exc}") from exc


def lens_model(camera_matrix: Any, dist_coeffs: Any = None) -> tuple[FloatArray, FloatArray]:
    """A checked lens model: K (3, 3) and its distortion coefficients (N,) (five zeros when
    ``dist_coeffs`` is None); ConfigError naming ``camera_matrix`` or ``dist_coeffs``."""
    k = _intrinsics(camera_matrix)
    d = np.zeros(5) if dist_coeffs is None else _coefficients(dist_coeffs)
    if d.ndim != 1 or d.size not in (4, 5, 8, 12, 14):
        raise ConfigError("dist_coeffs", f"must have 4, 5, 8, 12 or 14 values, got {d}")
    return k, _matrix("dist_coeffs", d, d.shape)


def _toml(value: Any) -> str:
    """A configuration value as the file spells it (``true``, ``"1"``), for messages."""
    return json.dumps(value, default=str)


def _check_toml_array(owner: str, value: Any, shape: tuple[int | None, ...]) -> None:
    """ConfigError unless a configuration value is lists nested as ``shape`` (None: any
    length) of numbers. Stricter than numpy, which reads ``true`` and ``"1"`` as numbers."""
    if isinstance(value, np.ndarray):
        value = value.tolist()

    def fits(v: Any, sh: tuple[int | None, ...]) -> bool:
        if not sh:
            return not isinstance(v, list | tuple)
        ok = isinstance(v, list | tuple) and sh[0] in (None, len(v))
        return ok and all(fits(item, sh[1:]) for item in v)

    def leaves(v: Any) -> list[Any]:
        return [x for item in v for x in leaves(item)] if isinstance(v, list | tuple) else [v]

    if not fits(value, shape):
        if shape == (None,):
            raise ConfigError(owner, f"must be a list of numbers, got {_toml(value)}")
        rows = f"{shape[0]} lists of {shape[1]} numbers" if len(shape) == 2 else ""
        what = rows or f"a list of {shape[0]} numbers"
        raise ConfigError(owner, f"must have shape {shape} ({what}), got {_toml(value)}")
    for leaf in leaves(value):
        if isinstance(leaf, bool | np.bool_) or not isinstance(leaf, int | float | np.number):
            raise ConfigError(owner, f"must hold numbers only, got {_toml(leaf)} in {_toml(value)}")


def _singular(h: FloatArray) -> bool:
    """Whether a finite 3x3 homography is (numerically) singular."""
    det = float(np.linalg.det(h))
    return not math.isfinite(det) or abs(det) < 1e-12 * max(float(np.abs(h).max()), 1.0) ** 3


def _points(points: Any) -> FloatArray:
    """(N, 2) float64 from anything array-like of points."""
    return np.asarray(points, np.float64).reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class TableMapping:
    """How one camera's pixels map onto the table plane, in millimetres.

    Parameters
    ----------
    table_from_image : numpy.ndarray
        (3, 3) float64 homography from (undistorted) pixel coordinates (x = column, y = row) to
        table mm, normalised so that its last element is 1.
    camera_matrix : numpy.ndarray or None
        (3, 3) intrinsics K, when the lens is modelled; then pixels are undistorted first.
    dist_coeffs : numpy.ndarray or None
        (N,) OpenCV distortion coefficients (k1, k2, p1, p2[, k3, ...]); needs ``camera_matrix``.
    pose : (numpy.ndarray, numpy.ndarray) or None
        ``camera_from_table`` (Rodrigues rvec rad, tvec mm) when the mapping was derived from it
        (kept to write the configuration back as given).
    frame : str
        Name of the table frame, reported with every grasp in mm. Default ``"table"``.
    """

    table_from_image: FloatArray
    camera_matrix: FloatArray | None = None
    dist_coeffs: FloatArray | None = None
    pose: tuple[FloatArray, FloatArray] | None = None
    frame: str = "table"

    def __post_init__(self) -> None:
        h = _matrix("table_from_image", self.table_from_image, (3, 3))
        det = float(np.linalg.det(h))
        if _singular(h):
            raise ConfigError("table_from_image", "is singular: it must map pixels onto a plane")
        if h[2, 2] == 0.0:
            raise ConfigError("table_from_image", "its last element must not be 0")
        # Image y runs down and table Y up (Z up to the camera): a right-handed table frame
        # mirrors the image, so the Jacobian's determinant, whose sign is that of det(H)
        # wherever w > 0, is negative. A positive one would mirror every angle and region.
        if det > 0.0:
            raise ConfigError(
                "table_from_image",
                "gives a left-handed table frame (seen from the camera, Y must be a quarter "
                "turn anticlockwise from X, e.g. X along the image's right and Y up it)",
            )
        # Scaled by a positive factor only: the sign of the projective w is what tells the
        # points in front of the camera (w > 0, see from_camera) from those beyond the horizon.
        object.__setattr__(self, "table_from_image", h / abs(h[2, 2]))
        if self.camera_matrix is None:
            if self.dist_coeffs is not None:
                raise ConfigError("dist_coeffs", "needs camera_matrix")
        else:
            k, d = lens_model(self.camera_matrix, self.dist_coeffs)
            object.__setattr__(self, "camera_matrix", k)
            object.__setattr__(self, "dist_coeffs", d)
        try:
            check_name("frame", self.frame)
        except ProtocolError as exc:
            raise ConfigError("frame", str(exc)) from exc

    # -- construction ----------------------------------------------------------------------

    @staticmethod
    def from_camera(
        camera_matrix: Any,
        *,
        dist_coeffs: Any = None,
        camera_from_table_rvec: Any,
        camera_from_table_tvec_mm: Any,
        frame: str = "table",
    ) -> TableMapping:
        """The mapping of a modelled camera whose pose over the table is known.

        Parameters
        ----------
        camera_matrix : array-like
            (3, 3) intrinsics K, px.
        dist_coeffs : array-like, optional
            OpenCV distortion coefficients; default none.
        camera_from_table_rvec : array-like
            (3,) Rodrigues rotation taking table axes into camera axes, rad.
        camera_from_table_tvec_mm : array-like
            (3,) the table origin in the camera frame, mm (what ``cv2.solvePnP`` returns).
        frame : str
            The table frame's name.
        """
        k = _intrinsics(camera_matrix)
        rvec = _matrix("camera_from_table_rvec", camera_from_table_rvec, (3,))
        tvec = _matrix("camera_from_table_tvec_mm", camera_from_table_tvec_mm, (3,))
        rot, _ = cv2.Rodrigues(rvec)
        # A table point (X, Y, 0) projects to K [r1 r2 t] (X, Y, 1): invert that plane map.
        image_from_table = k @ np.column_stack([rot[:, 0], rot[:, 1], tvec])
        if abs(np.linalg.det(image_from_table)) < 1e-9:
            raise ConfigError("camera_from_table", "the camera sees the table plane edge-on")
        if (rot[:, 2] @ -tvec) <= 0.0:
            raise ConfigError(
                "camera_from_table", "puts the camera below the table (Z must point to it)"
            )
        table_from_image = np.asarray(np.linalg.inv(image_from_table), np.float64)
        if _singular(table_from_image):  # the pose's fault, not a table_from_image given
            raise ConfigError("camera_from_table", "the camera sees the table plane edge-on")
        return TableMapping(
            table_from_image,
            camera_matrix=k,
            dist_coeffs=None if dist_coeffs is None else _coefficients(dist_coeffs),
            pose=(rvec, tvec),
            frame=frame,
        )

    @staticmethod
    def from_dict(data: Mapping[str, Any], *, owner: str = "camera") -> TableMapping:
        """From a ``[cameras.NAME]`` TOML table (see the module docstring); ConfigError."""
        data = dict(data)
        frame = data.pop("frame", "table")
        given = set(data)
        homography = {"table_from_image"}
        model = {"camera_matrix", "camera_from_table_rvec", "camera_from_table_tvec_mm"}
        unknown = given - homography - model - {"dist_coeffs"}
        if unknown:
            raise ConfigError(owner, f"unknown keys {sorted(unknown)}")
        shapes: dict[str, tuple[int | None, ...]] = {
            "table_from_image": (3, 3),
            "camera_matrix": (3, 3),
            "dist_coeffs": (None,),
            "camera_from_table_rvec": (3,),
            "camera_from_table_tvec_mm": (3,),
        }
        for key in sorted(given):
            _check_toml_array(f"{owner}.{key}", data[key], shapes[key])
        try:
            if given == homography:
                return TableMapping(
                    _matrix("table_from_image", data["table_from_image"], (3, 3)), frame=frame
                )
            if model <= given <= model | {"dist_coeffs"}:
                return TableMapping.from_camera(
                    data["camera_matrix"],
                    dist_coeffs=data.get("dist_coeffs"),
                    camera_from_table_rvec=data["camera_from_table_rvec"],
                    camera_from_table_tvec_mm=data["camera_from_table_tvec_mm"],
                    frame=frame,
                )
        except ConfigError as exc:
            raise ConfigError(f"{owner}.{exc.where}", exc.problem) from exc
        raise ConfigError(
            owner,
            f"give either table_from_image, or {sorted(model)} (+ dist_coeffs); "
            f"got {sorted(given)}",
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain dict in the form :meth:`from_dict` reads (the lens model form if it has one)."""
        d: dict[str, Any] = {"frame": self.frame}
        if self.camera_matrix is None or self.pose is None:
            d["table_from_image"] = self.table_from_image.tolist()
        if self.camera_matrix is not None and self.pose is not None:
            assert self.dist_coeffs is not None
            d["camera_matrix"] = self.camera_matrix.tolist()
            d["dist_coeffs"] = self.dist_coeffs.tolist()
            d["camera_from_table_rvec"] = self.pose[0].tolist()
            d["camera_from_table_tvec_mm"] = self.pose[1].tolist()
        return d

    def to_toml(self, camera: str) -> str:
        """The ``[cameras.NAME]`` table of the service TOML for this mapping (ends in a newline)."""
        # JSON arrays of floats and JSON strings are valid TOML values.
        try:
            lines = [f"[cameras.{check_name('camera', camera)}]"]
        except ProtocolError as exc:
            raise ConfigError("cameras", str(exc)) from exc
        lines += [f"{k} = {json.dumps(v)}" for k, v in self.to_dict().items()]
        return "\n".join(lines) + "\n"

    # -- mapping ---------------------------------------------------------------------------

    def undistort(self, points_px: Any) -> FloatArray:
        """Pixels with the lens distortion removed, (N, 2) px (unchanged without a lens model)."""
        pts = _points(points_px)
        if self.camera_matrix is None or len(pts) == 0:
            return pts
        out = cv2.undistortPoints(
            pts.reshape(-1, 1, 2), self.camera_matrix, self.dist_coeffs, P=self.camera_matrix
        )
        return np.asarray(out, np.float64).reshape(-1, 2)

    def to_table(self, points_px: Any) -> FloatArray:
        """Image points (N, 2) px -> table points (N, 2) mm.

        Raises UnmappablePointError for a point beyond the mapping's horizon (w <= 0: the ray
        through that pixel never meets the table in front of the camera).
        """
        pts = self.undistort(points_px)
        h = np.column_stack([pts, np.ones(len(pts))]) @ self.table_from_image.T
        return _dehomogenise(h, _points(points_px), "image point", "px")

    def to_image(self, points_mm: Any) -> FloatArray:
        """Table points (N, 2) mm -> image points (N, 2) px (distortion applied).

        Raises UnmappablePointError for a table point the camera cannot see (behind it).
        """
        pts = _points(points_mm)
        h = np.column_stack([pts, np.ones(len(pts))]) @ np.linalg.inv(self.table_from_image).T
        ideal = _dehomogenise(h, pts, "table point", "mm")
        if self.camera_matrix is None or len(pts) == 0:
            return np.asarray(ideal, np.float64)
        rays = np.column_stack([ideal, np.ones(len(ideal))]) @ np.linalg.inv(self.camera_matrix).T
        img, _ = cv2.projectPoints(
            rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.camera_matrix, self.dist_coeffs
        )
        return np.asarray(img, np.float64).reshape(-1, 2)

    def px_per_mm_at(self, point_px: Sequence[float]) -> float:
        """The local scale at an image point, px per mm (perspective makes it vary).

        The geometric mean of the two axes' scales: 1 / sqrt(|det J|) of the pixel-to-mm
        Jacobian J, taken by central differences of +-0.5 px.
        """
        x, y = float(point_px[0]), float(point_px[1])
        e = _SCALE_STEP_PX
        m = self.to_table([(x + e, y), (x - e, y), (x, y + e), (x, y - e)])
        jac = np.column_stack([m[0] - m[1], m[2] - m[3]]) / (2 * e)
        area = abs(float(np.linalg.det(jac)))
        scale = 1.0 / math.sqrt(area) if area > 0.0 else math.inf
        if not (math.isfinite(scale) and scale > 0.0):
            raise UnmappablePointError(
                f"the table mapping degenerates at image point ({x:.1f}, {y:.1f}) px "
                f"(local scale {scale} px/mm)"
            )
        return scale

    def grasp_in_table(self, grasp: Mapping[str, Any]) -> dict[str, Any]:
        """A reply's pixel grasp (``p1``, ``p2`` as [x, y]) in table mm.

        Returns
        -------
        dict
            ``frame``, ``p1_mm``, ``p2_mm``, ``center_mm`` ([x, y] mm), ``angle_rad`` (the
            closing axis p1 -> p2 about the table normal, from +X towards +Y, in [0, pi)) and
            ``width_mm``. The centre is the midpoint of the mapped contacts.
        """
        p1, p2 = self.to_table([grasp["p1"], grasp["p2"]])
        d = p2 - p1
        return {
            "frame": self.frame,
            "p1_mm": [float(p1[0]), float(p1[1])],
            "p2_mm": [float(p2[0]), float(p2[1])],
            "center_mm": [float((p1[0] + p2[0]) / 2), float((p1[1] + p2[1]) / 2)],
            "angle_rad": float(math.atan2(d[1], d[0]) % math.pi),
            "width_mm": float(math.hypot(d[0], d[1])),
        }


def _dehomogenise(h: FloatArray, pts: FloatArray, what: str, unit: str) -> FloatArray:
    """(N, 3) homogeneous -> (N, 2), or UnmappablePointError naming the first point with w <= 0."""
    w = h[:, 2]
    bad = ~(np.isfinite(h).all(axis=1) & (w > 0.0))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise UnmappablePointError(
            f"{what} ({pts[i, 0]:.1f}, {pts[i, 1]:.1f}) {unit} is beyond the table mapping's "
            "horizon: the camera does not see the table there"
        )
    return np.asarray(h[:, :2] / w[:, None], np.float64)
