"""grasp-replay on the sample sessions in recordings/: verify, summary, conversion, re-sending."""

from __future__ import annotations

import collections
import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planner_core import Gripper, plan_grasp
from planner_core.scenes import demo_scene
from service.replay import main as replay_main
from service.replay import read_plans, summary, verify
from service.sinks.base import PlanBundle, PlanContext, PlanRecorder
from service.sinks.mcap_writer import McapWriter
from tests.conftest import ServiceProcess, free_port, rrd_rows, start_service_in

RECORDINGS = Path(__file__).resolve().parents[2] / "recordings"
SESSIONS = sorted(RECORDINGS.glob("*.mcap"))


def test_there_are_sample_sessions() -> None:
    assert len(SESSIONS) >= 2
    assert sum(p.stat().st_size for p in SESSIONS) < 8_000_000


@pytest.mark.parametrize("session", SESSIONS, ids=lambda p: p.stem)
def test_sessions_verify_and_match_their_golden_summary(session: Path) -> None:
    golden = json.loads(session.with_suffix(".summary.json").read_text())
    assert summary(session) == golden
    out = subprocess.run(
        [sys.executable, "-m", "service.replay", str(session), "--verify"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    # Verified: every request that was planned, answered (a reply) or refused after planning
    # (an error, with its frame), e.g. part_not_found.
    verified = sum(
        r["image_shape"] is not None and (r["reply"] is not None or r["error"] is not None)
        for r in golden["requests"]
    )
    assert f"{verified} plans verified, 0 differ" in out.stdout


def test_a_changed_reply_is_reported_with_a_diff(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    img = np.ascontiguousarray(demo_scene("ellipse").image)
    path = tmp_path / "tampered.mcap"
    writer = McapWriter(path)
    for i, cost_shift in enumerate((0.0, 0.01, 0.0)):
        rec = PlanRecorder(PlanContext("cam0", i, 0, img, Gripper(), request_id=f"r{i}"))
        result = plan_grasp(img, trace=rec)
        reply = result.to_dict()
        reply["grasp"]["cost"] += cost_shift
        if i == 2:  # deep inside: cut off from view when a whole key was printed
            reply["parts"][-1]["levels"][-1]["candidates"] += 1
        rec.bundle.reply = reply
        writer.write(rec.bundle)
    writer.close()
    assert verify(path) == 1
    out = capsys.readouterr().out
    assert "request r1" in out
    assert "request r0" not in out
    want = result.to_dict()
    cost = want["grasp"]["cost"]
    assert f"grasp.cost: recorded {json.dumps(cost + 0.01)}, replayed {json.dumps(cost)}" in out
    n = want["parts"][-1]["levels"][-1]["candidates"]
    last = len(want["parts"]) - 1
    level = len(want["parts"][-1]["levels"]) - 1
    assert f"parts[{last}].levels[{level}].candidates: recorded {n + 1}, replayed {n}" in out
    assert "2 differ" in out


def _session_with_costs_scaled(path: Path, factors: tuple[float, ...]) -> None:
    """A session of the ellipse, one plan per factor, each reply's costs scaled by it."""
    img = np.ascontiguousarray(demo_scene("ellipse").image)
    writer = McapWriter(path)
    for i, factor in enumerate(factors):
        rec = PlanRecorder(PlanContext("cam0", i, 0, img, Gripper(), request_id=f"r{i}"))
        reply = plan_grasp(img, trace=rec).to_dict()
        reply["grasp"]["cost"] *= factor
        reply["parts"][0]["grasp"]["cost"] *= factor
        rec.bundle.reply = reply
        writer.write(rec.bundle)
    writer.close()


def test_floats_equal_to_rounding_verify_unless_exact(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Another CPU rounds the last bits otherwise (the sample sessions, made on another
    machine, replay up to ~5e-14 apart on an AVX2 one): that is the same plan, said so, and
    a failure only with --exact. A float farther apart than 1e-9 is a difference."""
    path = tmp_path / "rounded.mcap"
    _session_with_costs_scaled(path, (1.0, 1.0 + 4e-16, 1.0 + 3e-14))
    assert verify(path) == 0
    out = capsys.readouterr().out
    assert "3 plans verified, 0 differ" in out
    assert "2 of them equal only to within floating-point rounding" in out
    assert "largest relative difference 3.0e-14" in out
    assert verify(path, exact=True) == 1
    out = capsys.readouterr().out
    assert "request r0" not in out
    assert "request r1" in out
    assert "request r2" in out
    assert "2 differ" in out
    assert "floating-point" not in out
    assert replay_main([str(path), "--verify", "--exact"]) == 1
    assert replay_main([str(path), "--verify"]) == 0
    capsys.readouterr()

    far = tmp_path / "far.mcap"
    _session_with_costs_scaled(far, (1.0 + 1e-8,))
    assert verify(far) == 1
    assert "grasp.cost: recorded" in capsys.readouterr().out


def _with_requests_edited(src: Path, dst: Path, edit: Any) -> None:
    """A copy of an MCAP session whose /quadgrasp/request JSON objects went through ``edit``
    (mcap's own reader and writer)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with src.open("rb") as f, dst.open("wb") as g:
        writer = Writer(g)
        writer.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            sid = 0
            if schema is not None:
                if schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(
                        schema.name, schema.encoding, schema.data
                    )
                sid = schemas[schema.id]
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, sid
                )
            data = message.data
            if channel.topic == "/quadgrasp/request":
                req = json.loads(data)
                edit(req)
                data = json.dumps(req).encode()
            writer.add_message(
                channels[channel.id],
                log_time=message.log_time,
                data=data,
                publish_time=message.publish_time,
                sequence=message.sequence,
            )
        writer.finish()


def test_settings_this_version_cannot_read_are_said_not_a_traceback(tmp_path: Path) -> None:
    """A session recorded by a newer service (a planner setting this one does not know):
    --rrd raised InvalidConfigError with a traceback; it now converts every plan, those it
    cannot trace again with their frame and recorded reply and a line saying why, and
    --verify counts them as differing."""
    future = tmp_path / "future.mcap"
    _with_requests_edited(
        RECORDINGS / "shapes.mcap", future, lambda req: req["config"].update(future_knob=1)
    )
    out = tmp_path / "future.rrd"
    assert "Traceback" not in _to_rrd(future, out).stderr
    # As the original session converts: every frame is there.
    original = tmp_path / "original.rrd"
    _to_rrd(RECORDINGS / "shapes.mcap", original)
    assert rrd_rows(out)["/camera/top/image"] == rrd_rows(original)["/camera/top/image"] > 0
    verified = subprocess.run(
        [sys.executable, "-m", "service.replay", str(future), "--verify"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert verified.returncode == 1
    assert "future_knob" in verified.stdout
    assert "Traceback" not in verified.stderr


def test_a_session_cut_short_is_read_to_its_last_chunk(tmp_path: Path) -> None:
    session = RECORDINGS / "tray.mcap"
    cut = tmp_path / "cut.mcap"
    data = session.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    whole = list(read_plans(session))
    part = list(read_plans(cut))
    assert 0 < len(part) < len(whole)
    assert [p.request for p in part[:-1]] == [p.request for p in whole[: len(part) - 1]]
    assert verify(cut) == 0


def test_a_plan_cut_off_before_its_reply_is_left_out_not_called_refused(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A plan's request, frame and overlays can fill one chunk and its reply the next: a file
    cut between the two held that plan as if it had been refused (no reply, no error), and
    --verify counted it "without a plan". It is left out, with a warning."""
    data = (RECORDINGS / "tray.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    left_out = 0
    for size in range(100_000, len(data), 16_384):
        cut.write_bytes(data[:size])
        caplog.clear()
        for plan in read_plans(cut):
            # Every plan read is whole: refused before planning (no frame), or answered.
            assert plan.image is None or plan.reply is not None or plan.error is not None
        left_out += any("cut off before its reply" in r.getMessage() for r in caplog.records)
    assert left_out > 0  # the case was met


def _to_rrd(session: Path, out: Path) -> subprocess.CompletedProcess[str]:
    """``grasp-replay SESSION --rrd OUT``, which must succeed; its outcome."""
    proc = subprocess.run(
        [sys.executable, "-m", "service.replay", str(session), "--rrd", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    return proc


def test_conversion_to_rerun(tmp_path: Path) -> None:
    session = RECORDINGS / "shapes.mcap"
    out = tmp_path / "shapes.rrd"
    _to_rrd(session, out)
    rows = rrd_rows(out)
    golden = json.loads(session.with_suffix(".summary.json").read_text())
    # Each camera's frames under its own entity: shapes.mcap has two cameras, "top" and
    # "side", whose frame ids overlap.
    cameras = collections.Counter(
        r["camera"] for r in golden["requests"] if r["image_shape"] is not None
    )
    assert len(cameras) == 2
    assert {c: rows[f"/camera/{c}/image"] for c in cameras} == cameras
    assert "/camera/image" not in rows


def _republish(session: Path, endpoint: str) -> subprocess.CompletedProcess[str]:
    """``grasp-replay SESSION --republish`` to ``endpoint``, 50x the recorded pace."""
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "service.replay",
            str(session),
            "--republish",
            "--connect",
            endpoint,
            "--speed",
            "50",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_republish_to_a_live_service(service: ServiceProcess, tmp_path: Path) -> None:
    session = tmp_path / "shapes.mcap"
    shutil.copy(RECORDINGS / "shapes.mcap", session)
    out = _republish(session, service.endpoint)
    assert out.returncode == 0, out.stdout + out.stderr
    golden = json.loads((RECORDINGS / "shapes.summary.json").read_text())
    want = f"{golden['planned']} queries answered (0 with the error recorded for them), 0 failed"
    assert want in out.stdout


def test_a_query_with_its_own_image_is_republished_with_it(tmp_path: Path) -> None:
    """A query that carried its image was republished as a frame published to the camera
    (among the live camera's frames) and a query for it by id."""
    from quadgrasp_client import GraspClient

    mcap = tmp_path / "own.mcap"
    svc = start_service_in(tmp_path, "--mcap", str(mcap), service_id="svc-rec")
    try:
        with GraspClient(connect=[svc.endpoint], timeout_s=10) as client:
            client.wait_for_service()
            image = np.ascontiguousarray(demo_scene("hexagon").image)
            assert client.plan("bench9", image=image, frame_id=7).status == "ok"
    finally:
        assert svc.stop() == 0, svc.log()
    (plan,) = read_plans(mcap)
    assert plan.request["query_image"] is True
    live = start_service_in(tmp_path, service_id="svc-live")
    try:
        out = _republish(mcap, live.endpoint)
        with GraspClient(connect=[live.endpoint], timeout_s=10) as client:
            health = client.health()
    finally:
        assert live.stop() == 0, live.log()
    assert out.returncode == 0, out.stdout + out.stderr
    assert "frame 7 of bench9 (in the query): ok" in out.stdout
    assert health["frames_received"] == 0  # nothing was published to the live cell


def _foreign_mcap(path: Path, *, topic: str = "/other", data: bytes = b"{}") -> Path:
    """A valid MCAP file another tool wrote (by default, no quadgrasp topic in it)."""
    from mcap.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("x", "jsonschema", b"{}")
        channel = w.register_channel(topic, "json", schema)
        w.add_message(channel, 0, data, 0)
        w.finish()
    return path


@pytest.mark.parametrize(
    ("content", "mode", "fragment"),
    [
        (b"", "--verify", "is not an MCAP file"),
        (b"hello\n", "--summary", "is not an MCAP file"),
        (b"RRF2....", "--rrd", "is not an MCAP file"),
        (None, "--verify", "holds no recorded plan request"),
        (None, "--rrd", "holds no recorded plan request"),
        # --summary printed "plans": 0 with exit 0, --republish answered 0 queries with exit 0
        # (and a file that is no MCAP file was a traceback there, after connecting).
        (None, "--summary", "holds no recorded plan request"),
        (None, "--republish", "holds no recorded plan request"),
        (b"hello\n", "--republish", "is not an MCAP file"),
        ("request", "--rrd", "is not a request quadgrasp records (no gripper, config)"),
        ("request", "--verify", "is not a request quadgrasp records"),
    ],
)
def test_a_file_that_is_no_session_is_an_error_not_a_pass(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    content: bytes | None,
    mode: str,
    fragment: str,
) -> None:
    """Empty, text, an .rrd by mistake, another tool's MCAP: exit 2 and say so (they all
    'verified' 0 plans with exit 0, and --rrd wrote an empty recording)."""
    path = tmp_path / "x.mcap"
    if content is None:
        _foreign_mcap(path)
    elif content == "request":
        _foreign_mcap(path, topic="/quadgrasp/request", data=b'{"camera": "cam0"}')
    else:
        path.write_bytes(content)
    out = tmp_path / "out.rrd"
    args = [str(path), mode, *([str(out)] if mode == "--rrd" else [])]
    if mode == "--republish":  # nothing listens there: the file must be refused first
        args += ["--connect", f"tcp/127.0.0.1:{free_port()}", "--timeout", "0.5"]
    assert replay_main(args) == 2
    err = capsys.readouterr().err
    assert fragment in err
    assert "Traceback" not in err
    assert not out.exists()


def test_rrd_refuses_to_overwrite_the_session_it_converts(tmp_path: Path) -> None:
    victim = tmp_path / "cell.mcap"
    shutil.copy(RECORDINGS / "cell.mcap", victim)
    before = victim.read_bytes()
    assert replay_main([str(victim), "--rrd", str(victim)]) == 2
    # Through a hard link too (it used to convert onto the file it was reading).
    link = tmp_path / "link.mcap"
    link.hardlink_to(victim)
    assert replay_main([str(link), "--rrd", str(victim)]) == 2
    assert victim.read_bytes() == before


def test_a_corrupt_tail_reads_to_the_last_good_chunk(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    """A power loss may leave zeros at the end of a file: its decompressor failed with a
    ZstdError traceback in every mode."""
    data = (RECORDINGS / "tray.mcap").read_bytes()
    bad = tmp_path / "zeros.mcap"
    bad.write_bytes(data[: len(data) * 2 // 3] + bytes(4096))
    assert replay_main([str(bad), "--summary"]) == 0
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    assert "cannot be read beyond byte" in caplog.text
    plans = json.loads(captured.out)["plans"]
    assert 0 < plans < summary(RECORDINGS / "tray.mcap")["plans"]
    assert replay_main([str(bad), "--verify"]) == 0
    assert "unreadable beyond byte" in capsys.readouterr().out  # the last line says so


def test_a_failure_in_reading_a_record_is_no_end_of_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Only reading the file's bytes may end a session early: a bug in decoding a frame
    was taken for a corrupt tail, and --verify passed having checked nothing."""
    import service.replay as replay

    def broken(msg: object) -> object:
        raise AttributeError("a bug")

    monkeypatch.setattr(replay, "_image", broken)
    with pytest.raises(AttributeError, match="a bug"):
        verify(RECORDINGS / "tray.mcap")


@pytest.mark.parametrize("keep", [4, 20, 100, -1000])
def test_a_file_cut_anywhere_reads_without_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], keep: int
) -> None:
    """Cuts inside the magic, a record header or the summary section raised struct.error."""
    data = (RECORDINGS / "tray.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:keep])
    code = replay_main([str(cut), "--summary"])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    if keep == -1000:  # every chunk is there: every plan reads
        assert code == 0
        assert json.loads(captured.out)["plans"] == summary(RECORDINGS / "tray.mcap")["plans"]
    else:
        assert code in (0, 2)


def test_republish_a_calibrated_session_with_selectors_and_a_gripper_in_mm(
    tmp_path: Path,
) -> None:
    """cell.mcap asks for parts by table point and region, with a gripper in mm. Republished,
    3 of its 4 queries failed: the recorded part selector was sent as a dict, and the mm
    gripper was dropped. Now each is answered as recorded, the refused one refused again."""
    (first, *_) = list(read_plans(RECORDINGS / "cell.mcap"))
    camera, calibration = first.request["camera"], first.request["calibration"]
    toml = tmp_path / "svc.toml"
    toml.write_text(
        f"[cameras.{camera}]\n"
        + "".join(f"{k} = {json.dumps(v)}\n" for k, v in calibration.items())
    )
    svc = start_service_in(tmp_path, "--config", str(toml))
    try:
        out = _republish(RECORDINGS / "cell.mcap", svc.endpoint)
    finally:
        assert svc.stop() == 0, svc.log()
    golden = json.loads((RECORDINGS / "cell.summary.json").read_text())
    # The refused one (part_not_found, after planning) is refused again: as recorded, no
    # failure (it was counted failed, exit 1).
    refused = [r for r in golden["requests"] if r["error"] is not None]
    assert [r["image_shape"] is not None for r in refused] == [True] * len(refused)
    total = golden["planned"] + len(refused)
    assert (
        f"{total} queries answered ({len(refused)} with the error recorded for them), "
        "0 failed, 0 not sent" in out.stdout
    ), out.stdout + out.stderr
    assert "part_not_found" in out.stdout
    assert "(as recorded)" in out.stdout
    assert out.returncode == 0


def test_rrd_conversion_keeps_the_recorded_query_numbers(tmp_path: Path) -> None:
    """The query timeline took the plan's place in the file (0, 1, ...): wrong for a rotated
    file, whose first plan is not the service's query 0."""
    rerun_chunk = pytest.importorskip("rerun.chunk")
    img = np.ascontiguousarray(demo_scene("ellipse").image)
    path = tmp_path / "later.mcap"
    writer = McapWriter(path)
    for seq in (7, 8):
        ctx = PlanContext("cam0", seq, 0, img, Gripper(), request_id=f"r{seq}", sequence=seq)
        rec = PlanRecorder(ctx)
        rec.bundle.reply = plan_grasp(img, trace=rec).to_dict()
        writer.write(rec.bundle)
    writer.close()
    out = tmp_path / "later.rrd"
    assert replay_main([str(path), "--rrd", str(out)]) == 0
    queries = []
    for chunk in rerun_chunk.RrdReader(out).store().stream():
        if str(chunk.entity_path) == "/log":
            batch = chunk.to_record_batch()
            queries += batch.column(batch.schema.get_field_index("query")).to_pylist()
    assert queries == [7, 8]


def _log_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of an .rrd file's ``log`` entity in the order they were logged: text, level
    and the frame, query and stamp timelines."""
    rerun_chunk = pytest.importorskip("rerun.chunk")
    rows: list[tuple[bytes, dict[str, Any]]] = []
    for chunk in rerun_chunk.RrdReader(path).stream():
        if str(chunk.entity_path) != "/log":
            continue
        batch = chunk.to_record_batch()

        def column(name: str, batch: Any = batch) -> list[Any]:
            col = batch.column(batch.schema.get_field_index(name))
            return list(col.cast("int64").to_pylist() if name == "stamp" else col.to_pylist())

        for row_id, text, level, frame, query, stamp in zip(
            column("rerun.controls.RowId"),
            column("TextLog:text"),
            column("TextLog:level"),
            column("frame"),
            column("query"),
            column("stamp"),
            strict=True,
        ):
            (text,), (level,) = text, level  # one of each a row
            row = {"text": text, "level": level, "frame": frame, "query": query, "stamp": stamp}
            rows.append((row_id, row))
    return [row for _, row in sorted(rows, key=lambda r: r[0])]  # row ids grow as logged


def _scalars(path: Path, entity: str) -> list[float]:
    """The values logged on a Scalars entity of an .rrd file, from rerun's own reader."""
    rerun_chunk = pytest.importorskip("rerun.chunk")
    values: list[float] = []
    for chunk in rerun_chunk.RrdReader(path).stream():
        if str(chunk.entity_path) != entity:
            continue
        batch = chunk.to_record_batch()
        for name, col in zip(batch.schema.names, batch.columns, strict=True):
            if name.endswith(":scalars"):
                values += [float(v[0]) for v in col.to_pylist()]
    return values


def test_rrd_conversion_shows_the_recorded_timings(tmp_path: Path) -> None:
    """The plans are traced again on this machine; their timings were this machine's (a
    plan that took 100 ms on the cell showed 16)."""
    img = np.ascontiguousarray(demo_scene("ellipse").image)
    session = tmp_path / "timed.mcap"
    writer = McapWriter(session)
    rec = PlanRecorder(PlanContext("cam0", 0, 0, img, Gripper(), request_id="r0"))
    reply = plan_grasp(img, trace=rec).to_dict()
    reply["timing_ms"].update(segment=40.0, search=83.0, total=123.0)
    for level in reply["parts"][0]["levels"]:
        level["time_ms"] = 10.0 * level["level"]
    rec.bundle.reply = reply
    writer.write(rec.bundle)
    writer.close()
    out = tmp_path / "timed.rrd"
    _to_rrd(session, out)
    assert _scalars(out, "/timing/total") == [123.0]
    levels = [lv["level"] for lv in reply["parts"][0]["levels"]]
    for level in levels:
        assert _scalars(out, f"/timing/level_{level}") == [10.0 * level]


def test_rrd_conversion_keeps_the_service_log_lines(tmp_path: Path) -> None:
    """The service's own log lines (``/quadgrasp/service_log``) go into the .rrd as the live
    recording logs them (a TextLog on ``log``: ``logger: message`` at its level, at the frame
    and query of the plan before it), at their recorded time and in their place among the
    plans; the conversion dropped them."""
    from mcap.reader import make_reader

    from service.sinks.rerun_writer import RerunWriter

    img = np.ascontiguousarray(demo_scene("ellipse").image)
    lines = [
        ("WARNING", "service.server", "frame refused key=quadgrasp/cell0/camera/c/image"),
        ("CRITICAL", "service.planning", "planner process 0 died; starting a new one"),
        ("ERROR", "service.server", "internal error request_id=r1\nTraceback (most recent...)"),
    ]

    def line(i: int) -> PlanBundle:
        ctx = PlanContext.without_frame(stamp_ns=10**18 + i, service_id="svc-a")
        return PlanBundle(ctx, log_line=lines[i])

    def plan(seq: int) -> PlanBundle:
        ctx = PlanContext("cam0", seq, 0, img, Gripper(), request_id=f"r{seq}", sequence=seq)
        rec = PlanRecorder(ctx)
        rec.bundle.reply = plan_grasp(img, trace=rec).to_dict()
        return rec.bundle

    session, live = tmp_path / "logged.mcap", tmp_path / "live.rrd"
    mcap, rerun = McapWriter(session), RerunWriter(live)  # the service's two recorders
    for bundle in (line(0), plan(0), line(1), plan(1), line(2)):
        mcap.write(bundle)
        rerun.write(bundle)
    mcap.close()
    rerun.close()
    with session.open("rb") as f:
        recorded_ns = [
            m.log_time
            for _, c, m in make_reader(f).iter_messages()
            if c.topic == "/quadgrasp/service_log"
        ]
    assert len(recorded_ns) == 3

    out = tmp_path / "logged.rrd"
    _to_rrd(session, out)
    converted = _log_rows(out)
    # In recorded order among the plans (each plan's own row: its INFO summary line).
    assert [row["text"].split(" ")[0] for row in converted] == [
        "service.server:",
        "plan",
        "service.planning:",
        "plan",
        "service.server:",
    ], converted
    got = [row for row in converted if row["level"] != "INFO"]
    want = [row for row in _log_rows(live) if row["level"] != "INFO"]
    assert [row["level"] for row in want] == ["WARNING", "CRITICAL", "ERROR"]
    assert [row["text"] for row in want] == [f"{name}: {msg}" for _, name, msg in lines]
    # As the live recording has them: text, level, the frame and query of the plan before
    # each (they were all at frame 0, query 0), and the time the service logged it (the MCAP
    # file's Log timestamp; its log_time is when the recorder wrote it).
    assert got == want
    assert [(row["frame"], row["query"]) for row in got] == [(0, 0), (0, 0), (1, 1)]
    assert [row["stamp"] for row in got] == [10**18 + i for i in range(3)]
    assert all(t > 10**18 + 10 for t in recorded_ns)
