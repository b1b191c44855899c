"""The client library as its READMEs describe it: mistakes refused before anything is sent,
part selectors, and the publisher's life cycle, against real Zenoh sessions and services."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from quadgrasp_client import (
    AsyncGraspClient,
    CameraPublisher,
    FrameNotFound,
    GraspClient,
    PartSelector,
    ProtocolError,
    QuadgraspError,
    UnknownCamera,
)
from quadgrasp_client.protocol import PlanRequest
from quadgrasp_client.session import open_session

from tests.conftest import ServiceProcess, free_port

# Overrides the client cannot put into a JSON request.
UNSENDABLE: list[dict[str, Any]] = [
    {"gripper": {"max_opening_px": math.nan}},
    {"gripper": {"max_opening_mm": math.inf}},
    {"config": {"accept_cost": {1, 2}}},
]


@pytest.mark.parametrize("overrides", UNSENDABLE)
def test_an_override_that_cannot_be_sent_is_refused_at_once(overrides: dict[str, Any]) -> None:
    """The client README: a size that is not a finite number, an override that is not a JSON
    value, raise ProtocolError before anything is sent. They were only found when the query
    was sent, after a service was waited for: with none alive, ServiceUnavailable after the
    whole timeout instead."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    peer = open_session(mode="peer", connect=[], listen=[endpoint])  # a cell with no service
    try:
        with GraspClient(connect=[endpoint], timeout_s=3) as client:
            t0 = time.monotonic()
            with pytest.raises(ProtocolError) as info:
                client.plan("cam0", **overrides)
            assert info.value.code == "bad_request"
            assert time.monotonic() - t0 < 1

        async def run() -> None:
            async with AsyncGraspClient(connect=[endpoint], timeout_s=3) as client:
                t0 = time.monotonic()
                with pytest.raises(ProtocolError) as info:
                    await client.plan("cam0", **overrides)
                assert info.value.code == "bad_request"
                assert time.monotonic() - t0 < 1

        asyncio.run(run())
    finally:
        peer.close()


def _two_parts() -> np.ndarray:
    """Two bright blocks on a dark table: index 0 on the left, 1 on the right."""
    image = np.full((240, 320), 40, np.uint8)
    image[60:180, 30:110] = 200
    image[80:160, 200:290] = 200
    return image


def test_part_selectors_take_numpy_numbers(service: ServiceProcess) -> None:
    """A point or index computed with numpy (np.int64 from indexing, np.float32 from OpenCV)
    selects a part; np.int64 and np.float32 were refused as "must be finite numbers"."""
    image = _two_parts()
    right = [
        PartSelector("near_px", (np.int64(250), np.int64(120))),
        PartSelector("near_px", np.array([250, 120], np.float32).tolist()),  # Python floats
        PartSelector("near_px", (np.float32(250), np.float32(120))),
        PartSelector("roi_px", tuple(np.array([160, 0, 160, 240], np.int64))),
        PartSelector("index", (np.int64(1),)),
        np.int64(1),
    ]
    with GraspClient(connect=[service.endpoint], timeout_s=10) as client:
        client.wait_for_service()
        for part in right:
            reply = client.plan("bench-cam", image=image, part=part)  # type: ignore[arg-type]
            assert [p.index for p in reply.parts] == [1], part
            assert reply.parts[0].bbox[0] >= 190
    selector = PartSelector("near_px", (np.int64(250), np.float32(120.5)))
    assert selector.value == (250, 120.5)
    assert [type(v) for v in selector.value] == [int, float]
    assert selector.to_obj() == {"near_px": [250, 120.5]}
    assert PartSelector.of(np.int64(3)) == PartSelector("index", (3,))
    for bad in [(np.bool_(True), 1), (True, 1), ("1", 2), (np.float64("nan"), 1)]:
        with pytest.raises(ProtocolError, match="must be finite numbers"):
            PartSelector("near_px", bad)  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match="must be an integer"):
        PartSelector("index", (np.float64(1.0),))
    with pytest.raises(ProtocolError, match="part must be an index"):
        PartSelector.of(np.bool_(True))  # type: ignore[arg-type]


def test_a_closed_publisher_closes_again_quietly_and_refuses_frames(
    service: ServiceProcess,
) -> None:
    """close() then leaving the ``with`` block (or close() twice) raised zenoh's own ZError
    ("Undeclared publisher"), and so did publishing after close(): not QuadgraspError, the
    root of every error the library raises."""
    image = _two_parts()
    with CameraPublisher("cam0", connect=[service.endpoint]) as cam:
        cam.publish(image)
        cam.close()
        cam.close()
        with pytest.raises(QuadgraspError, match="closed"):
            cam.publish(image)
        with pytest.raises(QuadgraspError, match="closed"):
            cam.publish_file("no-such-file.png")
    session = open_session(connect=[service.endpoint])
    session.close()
    with pytest.raises(QuadgraspError, match="cannot publish"):
        CameraPublisher("cam0", session=session)


def test_a_closed_client_closes_again_quietly_and_refuses_queries(
    service: ServiceProcess,
) -> None:
    """As the publisher: close() then leaving the ``with`` block raised zenoh's ZError
    ("Undeclared subscriber"), and a query after close() zenoh's "session closed"."""
    with GraspClient(connect=[service.endpoint], timeout_s=10) as client:
        client.wait_for_service()
        client.close()
        client.close()
        for call in (lambda: client.plan("cam0"), client.health, client.wait_for_service):
            with pytest.raises(QuadgraspError, match="closed"):
                call()

    async def run() -> None:
        async with AsyncGraspClient(connect=[service.endpoint], timeout_s=10) as client:
            await client.wait_for_service()
            await client.close()
            await client.close()
            with pytest.raises(QuadgraspError, match="closed"):
                await client.plan("cam0")
            with pytest.raises(QuadgraspError, match="closed"):
                await client.health()

    asyncio.run(run())
    session = open_session(connect=[service.endpoint])
    session.close()
    with pytest.raises(QuadgraspError, match="cannot watch"):
        GraspClient(session=session)


def test_a_client_whose_shared_session_was_closed_raises_typed_errors(
    service: ServiceProcess,
) -> None:
    # The session given to the client closed behind its back: zenoh's "session closed"
    # escaped from plan() and health().
    session = open_session(connect=[service.endpoint])
    client = GraspClient(session=session, timeout_s=5)
    client.wait_for_service()
    session.close()
    with pytest.raises(QuadgraspError, match="cannot send it"):
        client.plan("cam0", service_id=client.services()[0])
    with pytest.raises(QuadgraspError, match="cannot send it"):
        client.health(client.services()[0])


def test_numpy_values_in_a_request_are_sent_as_python_ones(service: ServiceProcess) -> None:
    # An opening computed with numpy, a frame id from an array: "request overrides must be
    # JSON values", "frame_id must be a non-negative integer", "timeout_s must be a finite
    # number" before.
    image = _two_parts()
    with (
        CameraPublisher("cam0", connect=[service.endpoint]) as cam,
        GraspClient(connect=[service.endpoint], timeout_s=np.float32(10.0)) as client,
    ):
        client.wait_for_service()
        info = cam.publish(image, frame_id=np.int64(41))
        assert info.frame_id == 41
        for _ in range(100):
            try:
                reply = client.plan(
                    "cam0",
                    frame_id=np.int64(41),
                    top_k=np.int64(2),
                    gripper={"max_opening_px": np.float32(200.0)},
                    config={"max_level": np.int64(4), "early_stop": np.bool_(True)},
                    timeout_s=np.float64(10.0),
                )
                break
            except (FrameNotFound, UnknownCamera):
                time.sleep(0.05)
        assert reply.frame_id == 41
        assert reply.status == "ok"
        assert all(len(p.grasps) <= 2 for p in reply.parts)
    with pytest.raises(ProtocolError, match="top_k"):
        PlanRequest(camera="cam0", top_k=np.bool_(True))


def _red_part_on_blue(order: str) -> np.ndarray:
    """A red part on a blue table, channels in ``order``: read in the other order, part and
    table are the same grey (no part)."""
    rgb = np.zeros((240, 320, 3), np.uint8)
    rgb[..., 2] = 76
    rgb[60:180, 100:220] = (200, 0, 0)
    return rgb if order == "rgb" else np.ascontiguousarray(rgb[..., ::-1])


def test_a_query_image_is_read_in_the_colour_order_given(service: ServiceProcess) -> None:
    """An RGB array (PIL, imageio, many camera SDKs) sent as BGR found no part: plan() could
    not say otherwise, as CameraPublisher.publish can."""
    rgb, bgr = _red_part_on_blue("rgb"), _red_part_on_blue("bgr")
    with GraspClient(connect=[service.endpoint], timeout_s=10) as client:
        want = client.plan("cam0", image=bgr)
        assert want.status == "ok"
        assert client.plan("cam0", image=rgb).status == "no_part"  # read as BGR: no contrast
        got = client.plan("cam0", image=rgb, color_order="rgb")
        assert [p.bbox for p in got.parts] == [p.bbox for p in want.parts] == [(100, 60, 120, 120)]
        with pytest.raises(ProtocolError, match="color_order"):
            client.plan("cam0", image=rgb, color_order="hsv")

    async def run() -> None:
        async with AsyncGraspClient(connect=[service.endpoint], timeout_s=10) as client:
            got = await client.plan("cam0", image=rgb, color_order="rgb")
            assert [p.bbox for p in got.parts] == [(100, 60, 120, 120)]

    asyncio.run(run())


def test_png_and_jpeg_bytes_are_query_images(service: ServiceProcess) -> None:
    import cv2

    bgr = _red_part_on_blue("bgr")
    with GraspClient(connect=[service.endpoint], timeout_s=10) as client:
        for ext in (".png", ".jpg"):
            data = cv2.imencode(ext, bgr)[1].tobytes()
            assert [p.bbox for p in client.plan("cam0", image=data).parts] == [(100, 60, 120, 120)]
        with pytest.raises(ProtocolError, match="neither PNG nor JPEG") as info:
            client.plan("cam0", image=bgr.tobytes())
        assert info.value.code == "bad_image"


@pytest.mark.parametrize(
    ("kwargs", "match", "code"),
    [
        (
            {"image": 42},
            "image must be a uint8 numpy array, PNG/JPEG bytes or the path",
            "bad_image",
        ),
        ({"gripper": "max_opening_px=80"}, "gripper must be a mapping", "bad_request"),
        ({"config": [("accept_cost", 0.5)]}, "config must be a mapping", "bad_request"),
        ({"frame_id": 2**63}, r"frame_id must be an integer in \[0, 2\*\*63\)", "bad_request"),
        # The request is checked before its image: the service would say bad_request too.
        (
            {"frame_id": -1, "image": np.zeros((8, 8), np.uint8)},
            "frame_id must be",
            "bad_request",
        ),
    ],
)
def test_client_side_mistakes_are_protocol_errors_before_sending(
    kwargs: dict[str, Any], match: str, code: str
) -> None:
    """They were TypeError, ValueError, a round trip to the service, or the wrong code."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    peer = open_session(mode="peer", connect=[], listen=[endpoint])
    try:
        with GraspClient(connect=[endpoint], timeout_s=0.5) as client:
            with pytest.raises(ProtocolError, match=match) as info:
                client.plan("cam0", **kwargs)
            assert info.value.code == code
    finally:
        peer.close()


class _StuckService:
    """A live token and a plan queryable that never answers: a real Zenoh peer, or a client
    of the peer at ``via`` (a service, whose clients then see both)."""

    def __init__(self, sid: str = "stuck", *, via: str | None = None) -> None:
        from quadgrasp_client.protocol import Keys

        self.endpoint = via or f"tcp/127.0.0.1:{free_port()}"
        if via is None:
            self.peer = open_session(mode="peer", connect=[], listen=[self.endpoint])
        else:
            self.peer = open_session(mode="client", connect=[via])
        keys = Keys("cell0")
        self.held: list[Any] = []
        self.queryable = self.peer.declare_queryable(keys.plan(sid), self.held.append)
        self.token = self.peer.liveliness().declare_token(keys.service(sid))

    def close(self) -> None:
        self.token.undeclare()
        self.queryable.undeclare()
        self.held.clear()
        self.peer.close()


def test_close_ends_queries_waiting_or_in_flight_at_once() -> None:
    """They used to run to their timeout and then blame the service ("no service instance
    took it", ServiceUnavailable)."""
    import threading

    stuck = _StuckService()
    try:
        for wait_for_service in (False, True):
            # A query in flight to a stuck instance; or one waiting for an instance of a
            # cell that has none.
            cell = "empty" if wait_for_service else "cell0"
            client = GraspClient(cell, connect=[stuck.endpoint], timeout_s=20)
            if not wait_for_service:
                client.wait_for_service(5)
            errors: list[BaseException] = []

            def ask(c: GraspClient = client, out: list[BaseException] = errors) -> None:
                try:
                    c.plan("cam0")
                except BaseException as exc:
                    out.append(exc)

            worker = threading.Thread(target=ask)
            worker.start()
            time.sleep(0.5)
            t0 = time.monotonic()
            client.close()
            worker.join(10)
            assert not worker.is_alive()
            assert time.monotonic() - t0 < 3
            assert len(errors) == 1
            assert type(errors[0]) is QuadgraspError
            assert "is closed" in str(errors[0])

        async def run() -> None:
            client = AsyncGraspClient(connect=[stuck.endpoint], timeout_s=20)
            await client.wait_for_service(5)
            task = asyncio.ensure_future(client.plan("cam0"))
            await asyncio.sleep(0.5)
            t0 = time.monotonic()
            await client.close()
            with pytest.raises(QuadgraspError, match="is closed"):
                await asyncio.wait_for(task, 5)
            assert time.monotonic() - t0 < 3

        asyncio.run(run())
    finally:
        stuck.close()


def test_an_async_query_given_up_on_ends_quietly(caplog: pytest.LogCaptureFixture) -> None:
    """A plan cancelled by its caller (asyncio.wait_for) went on in Zenoh, and when it ended
    after the event loop had closed, its callbacks logged 'Event loop is closed' tracebacks
    (zenoh.handlers' "callback error")."""
    stuck = _StuckService()
    client: AsyncGraspClient | None = None
    try:

        async def run() -> AsyncGraspClient:
            c = AsyncGraspClient(connect=[stuck.endpoint], timeout_s=1.0)
            await c.wait_for_service(5)
            with pytest.raises(TimeoutError):
                await asyncio.wait_for(c.plan("cam0"), 0.3)
            return c

        caplog.set_level(logging.DEBUG)
        client = asyncio.run(run())  # the loop is closed now; the client lives on
        time.sleep(2.0)  # past the query's own timeout
        errors = [r for r in caplog.records if r.levelno >= logging.WARNING]
        assert errors == [], [r.getMessage() for r in errors]
    finally:
        if client is not None:
            client._close()
        stuck.close()


def test_a_replica_gone_between_pick_and_send_is_not_a_session_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The replica picked dies before the query goes out (widened here: its token goes inside
    the pick). The sync client raised QuadgraspError ("the zenoh session cannot send it:
    Query was cancelled") instead of asking the other replica."""
    from quadgrasp_client import client as client_module

    from tests.conftest import start_service_in

    live = start_service_in(tmp_path, service_id="svc-b")
    stuck = _StuckService("svc-a", via=live.endpoint)  # sorts first: picked first
    original = client_module._ClientCore._pick
    state = {"done": False}

    def pick(self: client_module._ClientCore, *args: Any, **kwargs: Any) -> str:
        sid = original(self, *args, **kwargs)
        if sid == "svc-a" and not state["done"]:
            state["done"] = True
            stuck.token.undeclare()
            deadline = time.monotonic() + 5
            while "svc-a" in self.services() and time.monotonic() < deadline:
                time.sleep(0.01)
        return sid

    try:
        with GraspClient(connect=[live.endpoint], timeout_s=10) as client:
            deadline = time.monotonic() + 10
            while set(client.services()) != {"svc-a", "svc-b"}:
                assert time.monotonic() < deadline, client.services()
                time.sleep(0.05)
            monkeypatch.setattr(client_module._ClientCore, "_pick", pick)
            client._next = 0
            reply = client.plan("cam0", image=np.ascontiguousarray(_red_part_on_blue("bgr")))
            assert state["done"]
            assert reply.service_id == "svc-b"
    finally:
        monkeypatch.undo()
        stuck.queryable.undeclare()
        stuck.peer.close()
        assert live.stop() == 0
