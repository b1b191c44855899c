"""Turning numpy frames and image files into payload bytes plus a :class:`FrameInfo`."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from quadgrasp_client.errors import ProtocolError
from quadgrasp_client.protocol import MAX_SIDE_PX, Encoding, FrameInfo

_SUFFIXES: dict[str, Encoding] = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg"}


def encode_array(
    frame: NDArray[np.uint8],
    *,
    frame_id: int = 0,
    stamp_ns: int | None = None,
    color_order: str = "bgr",
) -> tuple[bytes, FrameInfo]:
    """Raw payload and description of a numpy frame.

    Parameters
    ----------
    frame : numpy.ndarray
        HxW uint8 (mono8) or HxWx3 uint8 (bgr8, or rgb8 with ``color_order="rgb"``).
    frame_id : int
        The camera's frame counter.
    stamp_ns : int, optional
        Capture time, ns since the Unix epoch; default now.
    """
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8:
        raise ProtocolError("a frame must be a uint8 numpy array", code="bad_image")
    if frame.ndim == 2:
        encoding: Encoding = "mono8"
    elif frame.ndim == 3 and frame.shape[2] == 3:
        if color_order not in ("bgr", "rgb"):
            raise ProtocolError(f"color_order must be 'bgr' or 'rgb', got {color_order!r}")
        encoding = "bgr8" if color_order == "bgr" else "rgb8"
    else:
        raise ProtocolError(
            f"a frame must be HxW or HxWx3, got shape {frame.shape}", code="bad_image"
        )
    h, w = frame.shape[:2]
    if not (1 <= h <= MAX_SIDE_PX and 1 <= w <= MAX_SIDE_PX):
        raise ProtocolError(f"frame sides must be 1..{MAX_SIDE_PX}, got {w}x{h}", code="bad_image")
    info = FrameInfo(
        encoding=encoding,
        frame_id=frame_id,
        stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns,
        width=w,
        height=h,
    )
    return np.ascontiguousarray(frame).tobytes(), info


_MAGIC: tuple[tuple[bytes, Encoding], ...] = (
    (b"\x89PNG\r\n\x1a\n", "png"),
    (b"\xff\xd8\xff", "jpeg"),
)


def encode_bytes(
    data: bytes | bytearray | memoryview, *, frame_id: int = 0, stamp_ns: int | None = None
) -> tuple[bytes, FrameInfo]:
    """PNG or JPEG bytes (as a camera SDK or a file gives them), sent as they are; the
    encoding is read from their first bytes (ProtocolError ``bad_image`` if neither)."""
    raw = bytes(data)
    encoding = next((enc for magic, enc in _MAGIC if raw.startswith(magic)), None)
    if encoding is None:
        raise ProtocolError(
            f"image bytes are neither PNG nor JPEG (they begin {raw[:8]!r}); send raw pixels "
            "as a numpy array",
            code="bad_image",
        )
    info = FrameInfo(
        encoding=encoding,
        frame_id=frame_id,
        stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns,
    )
    return raw, info


def encode_file(
    path: str | Path, *, frame_id: int = 0, stamp_ns: int | None = None
) -> tuple[bytes, FrameInfo]:
    """A PNG or JPEG file's bytes, sent as they are (the service decodes them)."""
    p = Path(path)
    encoding = _SUFFIXES.get(p.suffix.lower())
    if encoding is None:
        raise ProtocolError(f"{p}: only .png, .jpg and .jpeg files can be sent", code="bad_image")
    try:
        data = p.read_bytes()
    except OSError as exc:
        message = f"{p}: cannot read the image: {exc.strerror}"
        raise ProtocolError(message, code="bad_image") from exc
    info = FrameInfo(
        encoding=encoding,
        frame_id=frame_id,
        stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns,
    )
    return data, info
