"""``CameraPublisher``: put camera frames on the cell's camera key, with their attachment."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Self

import numpy as np
import zenoh
from numpy.typing import NDArray

from quadgrasp_client.frames import encode_array, encode_file
from quadgrasp_client.protocol import DEFAULT_PREFIX, FrameInfo, Keys
from quadgrasp_client.session import (
    DEFAULT_ENDPOINT,
    Credentials,
    Mode,
    TlsClientSettings,
    open_session,
)


class CameraPublisher:
    """Publishes one camera's frames (numpy arrays or PNG/JPEG files).

    Frame ids count up from ``first_frame_id`` unless given per frame. ``connect``, ``mode``,
    ``listen``, ``connect_timeout_s``, ``tls`` and ``credentials`` are those of
    :func:`quadgrasp_client.session.open_session`; ``session`` uses an open session instead.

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
        # Frames must not be dropped silently: block rather than drop under congestion.
        self._publisher = self._session.declare_publisher(
            self.key, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._next_id = first_frame_id

    def _put(self, data: bytes, info: FrameInfo) -> FrameInfo:
        """Send one frame."""
        self._publisher.put(data, attachment=info.to_json())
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
        data, info = encode_file(
            path, frame_id=self._next_id if frame_id is None else frame_id, stamp_ns=stamp_ns
        )
        return self._put(data, info)

    def close(self) -> None:
        """Undeclare the publisher and close the session (if this publisher opened it)."""
        try:
            self._publisher.undeclare()
        finally:
            if self._own_session:
                self._session.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
