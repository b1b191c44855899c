"""The latest frames of each camera, bounded in memory."""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

from quadgrasp_client.protocol import FrameInfo

from service.errors import RequestError


@dataclass(frozen=True)
class StoredFrame:
    """A frame as received: its payload bytes (decoded only when planned) and description."""

    data: bytes
    info: FrameInfo


class FrameStore:
    """Keeps the last ``per_camera`` frames of every camera (thread-safe).

    Memory is bounded by ``per_camera`` times ``max_cameras`` frames; a camera beyond
    ``max_cameras`` evicts the one least recently heard from.
    """

    def __init__(self, per_camera: int, *, max_cameras: int = 64) -> None:
        self._per_camera = per_camera
        self._max_cameras = max_cameras
        self._lock = threading.Lock()
        self._cameras: OrderedDict[str, OrderedDict[int, StoredFrame]] = OrderedDict()
        self.received = 0

    def put(self, camera: str, frame: StoredFrame) -> None:
        """Store a frame (a repeated frame id replaces the older frame)."""
        with self._lock:
            frames = self._cameras.pop(camera, None) or OrderedDict()
            self._cameras[camera] = frames
            frames.pop(frame.info.frame_id, None)
            frames[frame.info.frame_id] = frame
            while len(frames) > self._per_camera:
                frames.popitem(last=False)
            while len(self._cameras) > self._max_cameras:
                self._cameras.popitem(last=False)
            self.received += 1

    def get(self, camera: str, frame_id: int | None) -> StoredFrame:
        """The latest frame, or the one with ``frame_id``.

        Raises RequestError ``unknown_camera`` or ``frame_not_found``.
        """
        with self._lock:
            frames = self._cameras.get(camera)
            if not frames:
                raise RequestError("unknown_camera", f"no frame received from camera {camera!r}")
            if frame_id is None:
                return next(reversed(frames.values()))
            frame = frames.get(frame_id)
            if frame is None:
                kept = list(frames)
                raise RequestError(
                    "frame_not_found",
                    f"camera {camera!r} has no frame "
                    f"{frame_id}; kept: {kept[0]}..{kept[-1]} ({len(kept)} frames)",
                )
            return frame
