"""The client library as its READMEs describe it: mistakes refused before anything is sent,
part selectors, and the publisher's life cycle, against real Zenoh sessions and services."""

from __future__ import annotations

import asyncio
import math
import time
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
