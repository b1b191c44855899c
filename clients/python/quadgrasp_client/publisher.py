"""``CameraPublisher``: put camera frames on the cell's camera key, with their attachment."""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Self

import numpy as np
import zenoh
from numpy.typing import NDArray

from quadgrasp_client.errors import QuadgraspError
from quadgrasp_client.frames import encode_array, encode_file
from quadgrasp_client.protocol import DEFAULT_PREFIX, FrameInfo, Keys
from quadgrasp_client.session import (
    DEFAULT_ENDPOINT,
    Credentials,
    Mode,
    TlsClientSettings,
    open_session,
)

# How long closing waits at most for the frames put so far to leave (see CameraPublisher._flush).
_FLUSH_TIMEOUT_S = 1.0


class CameraPublisher:
    """Publishes one camera's frames (numpy arrays or PNG/JPEG files).

    Frame ids count up from ``first_frame_id`` unless given per frame. Publishing is
    asynchronous: to plan on the frame just published, ask for its ``frame_id`` (and retry on
    FrameNotFound or UnknownCamera until it is there), since the latest the service has may
    still be the one before. The service keeps each camera's last frames by id, a repeated id
    replacing the frame it had: a publisher started again from 0 while the service runs could
    have a query for frame 0 answered on the old frame 0, if it comes before the new one. A
    controller that may restart gives ids that do not repeat, e.g.
    ``first_frame_id=time.time_ns() // 10**6`` (the clock in ms: below 2**53, which JSON
    readers keep exactly). ``connect``, ``mode``, ``listen``, ``connect_timeout_s``, ``tls``
    and ``credentials`` are those of
    :func:`quadgrasp_client.session.open_session`; ``session`` uses an open session instead.
    :meth:`close` (or leaving the ``with`` block) ends it; closing again does nothing, and
    publishing after it raises QuadgraspError.

    Examples
    --------
    >>> with CameraPublisher("cam0", cell="cell0") as cam:  # doctest: +SKIP
    ...     cam.publish(frame)             # HxW mono8 or HxWx3 bgr8
    ...     cam.publish_file("part.png")
    """

    def __init__(
        self,
        camera: str,
        *,
        cell: str = "cell0",
        connect: Sequence[str] = (DEFAULT_ENDPOINT,),
        mode: Mode = "client",
        listen: Sequence[str] = (),
        prefix: str = DEFAULT_PREFIX,
        first_frame_id: int = 0,
        connect_timeout_s: float = 10.0,
        session: zenoh.Session | None = None,
        tls: TlsClientSettings | None = None,
        credentials: Credentials | None = None,
    ) -> None:
        self.keys = Keys(cell, prefix)
        self.camera = camera
        self.key = self.keys.camera(camera)
        self._own_session = session is None
        self._session = session or open_session(
            mode=mode,
            connect=connect,
            listen=listen,
            connect_timeout_s=connect_timeout_s,
            tls=tls,
            credentials=credentials,
        )
        try:
            # Frames must not be dropped silently: block rather than drop under congestion.
            self._publisher = self._session.declare_publisher(
                self.key, congestion_control=zenoh.CongestionControl.BLOCK
            )
        except zenoh.ZError as exc:  # e.g. a ``session`` that is closed
            if self._own_session:
                self._session.close()
            raise QuadgraspError(f"cannot publish on {self.key}: {exc}") from exc
        self._next_id = first_frame_id
        self._closed = False

    def _check_open(self) -> None:
        """QuadgraspError once closed."""
        if self._closed:
            raise QuadgraspError(f"the publisher of camera {self.camera!r} is closed")

    def _put(self, data: bytes, info: FrameInfo) -> FrameInfo:
        """Send one frame."""
        try:
            self._publisher.put(data, attachment=info.to_json())
        except zenoh.ZError as exc:  # e.g. a ``session`` given to it, closed since
            raise QuadgraspError(f"cannot publish on {self.key}: {exc}") from exc
        self._next_id = info.frame_id + 1
        return info

    def publish(
        self,
        frame: NDArray[np.uint8],
        *,
        frame_id: int | None = None,
        stamp_ns: int | None = None,
        color_order: str = "bgr",
    ) -> FrameInfo:
        """Publish a numpy frame (HxW mono8, or HxWx3 in ``color_order``); its description."""
        self._check_open()
        data, info = encode_array(
            frame,
            frame_id=self._next_id if frame_id is None else frame_id,
            stamp_ns=stamp_ns,
            color_order=color_order,
        )
        return self._put(data, info)

    def publish_file(
        self, path: str | Path, *, frame_id: int | None = None, stamp_ns: int | None = None
    ) -> FrameInfo:
        """Publish a PNG or JPEG file as it is; its description."""
        self._check_open()
        data, info = encode_file(
            path, frame_id=self._next_id if frame_id is None else frame_id, stamp_ns=stamp_ns
        )
        return self._put(data, info)

    def close(self) -> None:
        """Undeclare the publisher and close the session (if this publisher opened it);
        closing again does nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            self._publisher.undeclare()
        finally:
            if self._own_session:
                self._flush()
                self._session.close()

    def _flush(self) -> None:
        """Wait until the frames put so far have left this session: a query sent after them
        on the same link is answered only once the far end has taken them (a link keeps its
        order), so closing cannot drop the last frame still queued to go."""
        with contextlib.suppress(zenoh.ZError):
            for _ in self._session.get(f"{self.key}/__flush__", timeout=_FLUSH_TIMEOUT_S):
                pass

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
