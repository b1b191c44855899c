"""Frame decoding: anything a camera or a client sends either decodes or is refused with a
typed error (bad_image / too_large), never a crash, a hang or a huge allocation."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from quadgrasp_client.protocol import FrameInfo

from service.decode import decode_frame
from service.errors import RequestError

LIMITS = {"max_bytes": 8 * 1024 * 1024, "max_pixels": 4_000_000}


def _png(img: np.ndarray) -> bytes:
    return bytes(cv2.imencode(".png", img)[1])


def _jpeg(img: np.ndarray) -> bytes:
    return bytes(cv2.imencode(".jpg", img)[1])


def _bomb_png(width: int, height: int) -> bytes:
    """A tiny PNG whose header claims width x height pixels (a decompression bomb)."""
    raw = zlib.compress(b"\x00" * 1024)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        )

    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", raw) + chunk(b"IEND", b"")


def test_good_frames_decode_to_the_same_pixels() -> None:
    rng = np.random.default_rng(0)
    grey = rng.integers(0, 256, (60, 80), dtype=np.uint8)
    bgr = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    assert np.array_equal(
        decode_frame(grey.tobytes(), FrameInfo("mono8", 0, 0, width=80, height=60), **LIMITS), grey
    )
    assert np.array_equal(
        decode_frame(bgr.tobytes(), FrameInfo("bgr8", 0, 0, width=80, height=60), **LIMITS), bgr
    )
    rgb = decode_frame(
        bgr[:, :, ::-1].tobytes(), FrameInfo("rgb8", 0, 0, width=80, height=60), **LIMITS
    )
    assert np.array_equal(rgb, bgr)
    assert np.array_equal(decode_frame(_png(grey), FrameInfo("png", 0, 0), **LIMITS), grey)
    jpeg = decode_frame(_jpeg(bgr), FrameInfo("jpeg", 0, 0), **LIMITS)
    assert jpeg.shape == (60, 80, 3)


@pytest.mark.parametrize(
    ("data", "info", "code"),
    [
        (b"", FrameInfo("mono8", 0, 0, width=1, height=1), "bad_image"),
        (b"\x00" * 99, FrameInfo("mono8", 0, 0, width=10, height=10), "bad_image"),
        (b"\x00" * 101, FrameInfo("mono8", 0, 0, width=10, height=10), "bad_image"),
        (b"\x00" * 300, FrameInfo("bgr8", 0, 0, width=10, height=11), "bad_image"),
        (b"\x00" * 16, FrameInfo("mono8", 0, 0, width=32768, height=32768), "too_large"),
        (
            b"\x00" * (9 * 1024 * 1024),
            FrameInfo("mono8", 0, 0, width=3072, height=3072),
            "too_large",
        ),
        (b"not a png at all", FrameInfo("png", 0, 0), "bad_image"),
        (b"\xff\xd8\xff\xe0\x00\x10JFIF", FrameInfo("jpeg", 0, 0), "bad_image"),
        (_bomb_png(100_000, 100_000), FrameInfo("png", 0, 0), "too_large"),
        (_bomb_png(0, 10), FrameInfo("png", 0, 0), "bad_image"),
        (_bomb_png(50, 40), FrameInfo("png", 0, 0), "bad_image"),  # IDAT too short: no decode
        (_bomb_png(64, 64), FrameInfo("png", 0, 0, width=32, height=64), "bad_image"),
    ],
)
def test_bad_frames_are_refused_with_a_code(data: bytes, info: FrameInfo, code: str) -> None:
    with pytest.raises(RequestError) as exc:
        decode_frame(data, info, **LIMITS)
    assert exc.value.code == code


def test_a_jpeg_bomb_is_refused_from_its_header() -> None:
    small = _jpeg(np.zeros((8, 8), np.uint8))
    # Rewrite the frame header's dimensions to 60000 x 60000.
    i = small.index(b"\xff\xc0")
    bomb = small[: i + 5] + struct.pack(">HH", 60000, 60000) + small[i + 9 :]
    with pytest.raises(RequestError) as exc:
        decode_frame(bomb, FrameInfo("jpeg", 0, 0), **LIMITS)
    assert exc.value.code == "too_large"


@settings(max_examples=400, deadline=None)
@given(
    data=st.binary(max_size=4000),
    encoding=st.sampled_from(["mono8", "bgr8", "rgb8", "png", "jpeg"]),
    width=st.integers(1, 200),
    height=st.integers(1, 200),
)
def test_random_payloads_decode_or_are_refused(
    data: bytes, encoding: str, width: int, height: int
) -> None:
    raw = encoding in ("mono8", "bgr8", "rgb8")
    info = FrameInfo(
        encoding,
        0,
        0,
        width=width if raw else None,  # type: ignore[arg-type]
        height=height if raw else None,
    )
    try:
        image = decode_frame(data, info, **LIMITS)
    except RequestError as exc:
        code = exc.code
    else:
        code = "ok"
        assert image.dtype == np.uint8
        assert image.ndim in (2, 3)
    assert code in ("ok", "bad_image", "too_large")


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_truncated_and_mutated_images(data: st.DataObject) -> None:
    img = np.random.default_rng(1).integers(0, 256, (40, 50), dtype=np.uint8)
    encoding = data.draw(st.sampled_from(["png", "jpeg"]))
    payload = bytearray(_png(img) if encoding == "png" else _jpeg(img))
    cut = data.draw(st.integers(0, len(payload)))
    payload = payload[:cut]
    for _ in range(data.draw(st.integers(0, 5))):
        if payload:
            i = data.draw(st.integers(0, len(payload) - 1))
            payload[i] = data.draw(st.integers(0, 255))
    try:
        out = decode_frame(bytes(payload), FrameInfo(encoding, 0, 0), **LIMITS)  # type: ignore[arg-type]
    except RequestError as exc:
        code = exc.code
    else:
        code = "ok"
        assert out.dtype == np.uint8
    assert code in ("ok", "bad_image", "too_large")
