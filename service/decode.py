"""Decoding frame payloads into images, within the configured limits.

Compressed images are checked from their headers before any pixel is decoded, so a small file
claiming enormous dimensions (a decompression bomb) is refused without allocating it.
"""

from __future__ import annotations

import struct
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray
from quadgrasp_client.protocol import RAW_CHANNELS, FrameInfo

from service.errors import RequestError

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (baseline, progressive, ...), which carry the dimensions.
_SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR chunk."""
    if len(data) < 24 or data[:8] != _PNG_MAGIC or data[12:16] != b"IHDR":
        raise RequestError("bad_image", "payload is not a PNG (bad signature or IHDR)")
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def _jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from a JPEG's start-of-frame segment."""
    if data[:2] != b"\xff\xd8":
        raise RequestError("bad_image", "payload is not a JPEG (no SOI marker)")
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            raise RequestError("bad_image", "corrupt JPEG: marker expected")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in _SOF_MARKERS:
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return width, height
        if length < 2:
            raise RequestError("bad_image", "corrupt JPEG: bad segment length")
        i += 2 + length
    raise RequestError("bad_image", "corrupt or truncated JPEG: no frame header")


def decode_frame(
    data: bytes, info: FrameInfo, *, max_bytes: int, max_pixels: int
) -> NDArray[np.uint8]:
    """The image a payload holds: HxW uint8 grey or HxWx3 uint8 BGR.

    Raises
    ------
    RequestError
        ``too_large`` beyond the limits; ``bad_image`` if the payload does not decode or does
        not match its description.
    """
    if len(data) > max_bytes:
        raise RequestError("too_large", f"frame is {len(data)} bytes; the limit is {max_bytes}")
    if len(data) == 0:
        raise RequestError("bad_image", "frame payload is empty")
    if info.encoding in RAW_CHANNELS:
        assert info.width is not None
        assert info.height is not None
        if info.width * info.height > max_pixels:
            raise RequestError(
                "too_large", f"frame is {info.width}x{info.height} px; the limit is {max_pixels} px"
            )
        expected = info.raw_size
        if len(data) != expected:
            raise RequestError(
                "bad_image",
                f"{info.encoding} {info.width}x{info.height} needs "
                f"{expected} bytes, payload has {len(data)}",
            )
        channels = RAW_CHANNELS[info.encoding]
        shape = (info.height, info.width) if channels == 1 else (info.height, info.width, 3)
        image = np.frombuffer(data, np.uint8).reshape(shape)
        if info.encoding == "rgb8":
            return cast(NDArray[np.uint8], cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        return image
    width, height = _png_size(data) if info.encoding == "png" else _jpeg_size(data)
    if width == 0 or height == 0:
        raise RequestError("bad_image", f"{info.encoding} header says {width}x{height} px")
    if width * height > max_pixels:
        raise RequestError(
            "too_large", f"{info.encoding} is {width}x{height} px; the limit is {max_pixels} px"
        )
    if (info.width is not None and info.width != width) or (
        info.height is not None and info.height != height
    ):
        raise RequestError(
            "bad_image",
            f"attachment says {info.width}x{info.height}, the "
            f"{info.encoding} header {width}x{height}",
        )
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if decoded is None:
        raise RequestError("bad_image", f"{info.encoding} payload does not decode")
    if decoded.dtype == np.uint16:
        decoded = (np.asarray(decoded, np.uint16) >> 8).astype(np.uint8)
    if decoded.dtype != np.uint8:
        raise RequestError(
            "bad_image", f"only 8- and 16-bit images are accepted, got {decoded.dtype}"
        )
    if decoded.ndim == 3 and decoded.shape[2] == 4:
        decoded = cv2.cvtColor(decoded, cv2.COLOR_BGRA2BGR)
    if decoded.ndim == 3 and decoded.shape[2] not in (1, 3):
        raise RequestError("bad_image", f"unsupported channel count {decoded.shape[2]}")
    return cast(NDArray[np.uint8], decoded)
