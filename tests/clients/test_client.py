"""The client library: discovery, timeouts, typed errors, the CLI, and wire decoding."""

from __future__ import annotations

import asyncio
import json
import math
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st
from quadgrasp_client import (
    AsyncGraspClient,
    CameraPublisher,
    GraspClient,
    GraspTimeout,
    PartSelector,
    ProtocolError,
    QuadgraspError,
    ServiceUnavailable,
)
from quadgrasp_client.frames import encode_file
from quadgrasp_client.protocol import FrameInfo, Keys, PlanRequest, check_name
from quadgrasp_client.session import SessionConfigError, open_session

from planner_core.scenes import demo_scene
from service.process import wait_for_frames
from tests.conftest import ServiceProcess, free_port


def test_no_service_is_a_typed_error_within_the_timeout() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    peer = open_session(mode="peer", connect=[], listen=[endpoint])
    try:
        with GraspClient(connect=[endpoint], timeout_s=0.5) as client:
            t0 = time.monotonic()
            with pytest.raises(ServiceUnavailable):
                client.plan("cam0")
            assert time.monotonic() - t0 < 3
    finally:
        peer.close()


def test_a_session_that_cannot_open_says_whether_anything_listens() -> None:
    """Nothing on the port: said so. A port that accepts TCP but never completes Zenoh's
    handshake (what a refused login or certificate looks like from here): said so too."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(
        QuadgraspError, match=f"nothing accepts TCP connections at {re.escape(endpoint)}"
    ):
        open_session(connect=[endpoint], connect_timeout_s=0.5)
    with socket.create_server(("127.0.0.1", 0)) as mute:  # accepts, never speaks Zenoh
        mute_endpoint = f"tcp/127.0.0.1:{mute.getsockname()[1]}"
        with pytest.raises(QuadgraspError) as info:
            open_session(connect=[mute_endpoint], connect_timeout_s=0.5)
    message = str(info.value)
    assert f"{mute_endpoint} accepted a TCP connection" in message
    assert "refused in Zenoh's handshake" in message
    assert "nothing accepts" not in message


@pytest.mark.parametrize("timeout_s", [math.nan, math.inf, -1.0, 0.0, 1e12])
def test_session_timeouts_that_make_no_sense_are_typed_errors(timeout_s: float) -> None:
    # They were a ValueError or OverflowError traceback from inside the session or the waits
    # (nan, inf, 1e12), or a wait without end: Zenoh takes a negative connect timeout as none.
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(QuadgraspError, match="timeout_s must be a finite number"):
        open_session(connect=[endpoint], connect_timeout_s=timeout_s)
    with pytest.raises(QuadgraspError, match="timeout_s must be a finite number"):
        CameraPublisher("cam0", connect=[endpoint], connect_timeout_s=timeout_s)
    with pytest.raises(QuadgraspError, match="timeout_s must be a finite number"):
        GraspClient(connect=[endpoint], timeout_s=timeout_s)


@pytest.mark.parametrize("endpoint", ["foo", "", "tcp/", "127.0.0.1:7447"])
def test_an_endpoint_zenoh_cannot_parse_is_a_typed_error(endpoint: str) -> None:
    # It was zenoh's own ZError, not one of the client's exceptions.
    with pytest.raises(SessionConfigError, match="not a zenoh endpoint"):
        open_session(connect=[endpoint], connect_timeout_s=1.0)
    with pytest.raises(SessionConfigError, match="not a zenoh endpoint"):
        GraspClient(connect=[endpoint], timeout_s=1.0)
    with pytest.raises(SessionConfigError, match=r"listen: .* not a zenoh endpoint"):
        open_session(mode="peer", connect=[], listen=[endpoint], connect_timeout_s=1.0)


def test_a_service_that_never_answers_times_out() -> None:
    """A live token and a queryable that keeps its queries unanswered (not a mock: a real
    Zenoh peer that is simply stuck)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    peer = open_session(mode="peer", connect=[], listen=[endpoint])
    keys = Keys("cell0")
    held: list[zenoh.Query] = []
    queryable = peer.declare_queryable(keys.plan("stuck"), held.append)
    token = peer.liveliness().declare_token(keys.service("stuck"))
    try:
        with GraspClient(connect=[endpoint], timeout_s=0.5) as client:
            client.wait_for_service(5)
            t0 = time.monotonic()
            with pytest.raises(GraspTimeout) as info:
                client.plan("cam0")
            assert time.monotonic() - t0 < 3
            # The query's timeout, not what was left of it when the attempt was sent.
            assert info.value.timeout_s == 0.5
            assert "no reply within 0.5 s" in str(info.value)

        async def run() -> None:
            async with AsyncGraspClient(connect=[endpoint], timeout_s=0.5) as client:
                with pytest.raises(GraspTimeout) as info:
                    await client.plan("cam0")
                assert info.value.timeout_s == 0.5

        asyncio.run(run())
    finally:
        token.undeclare()
        queryable.undeclare()
        held.clear()
        peer.close()


def test_cli_publish_plan_and_health(service: ServiceProcess, tmp_path: Path) -> None:
    png = tmp_path / "part.png"
    cv2.imwrite(str(png), np.asarray(demo_scene("hexagon").image))
    base = [sys.executable, "-m", "quadgrasp_client.cli"]
    common = ["--connect", service.endpoint, "--cell", "cell0", "--timeout", "10"]
    pub = subprocess.run(
        [*base, "publish", str(png), "--camera", "cam0", *common],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert pub.returncode == 0, pub.stderr
    assert "frame_id=0" in pub.stdout
    out = None
    for _ in range(50):
        out = subprocess.run(
            [*base, "plan", "--camera", "cam0", "--json", *common],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        if out.returncode != 3:  # unknown_camera until the frame has arrived
            break
        time.sleep(0.1)
    assert out is not None
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["status"] == "ok"
    text = subprocess.run(
        [*base, "plan", "--camera", "cam0", *common, "--image", str(png)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert text.returncode == 0, text.stderr
    assert text.stdout.startswith("status: ok")
    ranked = subprocess.run(
        [*base, "plan", "--camera", "cam0", *common, "--image", str(png), "--json",
         "--top-k", "3", "--near-px", "320", "240", "--gripper", "max_opening_px=200"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )  # fmt: skip
    assert ranked.returncode == 0, ranked.stderr
    body = json.loads(ranked.stdout)
    assert len(body["parts"]) == 1
    assert len(body["parts"][0]["grasps"]) == 3
    nowhere = subprocess.run(
        [*base, "plan", "--camera", "cam0", *common, "--image", str(png),
         "--roi-px", "0", "0", "5", "5"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )  # fmt: skip
    assert nowhere.returncode == 3
    assert "part_not_found" in nowhere.stderr
    bad = subprocess.run(
        [*base, "plan", "--camera", "nocam", *common],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert bad.returncode == 3
    assert "unknown_camera" in bad.stderr
    health = subprocess.run(
        [*base, "health", *common], capture_output=True, text=True, timeout=60, check=False
    )
    assert health.returncode == 0, health.stderr
    assert json.loads(health.stdout)["service_id"] == "svc-test"


def _cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    """``grasp-client ARGS`` run as a user runs it."""
    return subprocess.run(
        [sys.executable, "-m", "quadgrasp_client.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_cli_option_values_that_make_no_sense_are_usage_errors(
    service: ServiceProcess, tmp_path: Path
) -> None:
    """Exit 2 with argparse's message naming the option, no traceback: a --timeout that is not
    a finite number of seconds was a traceback in publish (nan, inf), a session waiting
    forever (-1, Zenoh's "no timeout"), or an OverflowError traceback in the waits (1e12);
    an endpoint Zenoh cannot parse was a zenoh.ZError traceback; --count 0 or -3 and --fps -5
    or nan published nothing or unpaced, with exit 0."""
    png = tmp_path / "part.png"
    cv2.imwrite(str(png), np.asarray(demo_scene("hexagon").image))
    at = ["--connect", service.endpoint]
    pub = ["publish", str(png), "--camera", "cam0"]
    cases = {
        "--timeout": [[*pub, *at, "--timeout", t] for t in ("nan", "inf", "-1", "0")]
        + [[*cmd, *at, "--timeout", "1e12"] for cmd in (["health"], ["plan", "--camera", "c"])],
        "--connect": [["health", "--connect", "foo"], [*pub, "--connect", ""]],
        "--count": [[*pub, *at, "--count", n] for n in ("0", "-3")],
        "--fps": [[*pub, *at, "--fps", f] for f in ("-5", "nan", "1e-10")],
    }  # fmt: skip
    for option, runs in cases.items():
        for args in runs:
            out = _cli(*args, timeout=30)
            assert out.returncode == 2, (args, out.stdout, out.stderr)
            assert "Traceback" not in out.stderr, (args, out.stderr)
            assert f"error: argument {option}: expected" in out.stderr, (args, out.stderr)
            assert "published" not in out.stdout, (args, out.stdout)


def test_cli_request_mistakes_are_reported_before_the_session_opens(tmp_path: Path) -> None:
    """Nothing listens at the endpoint: a mistake in the request itself is still what the
    user is told, at once (it was reported only after the session had failed to open, as
    "cannot open a zenoh session", hiding the mistake behind the endpoint)."""
    not_an_image = tmp_path / "notes.txt"
    not_an_image.write_text("hello")
    at = ["--connect", f"tcp/127.0.0.1:{free_port()}", "--timeout", "10"]
    cases = [
        (["plan", "--camera", "cam0", "--gripper", "max_opening_px"], "--gripper takes NAME=VALUE"),
        (["plan", "--camera", "cam0", "--gripper", "=5"], "--gripper takes NAME=VALUE, got '=5'"),
        (["plan", "--camera", "cam0", "--near-px", "nan", "1"], "must be finite numbers"),
        (["plan", "--camera", "cam0", "--top-k", "0"], "request.top_k"),
        (["plan", "--camera", "a/b"], "invalid camera name 'a/b'"),
        (["plan", "--camera", "cam0", "--image", str(tmp_path / "missing.png")],
         "cannot read the image"),
        (["health", "--service-id", "a/b"], "invalid service name 'a/b'"),
        (["publish", str(tmp_path / "missing.png"), "--camera", "cam0"],
         "missing.png: no such file or folder"),
        (["publish", str(not_an_image), "--camera", "cam0"], "only .png, .jpg and .jpeg files"),
    ]  # fmt: skip
    for args, message in cases:
        out = _cli(*args, *at)
        assert out.returncode == 2, (args, out.stderr)
        assert message in out.stderr, (args, out.stderr)
        assert "cannot open a zenoh session" not in out.stderr, (args, out.stderr)
        assert "Traceback" not in out.stderr, (args, out.stderr)


def test_cli_publish_exits_once_the_last_frame_is_sent(
    service: ServiceProcess, tmp_path: Path
) -> None:
    """At 0.05 frames a second one file is sent and publish exits, the frame delivered (it
    slept one more frame period, 20 s, after the last frame before exiting)."""
    png = tmp_path / "part.png"
    cv2.imwrite(str(png), np.asarray(demo_scene("hexagon").image))
    t0 = time.monotonic()
    out = _cli("publish", str(png), "--camera", "cam0", "--connect", service.endpoint,
               "--fps", "0.05")  # fmt: skip
    took = time.monotonic() - t0
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["published part.png frame_id=0"]
    assert took < 15, f"publish took {took:.1f} s"
    with GraspClient(connect=[service.endpoint], timeout_s=10) as client:
        assert wait_for_frames(client, 1)


def test_a_query_no_instance_takes_ends_with_a_typed_timeout_that_says_so(
    service: ServiceProcess,
) -> None:
    """Pinned to an instance that does not exist: Zenoh ends the query without a reply (no
    queryable), the sync and async clients say so rather than "no reply within 30 s"."""
    with GraspClient(connect=[service.endpoint], timeout_s=30) as client:
        client.wait_for_service()
        with pytest.raises(GraspTimeout, match="no service instance took it"):
            client.plan("cam0", service_id="nobody")

    async def run() -> None:
        async with AsyncGraspClient(connect=[service.endpoint], timeout_s=30) as client:
            with pytest.raises(GraspTimeout, match="no service instance took it"):
                await client.plan("cam0", service_id="nobody")

    asyncio.run(run())


def test_publisher_frame_ids_count_up(service: ServiceProcess) -> None:
    img = np.asarray(demo_scene("circle").image)
    with CameraPublisher("cam9", connect=[service.endpoint], first_frame_id=5) as cam:
        assert cam.publish(img).frame_id == 5
        assert cam.publish(img).frame_id == 6
        assert cam.publish(img, frame_id=100).frame_id == 100
        assert cam.publish(img).frame_id == 101
        with pytest.raises(ProtocolError):
            cam.publish(img.astype(np.float32))  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["", "a/b", "*", "a b", "$x", "cam?", "x" * 65, 7, None])
def test_names_that_could_widen_a_key_are_refused(name: object) -> None:
    with pytest.raises(ProtocolError):
        check_name("camera", name)
    with pytest.raises(QuadgraspError):
        GraspClient(
            str(name) if name is not None else "a/b", connect=["tcp/127.0.0.1:1"], timeout_s=0.1
        )


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_request_decoding_never_fails_untyped(data: bytes) -> None:
    try:
        req = PlanRequest.from_json(data)
    except ProtocolError as exc:
        code = exc.code
    else:
        code = "ok"
        assert check_name("camera", req.camera) == req.camera
    assert code in {"ok", "bad_request", "bad_image"}


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3)
    ),
    max_leaves=10,
)


@settings(max_examples=300, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(
            ["v", "camera", "frame_id", "part", "gripper", "config", "request_id", "image", "extra"]
        ),
        json_values,
    )
)
def test_request_objects_are_validated_or_refused(obj: dict[str, object]) -> None:
    try:
        req = PlanRequest.from_json(json.dumps(obj).encode())
    except ProtocolError:
        return
    # Anything accepted round-trips through the encoder.
    assert PlanRequest.from_json(req.to_json()) == req


@settings(max_examples=300, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(["encoding", "width", "height", "frame_id", "stamp_ns", "x"]), json_values
    )
)
def test_frame_attachments_are_validated_or_refused(obj: dict[str, object]) -> None:
    try:
        info = FrameInfo.from_json(json.dumps(obj).encode())
    except ProtocolError as exc:
        code = exc.code
    else:
        code = "ok"
        assert FrameInfo.from_json(info.to_json()) == info
        if info.raw_size is not None:
            assert info.width is not None
            assert info.height is not None
            assert 1 <= info.width <= 32768
            assert 1 <= info.height <= 32768
    assert code in {"ok", "bad_image"}


def test_requests_the_client_cannot_send_are_protocol_errors(tmp_path: Path) -> None:
    """Mistakes seen before sending raise ProtocolError with the service's code, not a
    foreign exception (an unreadable image file was FileNotFoundError, an override that is
    not a JSON value TypeError)."""
    with pytest.raises(ProtocolError, match="cannot read the image") as info:
        encode_file(tmp_path / "missing.png")
    assert info.value.code == "bad_image"
    with pytest.raises(ProtocolError, match="must be JSON values") as info:
        PlanRequest(camera="cam0", config={"x": {1, 2}})  # refused when made, not when sent
    assert info.value.code == "bad_request"


def test_a_part_selector_takes_a_list() -> None:
    assert PartSelector("near_px", [1, 2]) == PartSelector("near_px", (1, 2))  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match="needs 2 numbers"):
        PartSelector("near_px", [1, 2, 3])  # type: ignore[arg-type]
