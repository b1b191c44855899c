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


# Cameras whose frames are kept; one more evicts the one least recently heard from.
MAX_CAMERAS = 64


class FrameStore:
    """Keeps the last ``per_camera`` frames of every camera (thread-safe), at most
    ``max_bytes`` of frame payloads in all.

    Beyond ``max_cameras`` cameras, the one least recently heard from is forgotten; beyond
    ``max_bytes``, the oldest frames go first, of whichever camera (a camera left without
    frames is forgotten). So the store's memory is bounded by ``max_bytes`` (plus the frame
    being stored), whatever the cameras send: per frame, the payload is at most the
    service's ``max_frame_bytes``, which ``max_bytes`` must hold. (A frame being planned, or
    waiting in the recording backlog, is held there too until then.)
    """

    def __init__(
        self, per_camera: int, *, max_cameras: int = MAX_CAMERAS, max_bytes: int | None = None
    ) -> None:
        self._per_camera = per_camera
        self._max_cameras = max_cameras
        self._max_bytes = max_bytes
        self._lock = threading.Lock()
        self._cameras: OrderedDict[str, OrderedDict[int, StoredFrame]] = OrderedDict()
        # Every frame kept, oldest first, for the byte budget.
        self._arrivals: OrderedDict[tuple[str, int], int] = OrderedDict()
        self.bytes = 0  # payload bytes kept
        self.received = 0
        self.cameras_forgotten = 0  # cameras dropped to the limits (their frames with them)

    def _forget(self, camera: str, frame_id: int) -> None:
        """Drop one kept frame from the arrival order and the byte count (the lock held)."""
        self.bytes -= self._arrivals.pop((camera, frame_id))

    def put(self, camera: str, frame: StoredFrame) -> None:
        """Store a frame (a repeated frame id replaces the older frame)."""
        frame_id = frame.info.frame_id
        with self._lock:
            frames = self._cameras.pop(camera, None) or OrderedDict()
            self._cameras[camera] = frames
            if frames.pop(frame_id, None) is not None:
                self._forget(camera, frame_id)
            frames[frame_id] = frame
            self._arrivals[(camera, frame_id)] = len(frame.data)
            self.bytes += len(frame.data)
            while len(frames) > self._per_camera:
                self._forget(camera, frames.popitem(last=False)[0])
            while len(self._cameras) > self._max_cameras:
                gone, old = self._cameras.popitem(last=False)
                for old_id in old:
                    self._forget(gone, old_id)
                self.cameras_forgotten += 1
            while self._max_bytes is not None and self.bytes > self._max_bytes:
                (cam, old_id), _ = next(iter(self._arrivals.items()))
                if (cam, old_id) == (camera, frame_id):
                    break  # the frame just stored stays, even alone over the budget
                self._forget(cam, old_id)
                kept = self._cameras[cam]
                del kept[old_id]
                if not kept:
                    del self._cameras[cam]
                    self.cameras_forgotten += 1
            self.received += 1

    def get(self, camera: str, frame_id: int | None) -> StoredFrame:
        """The latest frame, or the one with ``frame_id``.

        Raises RequestError ``unknown_camera`` or ``frame_not_found``.
        """
        with self._lock:
            frames = self._cameras.get(camera)
            if not frames:
                raise RequestError(
                    "unknown_camera",
                    f"no frame kept for camera {camera!r}: none received, or all gone to the "
                    f"store's limits ({self._max_cameras} cameras, the least recently heard "
                    f"from first; max_frame_store_bytes; {self.cameras_forgotten} cameras "
                    "forgotten so far)",
                )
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
