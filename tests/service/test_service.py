"""The grasp service as a real process on loopback, through real Zenoh sessions."""

from __future__ import annotations

import asyncio
import ctypes
import json
import platform
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import zenoh
from quadgrasp_client import (
    AsyncGraspClient,
    BadImage,
    BadRequest,
    Busy,
    CameraPublisher,
    FrameNotFound,
    GraspClient,
    PartNotFound,
    PlannerFailed,
    QuadgraspError,
    TooLarge,
    UnknownCamera,
)
from quadgrasp_client.protocol import FrameInfo, Keys, PlanRequest, parse_error
from quadgrasp_client.session import open_session

from planner_core import plan_grasp
from planner_core.result import strip_timing
from planner_core.scenes import demo_scene, make_part, render_scene
from service.cli import main as service_main
from service.config import ZenohSettings
from service.security import TlsSettings
from tests.conftest import ServiceProcess, mcap_topic_counts, start_service_in


def _image(shape: str = "u_shape", **kw: float) -> np.ndarray:
    return np.ascontiguousarray(demo_scene(shape, **kw).image)  # type: ignore[arg-type]


def _wait_frame(client: GraspClient, camera: str, frame_id: int) -> None:
    """Until the service has the frame (publishing is asynchronous)."""
    deadline = time.monotonic() + 10
    while True:
        try:
            client.plan(camera, frame_id=frame_id)
            return
        except (UnknownCamera, FrameNotFound):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.02)


def test_plan_on_a_published_frame_matches_the_planner(service: ServiceProcess) -> None:
    img = _image()
    with (
        CameraPublisher("cam0", connect=[service.endpoint]) as cam,
        GraspClient(connect=[service.endpoint]) as client,
    ):
        info = cam.publish(img, frame_id=41)
        _wait_frame(client, "cam0", 41)
        reply = client.plan("cam0")
    local = plan_grasp(img).to_dict()
    assert strip_timing({k: reply.raw[k] for k in local}) == strip_timing(local)
    assert reply.status == "ok"
    assert reply.grasp is not None
    assert reply.raw["v"] == 1
    assert reply.camera == "cam0"
    assert reply.frame_id == 41
    assert reply.stamp_ns == info.stamp_ns
    assert reply.service_id == "svc-test"
    assert {"decode", "plan", "encode", "segment", "search", "total"} <= set(reply.timing_ms)
    assert reply.request_id is not None


def test_frames_stamped_far_from_the_service_clock_are_said_once(service: ServiceProcess) -> None:
    """A camera stamping 0 (or years off) stretches every recording's timeline; the frames are
    still planned on, and the log says which camera, once (not for each of its frames)."""
    img = _image()
    with (
        CameraPublisher("cam0", connect=[service.endpoint]) as cam,
        CameraPublisher("cam1", connect=[service.endpoint]) as good,
        GraspClient(connect=[service.endpoint]) as client,
    ):
        for k in range(3):
            cam.publish(img, frame_id=k, stamp_ns=k)
        good.publish(img, frame_id=7)
        _wait_frame(client, "cam0", 2)
        _wait_frame(client, "cam1", 7)
        assert client.plan("cam0").status == "ok"
    lines = [line for line in service.log().splitlines() if "frame stamps far off" in line]
    assert len(lines) == 1, lines
    assert "camera=cam0 frame_id=0 stamp_ns=0: behind this machine's clock by " in lines[0]


def test_query_carrying_its_own_image_and_part_selection(
    service: ServiceProcess, tmp_path: Path
) -> None:
    parts = [
        make_part("square", center_xy=(150, 240), size_px=120),
        make_part("circle", center_xy=(450, 240), size_px=140),
    ]
    img = np.ascontiguousarray(render_scene(parts, noise_sigma=2.0).image)
    png = tmp_path / "two.png"
    cv2.imwrite(str(png), img)
    with GraspClient(connect=[service.endpoint]) as client:
        raw = client.plan("anycam", image=img)
        from_png = client.plan("anycam", image=png)
        second = client.plan("anycam", image=img, part=1)
        with pytest.raises(PartNotFound, match=r"no part matches request\.part 5"):
            client.plan("anycam", image=img, part=5)
        narrow = client.plan("anycam", image=img, gripper={"max_opening_px": 60})
    assert len(raw.parts) == 2
    assert strip_timing(raw.raw["parts"]) == strip_timing(from_png.raw["parts"])
    assert [p.index for p in second.parts] == [1]
    assert second.grasp is not None
    assert second.grasp.part_index == 1
    assert narrow.status == "no_grasp"


def test_plain_get_on_the_wildcard_works_with_one_instance(service: ServiceProcess) -> None:
    img = _image("circle")
    session = open_session(connect=[service.endpoint])
    try:
        keys = Keys("cell0")
        data = img.tobytes()
        info = FrameInfo("mono8", 0, 0, width=img.shape[1], height=img.shape[0])
        req = PlanRequest(camera="x", image=info, request_id="r1")
        replies = list(
            session.get(keys.plan_any, payload=req.to_json(), attachment=data, timeout=10)
        )
    finally:
        session.close()
    assert len(replies) == 1
    assert replies[0].ok is not None
    body = json.loads(replies[0].ok.payload.to_bytes())
    assert body["request_id"] == "r1"
    assert body["status"] == "ok"


def _raw_get(
    endpoint: str, payload: bytes | None, attachment: bytes | None = None, key: str | None = None
) -> list[zenoh.Reply]:
    session = open_session(connect=[endpoint])
    try:
        return list(
            session.get(
                key or Keys("cell0").plan("svc-test"),
                payload=payload,
                attachment=attachment,
                timeout=10,
            )
        )
    finally:
        session.close()


def test_every_error_code_from_real_bad_requests(tmp_path: Path) -> None:
    cfg = tmp_path / "small.toml"
    cfg.write_text("[service]\nmax_frame_bytes = 200000\n")
    svc = start_service_in(tmp_path, "--config", str(cfg))
    try:
        img = _image()
        with (
            GraspClient(connect=[svc.endpoint]) as client,
            CameraPublisher("cam0", connect=[svc.endpoint]) as cam,
        ):
            # bad_request: not JSON, unknown field, wrong version, bad override
            for payload in (
                b"{not json",
                b'{"v":1,"camera":"c","colour":1}',
                b'{"v":2,"camera":"c"}',
                b'{"v":1,"camera":"a/b"}',
            ):
                (reply,) = _raw_get(svc.endpoint, payload)
                assert reply.err is not None
                assert parse_error(reply.err.payload.to_bytes())[0] == "bad_request"
            with pytest.raises(BadRequest, match="max_opening_px"):
                client.plan("cam0", image=img, gripper={"max_opening_px": -1})
            with pytest.raises(BadRequest, match="unknown field"):
                client.plan("cam0", image=img, config={"max_levels": 3})
            # A blur no plan needs is refused, not planned for minutes (or crashed OpenCV).
            with pytest.raises(BadRequest, match="smoothing_sigma_px"):
                client.plan("cam0", image=img, config={"smoothing_sigma_px": 1e4})
            # unknown_camera, then frame_not_found
            with pytest.raises(UnknownCamera):
                client.plan("nocam")
            small = np.ascontiguousarray(img[100:400, 150:500])
            cam.publish(small, frame_id=7)
            _wait_frame(client, "cam0", 7)
            with pytest.raises(FrameNotFound, match="no frame 8"):
                client.plan("cam0", frame_id=8)
            # bad_image: raw size mismatch, a PNG that is not one
            info = FrameInfo("mono8", 0, 0, width=10, height=10)
            req = PlanRequest(camera="c", image=info)
            (reply,) = _raw_get(svc.endpoint, req.to_json(), b"\x00" * 99)
            assert reply.err is not None
            assert parse_error(reply.err.payload.to_bytes())[0] == "bad_image"
            junk = tmp_path / "junk.png"
            junk.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
            with pytest.raises(BadImage):
                client.plan("cam0", image=junk)
            # too_large: over max_frame_bytes (640x480 mono8 = 307200 bytes)
            with pytest.raises(TooLarge):
                client.plan("cam0", image=img)
            # planner_error: a part clipped by the image edge
            clipped = np.full((120, 160), 30, np.uint8)
            clipped[0:60, 40:100] = 220
            with pytest.raises(PlannerFailed, match="clipped"):
                client.plan("cam0", image=clipped)
            health = client.health("svc-test")
        codes = health["errors_by_code"]
        for code in (
            "bad_request",
            "unknown_camera",
            "frame_not_found",
            "bad_image",
            "too_large",
            "planner_error",
        ):
            assert codes.get(code, 0) >= 1, (code, codes)
    finally:
        assert svc.stop() == 0


def test_busy_when_the_queue_is_full(tmp_path: Path) -> None:
    svc = start_service_in(tmp_path, "--workers", "1", "--queue-depth", "1")
    try:
        big = np.ascontiguousarray(demo_scene("merged_ellipses", size_hw=(960, 1280)).image)
        results: list[str] = []
        lock = threading.Lock()

        def one() -> None:
            with GraspClient(connect=[svc.endpoint], timeout_s=60) as client:
                try:
                    client.plan("c", image=big, config={"early_stop": False})
                    outcome = "ok"
                except Busy:
                    outcome = "busy"
            with lock:
                results.append(outcome)

        threads = [threading.Thread(target=one) for _ in range(16)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
        assert len(results) == 16
        assert "ok" in results
    finally:
        assert svc.stop() == 0
    busy = results.count("busy")
    assert busy >= 3
    # A storm of busy replies is logged a line a second, not a line a reply (the counters
    # have every one).
    lines = [line for line in svc.log().splitlines() if "plan error code=busy" in line]
    assert 1 <= len(lines) < busy
    assert f"busy={busy} " in svc.log()


def test_many_clients_at_once_while_a_camera_streams(service: ServiceProcess) -> None:
    """8 threads and an asyncio client, each with its own image, get their own answers while a
    camera publishes at 30 Hz."""
    shapes = ["square", "circle", "u_shape", "l_shape", "hexagon", "ellipse", "brace", "washer"]
    images = {s: _image(s, angle_rad=0.2) for s in shapes}
    expected = {s: strip_timing(plan_grasp(im).to_dict()["parts"]) for s, im in images.items()}
    stop = threading.Event()
    stream = _image("rectangle")

    published = [0]

    def camera() -> None:
        with CameraPublisher("cam0", connect=[service.endpoint]) as cam:
            while not stop.is_set():
                cam.publish(stream)
                published[0] += 1
                time.sleep(1 / 30)

    failures: list[str] = []

    def worker(shape: str) -> None:
        with GraspClient(connect=[service.endpoint], timeout_s=30) as client:
            for _ in range(6):
                reply = client.plan("mine", image=images[shape])
                if strip_timing(reply.raw["parts"]) != expected[shape]:
                    failures.append(shape)

    async def async_client() -> int:
        async with AsyncGraspClient(connect=[service.endpoint], timeout_s=30) as client:
            replies = await asyncio.gather(*[client.plan("mine", image=images[s]) for s in shapes])
        for s, r in zip(shapes, replies, strict=True):
            if strip_timing(r.raw["parts"]) != expected[s]:
                failures.append(f"async {s}")
        return len(replies)

    cam_thread = threading.Thread(target=camera)
    cam_thread.start()
    try:
        threads = [threading.Thread(target=worker, args=(s,)) for s in shapes]
        for t in threads:
            t.start()
        assert asyncio.run(async_client()) == 8
        for t in threads:
            t.join(timeout=120)
    finally:
        stop.set()
        cam_thread.join()
    with GraspClient(connect=[service.endpoint]) as client:
        streamed = client.plan("cam0")
        deadline = time.monotonic() + 5
        while (health := client.health())["frames_received"] < published[0]:
            assert time.monotonic() < deadline, (health["frames_received"], published[0])
            time.sleep(0.05)
    assert failures == []
    assert streamed.status == "ok"
    # Every frame the camera published while the clients ran arrived.
    assert published[0] >= 5
    assert health["frames_received"] == published[0]
    assert health["plans_served"] >= 8 * 6 + 8


def test_survives_a_burst_of_garbage(service: ServiceProcess) -> None:
    keys = Keys("cell0")
    rng = np.random.default_rng(7)
    good = _image("circle")
    info = FrameInfo("mono8", 0, 0, width=good.shape[1], height=good.shape[0])
    png = cv2.imencode(".png", good)[1].tobytes()
    payloads: list[tuple[bytes | None, bytes | None]] = [
        (None, None),
        (b"", None),
        (b"\xff\xfe", None),
        (b"[]", None),
        (b"null", None),
        (b'{"v":1}', None),
        (b'{"v":1,"camera":7}', None),
        (b'{"v":1,"camera":"c","frame_id":1e400}', None),
        (b'{"v":1,"camera":"c","frame_id":99999999999999999999999}', None),
        (b'{"v":1,"camera":"c","part":"x"}', None),
        (b'{"v":1,"camera":"c","gripper":{"max_opening_px":NaN}}', None),
        (b'{"v":1,"camera":"c","config":[1,2]}', None),
        (b"[" * 100000, None),
        (PlanRequest("c", image=info).to_json(), good.tobytes()[:1000]),
        (PlanRequest("c", image=FrameInfo("png", 0, 0)).to_json(), png[: len(png) // 2]),
        (PlanRequest("c", image=FrameInfo("jpeg", 0, 0)).to_json(), b"\xff\xd8\xff"),
        (
            PlanRequest("c", image=FrameInfo("mono8", 0, 0, width=32768, height=32768)).to_json(),
            b"\x00" * 10,
        ),
        (b'{"v":1,"camera":"c","image":{"encoding":"bmp"}}', b"xx"),
    ]
    payloads += [
        (bytes(rng.integers(0, 256, int(n)).astype(np.uint8)), None)
        for n in rng.integers(1, 3000, 20)
    ]
    session = open_session(connect=[service.endpoint])
    try:
        publisher = session.declare_publisher(keys.camera("cam0"))
        for data, att in payloads:
            replies = list(
                session.get(keys.plan("svc-test"), payload=data, attachment=att, timeout=10)
            )
            assert len(replies) == 1, data[:50] if data else data
            assert replies[0].err is not None
            code = parse_error(replies[0].err.payload.to_bytes())[0]
            assert code in {"bad_request", "bad_image", "too_large"}, (
                code,
                data[:60] if data else data,
            )
            # Garbage on the camera key too.
            publisher.put(data or b"x", attachment=att)
        publisher.put(b"\x00" * 10, attachment=b'{"encoding":"mono8","width":5,"height":5}')
        publisher.put(b"\x00", attachment=b"not json")
        publisher.undeclare()
    finally:
        session.close()
    with GraspClient(connect=[service.endpoint]) as client:
        reply = client.plan("x", image=good)
        health = client.health()
    assert reply.status == "ok"
    assert service.proc.poll() is None
    assert health["bad_frames"] >= len(payloads)


def test_sigterm_stops_cleanly_and_withdraws_the_token(tmp_path: Path) -> None:
    svc = start_service_in(tmp_path, service_id="svc-term")
    with GraspClient(connect=[svc.endpoint]) as client:
        assert client.wait_for_service() == "svc-term"
        assert client.services() == ["svc-term"]
        assert svc.stop(signal.SIGTERM) == 0
        deadline = time.monotonic() + 10
        while client.services() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert client.services() == []
    assert "signal=SIGTERM stopping" in svc.log()
    assert "stopped service_id=svc-term" in svc.log()


# tgkill(2), which signals one thread of another process; its number per architecture.
_SYS_TGKILL = {"x86_64": 234, "aarch64": 131}


@pytest.mark.skipif(
    sys.platform != "linux" or platform.machine() not in _SYS_TGKILL, reason="Linux tgkill"
)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_taken_by_a_zenoh_thread_still_stops_the_service(
    tmp_path: Path, sig: signal.Signals
) -> None:
    """The kernel hands a process-directed signal to any of its threads that takes it first;
    here it goes to one of Zenoh's, on purpose. The service used to sleep on through it
    (its main thread was never woken to run the handler) until SIGKILL."""
    svc = start_service_in(tmp_path, service_id="svc-thread-sig")
    tasks = Path(f"/proc/{svc.proc.pid}/task")
    names = {int(t.name): (t / "comm").read_text().strip() for t in tasks.iterdir()}
    zenoh_tids = [tid for tid, name in names.items() if name.startswith(("rx-", "net-", "app-"))]
    assert zenoh_tids, names
    libc = ctypes.CDLL(None, use_errno=True)
    assert libc.syscall(_SYS_TGKILL[platform.machine()], svc.proc.pid, zenoh_tids[0], sig) == 0
    try:
        code = svc.proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        svc.stop()  # a process-directed SIGINT does stop it
        pytest.fail(f"the service ignored {sig.name} for 15 s:\n{svc.log()}")
    assert code == 0
    assert f"signal={sig.name} stopping" in svc.log()
    assert "stopped service_id=svc-thread-sig" in svc.log()


def test_sigusr1_dumps_every_thread_and_keeps_serving(tmp_path: Path) -> None:
    svc = start_service_in(tmp_path, service_id="svc-usr1")
    svc.proc.send_signal(signal.SIGUSR1)
    deadline = time.monotonic() + 10
    while "in wait_for_stop" not in svc.log() and time.monotonic() < deadline:
        time.sleep(0.05)
    log = svc.log()
    assert "in wait_for_stop" in log, log  # the main thread, waiting for a stop signal
    assert "in _dispatch" in log  # and the planning threads
    assert "in _work" in log
    with GraspClient(connect=[svc.endpoint]) as client:
        assert client.health()["service_id"] == "svc-usr1"
    assert svc.stop() == 0


def test_a_service_session_refused_by_its_router_says_the_router_answers() -> None:
    """A service in client mode whose router accepts TCP but never completes Zenoh's
    handshake (a refused login or certificate looks like that): the error says the router
    answered, so it is not down."""
    with socket.create_server(("127.0.0.1", 0)) as mute:
        endpoint = f"tcp/127.0.0.1:{mute.getsockname()[1]}"
        settings = ZenohSettings(mode="client", listen=(), connect=(endpoint,))
        with pytest.raises(QuadgraspError, match="cannot open the service's zenoh session") as info:
            settings.open_session(Keys("cell0"))
    assert f"{endpoint} accepted a TCP connection" in str(info.value)


def test_check_config(tmp_path: Path) -> None:
    good = tmp_path / "good.toml"
    good.write_text(
        '[zenoh]\nmode = "client"\nconnect = ["tcp/10.0.0.1:7447"]\n'
        '[service]\ncell = "press-3"\nworkers = 3\n'
    )
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "service",
            "--config",
            str(good),
            "--check-config",
            "--service-id",
            "a",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    cfg = json.loads(out.stdout)
    assert cfg["cell"] == "press-3"
    assert cfg["workers"] == 3
    assert cfg["record_keep_files"] == 0  # every file, unless asked
    # A client listens nowhere: the peer's default listen endpoint is not reported for it.
    assert cfg["zenoh"] == {"mode": "client", "listen": [], "connect": ["tcp/10.0.0.1:7447"]}
    for text, fragment in (
        ('[service]\ncell = "a/b"\n', "cell"),
        ("[service]\nworkers = 0\n", "workers"),
        ("[service]\nrecord_keep_files = -1\n", "record_keep_files"),
        ("[service]\nrecord_keep_files = true\n", "record_keep_files"),
        ("[service]\ncolour = 1\n", "unknown keys"),
        ('[zenoh]\nmode = "router"\n', "mode"),
        ("[zenoh\n", "bad.toml"),
    ):
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        out = subprocess.run(
            [sys.executable, "-m", "service", "--config", str(bad), "--check-config"],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert out.returncode == 2, text
        assert fragment in out.stderr, (text, out.stderr)
    # The file may also be given to --check-config itself.
    short = subprocess.run(
        [sys.executable, "-m", "service", "--check-config", str(good)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert short.returncode == 0, short.stderr
    assert json.loads(short.stdout)["cell"] == "press-3"


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("[zenoh]\nlisten = 5\n", "zenoh.listen"),
        ("zenoh = 1\n", "must be a table [zenoh]"),
        ("service = 1\n", "must be a table [service]"),
        (
            '[zenoh]\nmode = "client"\nconnect = ["tcp/10.0.0.1:7447"]\n'
            'listen = ["tcp/0.0.0.0:1"]\n',
            "a client listens nowhere",
        ),
        # Endpoints Zenoh cannot parse passed the check, and the service then failed to start.
        ('[zenoh]\nconnect = ["tcp/"]\n', "zenoh.connect): 'tcp/' is not a zenoh endpoint"),
        ('[zenoh]\nlisten = ["/x"]\n', "zenoh.listen): '/x' is not a zenoh endpoint"),
        # Zenoh parses these too; the session then failed to open (exit 1 after the check's 0).
        ('[zenoh]\nlisten = ["tcp/127.0.0.1"]\n', "'tcp/127.0.0.1': expected tcp/HOST:PORT"),
        ('[zenoh]\nlisten = ["tcp/127.0.0.1:99999"]\n', "with a port 0..65535"),
        ('[zenoh]\nlisten = ["tcp/127.0.0.1:abc"]\n', "expected tcp/HOST:PORT"),
        ('[zenoh]\nconnect = ["foo/127.0.0.1:7600"]\n', "unknown protocol 'foo'"),
    ],
)
def test_a_mistyped_config_is_a_config_error_not_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, fragment: str
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    assert service_main(["--check-config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert fragment in err
    assert "Traceback" not in err


def test_an_unknown_log_level_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        service_main(["--log-level", "bogus", "--check-config"])
    assert info.value.code == 2
    assert "invalid choice: 'BOGUS'" in capsys.readouterr().err


def test_a_client_config_with_tls_needs_no_empty_listen(tmp_path: Path) -> None:
    """The peer's default listen endpoint (plain tcp) used to stay in a client's settings
    and fail TLS's every-endpoint-encrypted check unless the file said ``listen = []``."""
    ca = tmp_path / "ca.pem"
    ca.write_text("-----BEGIN CERTIFICATE-----\nnot parsed here\n-----END CERTIFICATE-----\n")
    settings = ZenohSettings(
        mode="client",
        connect=("tls/10.0.0.1:7447",),
        tls=TlsSettings(root_ca_certificate=ca),
    )
    assert settings.listen == ()


@pytest.mark.parametrize("option", ["--mcap", "--rrd"])
def test_a_service_that_cannot_make_its_recording_exits_1_with_one_line(
    tmp_path: Path, option: str
) -> None:
    # The writers open their files in the recorder process: the service used to start, serve
    # and exit 0 without recording anything, after one warning.
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    target = blocker / "session.mcap"
    out = subprocess.run(
        [sys.executable, "-m", "service", option, str(target), "--listen", "tcp/127.0.0.1:0"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 1, out.stderr
    assert (
        f"grasp-service: cannot start: cannot record to {target}: a file in its path is not a "
        "folder" in out.stderr
    )
    assert "Traceback" not in out.stderr
    assert "started service_id" not in out.stderr


def test_a_service_that_cannot_listen_exits_1_with_one_line() -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        out = subprocess.run(
            [sys.executable, "-m", "service", "--listen", f"tcp/127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    assert out.returncode == 1
    assert "grasp-service: cannot start: cannot open the service's zenoh session" in out.stderr
    assert "Address already in use" in out.stderr
    assert "Traceback" not in out.stderr


def test_planner_processes_give_the_same_answers(tmp_path: Path) -> None:
    svc = start_service_in(tmp_path, "--processes", "2", service_id="svc-pool")
    try:
        shapes = ["square", "u_shape", "washer"]
        images = {s: _image(s) for s in shapes}
        with GraspClient(connect=[svc.endpoint], timeout_s=30) as client:
            for s in shapes:
                reply = client.plan("c", image=images[s])
                assert strip_timing(reply.raw["parts"]) == strip_timing(
                    plan_grasp(images[s]).to_dict()["parts"]
                )
            # Errors raised in a planner process come back as typed error replies.
            junk = tmp_path / "junk.png"
            junk.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
            with pytest.raises(BadImage):
                client.plan("c", image=junk)
            with pytest.raises(PlannerFailed, match="sides must be"):
                client.plan("c", image=np.zeros((4, 4, 3), np.uint8))
            health = client.health()
        assert health["config"]["processes"] == 2
    finally:
        assert svc.stop() == 0, svc.log()


def _running(pid: int) -> bool:
    """The process exists and is not a zombie."""
    status = Path(f"/proc/{pid}/status")
    return status.exists() and "zombie" not in status.read_text()


def test_sigterm_to_the_whole_process_group_still_stops_cleanly(tmp_path: Path) -> None:
    """systemd's stop (KillMode=control-group) and ``kill -TERM -- -PGID`` signal every
    process of the service: the planner and recorder processes died of it, failing the plans
    in flight (``internal``) and leaving the recording without its summary. They leave
    stopping to the service now, which finishes those plans and closes the recording."""
    import os

    mcap = tmp_path / "s.mcap"
    svc = start_service_in(
        tmp_path, "--processes", "2", "--mcap", str(mcap), service_id="svc-group"
    )
    parts = [
        make_part("u_shape", center_xy=(110 + 210 * i, 110 + 185 * j), size_px=120)
        for i in range(6)
        for j in range(5)
    ]
    heavy = np.ascontiguousarray(render_scene(parts, size_hw=(960, 1280)).image)
    outcomes: list[str] = []
    try:
        with GraspClient(connect=[svc.endpoint], timeout_s=60) as client:
            client.wait_for_service()
            children = [
                int(p)
                for p in subprocess.run(
                    ["pgrep", "-P", str(svc.proc.pid)], capture_output=True, text=True, check=False
                ).stdout.split()
            ]
            assert len(children) >= 3  # two planners and the recorder

            def ask() -> None:
                try:
                    client.plan("c", image=heavy, config={"early_stop": False})
                    outcomes.append("ok")
                except QuadgraspError as exc:
                    outcomes.append(repr(exc))

            threads = [threading.Thread(target=ask) for _ in range(6)]
            for t in threads:
                t.start()
            deadline = time.monotonic() + 30
            while client.health("svc-group")["queued"] < 2:  # four in flight, two queued
                assert time.monotonic() < deadline, "the queries never queued up"
                time.sleep(0.01)
            for pid in [svc.proc.pid, *children]:
                os.kill(pid, signal.SIGTERM)
            for t in threads:
                t.join(timeout=60)
            code = svc.proc.wait(timeout=60)
    finally:
        svc.stop()
    assert code == 0, svc.log()
    assert outcomes == ["ok"] * 6, outcomes
    assert "died" not in svc.log()
    assert mcap_topic_counts(mcap)["/quadgrasp/request"] == 6


def test_planner_processes_do_not_outlive_a_killed_service(tmp_path: Path) -> None:
    import os

    svc = start_service_in(tmp_path, "--processes", "2", service_id="svc-kill")
    children = [
        int(p)
        for p in subprocess.run(
            ["pgrep", "-P", str(svc.proc.pid)], capture_output=True, text=True, check=False
        ).stdout.split()
    ]
    assert len(children) >= 2
    os.kill(svc.proc.pid, signal.SIGKILL)
    svc.proc.wait(timeout=10)
    deadline = time.monotonic() + 10
    alive = children
    while alive and time.monotonic() < deadline:
        alive = [p for p in alive if _running(p)]
        time.sleep(0.1)
    assert alive == []
