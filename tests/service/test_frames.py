"""service.frames.FrameStore: the frames kept, bounded in count and in bytes."""

from __future__ import annotations

import numpy as np
import pytest
from quadgrasp_client.protocol import FrameInfo

from service.config import ServiceConfig
from service.errors import ConfigError, RequestError
from service.frames import FrameStore, StoredFrame


def _frame(frame_id: int, size: int) -> StoredFrame:
    return StoredFrame(bytes(size), FrameInfo("png", frame_id, 0))


def _kept(store: FrameStore, camera: str, ids: range) -> list[int]:
    out = []
    for i in ids:
        try:
            store.get(camera, i)
        except RequestError:
            continue
        out.append(i)
    return out


def test_the_oldest_frames_go_first_beyond_the_byte_budget() -> None:
    store = FrameStore(8, max_bytes=3000)
    for i in range(4):
        store.put("a", _frame(i, 1000))  # a: 0 1 2 3 -> 1 2 3 (3000 bytes)
    assert _kept(store, "a", range(4)) == [1, 2, 3]
    store.put("b", _frame(0, 1500))  # evicts a's 1 and 2
    assert _kept(store, "a", range(4)) == [3]
    assert store.bytes == 2500
    assert store.cameras_forgotten == 0
    store.put("b", _frame(1, 1500))  # evicts a's 3: camera a is forgotten
    assert store.cameras_forgotten == 1
    # The message says the camera may have been forgotten (it said "no frame received").
    with pytest.raises(RequestError, match=r"camera 'a': none received, or all gone to the st"):
        store.get("a", None)
    assert store.bytes == 3000
    assert store.get("b", None).info.frame_id == 1


def test_a_frame_over_the_budget_alone_is_kept() -> None:
    store = FrameStore(8, max_bytes=1000)
    store.put("a", _frame(0, 400))
    store.put("a", _frame(1, 5000))
    assert _kept(store, "a", range(2)) == [1]
    assert store.bytes == 5000
    store.put("a", _frame(2, 10))
    assert _kept(store, "a", range(3)) == [2]
    assert store.bytes == 10


def test_every_bound_holds_whatever_is_sent() -> None:
    rng = np.random.default_rng(7)
    store = FrameStore(3, max_cameras=4, max_bytes=10_000)
    for _ in range(3000):
        camera = f"c{int(rng.integers(0, 7))}"
        size = int(rng.integers(0, 4000))
        store.put(camera, _frame(int(rng.integers(0, 6)), size))
        kept = {
            cam: {i: len(f.data) for i, f in frames.items()}
            for cam, frames in store._cameras.items()
        }
        assert store.bytes == sum(sum(v.values()) for v in kept.values())
        assert store.bytes <= max(10_000, size)
        assert len(kept) <= 4
        assert all(0 < len(v) <= 3 for v in kept.values())
        assert store.get(camera, None).data == bytes(size)  # the frame just stored


def test_the_service_config_bounds_the_store() -> None:
    assert ServiceConfig().max_frame_store_bytes == 1 << 30
    with pytest.raises(ConfigError, match="must hold a frame of max_frame_bytes"):
        ServiceConfig(max_frame_bytes=1 << 20, max_frame_store_bytes=1 << 19)
    with pytest.raises(ConfigError, match="max_frame_store_bytes"):
        ServiceConfig(max_frame_store_bytes=True)


def test_cameras_beyond_the_limit_are_forgotten_and_counted() -> None:
    store = FrameStore(2, max_cameras=2)
    for camera in ("a", "b", "a", "c"):  # a was heard from after b: b goes
        store.put(camera, _frame(0, 10))
    assert store.cameras_forgotten == 1
    with pytest.raises(RequestError, match=r"'b': none received, or .*1 cameras forgotten"):
        store.get("b", None)
    assert store.get("a", None).info.frame_id == 0
