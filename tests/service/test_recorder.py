"""The recorder process (ProcessSinkHub): bundles arrive whole and in order, a slow recorder
makes the service drop (and count) bundles rather than wait, a failing writer is counted."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from planner_core import Gripper, plan_grasp
from planner_core.scenes import demo_scene
from service.sinks.base import PlanBundle, PlanContext, PlanRecorder, write_all
from service.sinks.process import ProcessSinkHub, WriterSpec
from tests.service.recorder_writers import digest

DIGEST = "tests.service.recorder_writers:DigestWriter"


def _bundle(shape: str, sequence: int, *, scale: int = 1) -> PlanBundle:
    img = np.ascontiguousarray(demo_scene(shape).image)
    if scale > 1:  # a frame larger than the pipe to the recorder
        img = np.ascontiguousarray(np.tile(img, (scale, scale)))
    ctx = PlanContext(
        camera="cam0",
        frame_id=sequence,
        stamp_ns=1_700_000_000 * 10**9,
        image=img,
        gripper=Gripper(),
        sequence=sequence,
    )
    rec = PlanRecorder(ctx)
    plan_grasp(img, trace=rec)
    return rec.bundle


def _lines(path: Path) -> list[object]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_every_bundle_reaches_the_writer_whole_and_in_order(tmp_path: Path) -> None:
    out = tmp_path / "digests.jsonl"
    hub = ProcessSinkHub([WriterSpec(DIGEST, {"path": str(out)})], queue_depth=64)
    shapes = ["u_shape", "circle", "l_shape", "washer"]
    bundles = [_bundle(shapes[i % 4], i) for i in range(12)]
    # One frame of 1920x2560 (4.9 MB): more than the pipe holds, so it goes in pieces.
    bundles.append(_bundle("hexagon", 12, scale=4))
    log = PlanBundle(
        PlanContext.without_frame(stamp_ns=1, service_id="svc", sequence=13),
        log_line=("WARNING", "service", "a warning"),
    )
    bundles.append(log)
    for b in bundles:
        assert hub.submit(b)
    hub.close()
    stats = hub.stats()
    assert stats == {
        "written": 14,
        "dropped": 0,
        "failures": 0,
        "skipped_low_disk": 0,
        "queued": 0,
    }
    got = _lines(out)
    assert got[-1] == "closed"
    # The events' arrays are built in the recorder from what the planner kept: the same as
    # built here.
    assert got[:-1] == [json.loads(json.dumps(digest(b))) for b in bundles]


def test_a_slow_recorder_makes_the_service_drop_and_count(tmp_path: Path) -> None:
    out = tmp_path / "slow.jsonl"
    hub = ProcessSinkHub([WriterSpec(DIGEST, {"path": str(out), "delay_s": 0.3})], queue_depth=2)
    b = _bundle("circle", 0)
    accepted = [hub.submit(b) for _ in range(30)]
    hub.close()
    stats = hub.stats()
    assert not all(accepted)
    assert stats["dropped"] == accepted.count(False) > 0
    assert stats["written"] == accepted.count(True) == len(_lines(out)) - 1
    assert stats["queued"] == 0


def test_a_failing_writer_is_counted_and_the_others_still_write(tmp_path: Path) -> None:
    out = tmp_path / "ok.jsonl"
    specs = [
        WriterSpec("tests.service.recorder_writers:BrokenWriter"),
        WriterSpec(DIGEST, {"path": str(out)}),
        WriterSpec("no.such.module:Writer"),  # cannot be built: counted once
    ]
    hub = ProcessSinkHub(specs)
    for i in range(3):
        assert hub.submit(_bundle("square", i))
    hub.close()
    stats = hub.stats()
    assert stats["written"] == 3
    assert stats["failures"] == 3 + 1
    assert [d["sequence"] for d in _lines(out)[:-1]] == [0, 1, 2]  # type: ignore[index]


def test_after_close_bundles_are_dropped(tmp_path: Path) -> None:
    out = tmp_path / "closed.jsonl"
    hub = ProcessSinkHub([WriterSpec(DIGEST, {"path": str(out)})])
    assert hub.submit(_bundle("ellipse", 0))
    hub.close()
    assert not hub.submit(_bundle("ellipse", 1))
    hub.close()  # twice is harmless
    assert hub.stats()["dropped"] == 1
    assert len(_lines(out)) == 2


def test_a_bundle_that_does_not_pickle_is_dropped_not_raised(tmp_path: Path) -> None:
    out = tmp_path / "pickle.jsonl"
    hub = ProcessSinkHub([WriterSpec(DIGEST, {"path": str(out)})])
    bad = _bundle("circle", 0)
    bad.reply = {"oops": lambda: None}  # a bug somewhere: recording must not fail the plan
    assert not hub.submit(bad)
    assert hub.submit(_bundle("circle", 1))
    hub.close()
    assert hub.stats()["dropped"] == 1
    assert hub.stats()["written"] == 1
    assert [d["sequence"] for d in _lines(out)[:-1]] == [1]  # type: ignore[index]


def test_a_dead_recorder_is_logged_once_and_its_plans_counted_dropped(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """A recorder killed with -9 used to stop the recording silently."""
    hub = ProcessSinkHub([WriterSpec(DIGEST, {"path": str(tmp_path / "dead.jsonl")})])
    assert hub.submit(_bundle("ellipse", 0))
    hub._proc.kill()
    hub._proc.join(timeout=10)
    bundle = _bundle("ellipse", 1)
    with caplog.at_level(logging.ERROR, logger="service.sinks.process"):
        for _ in range(3):
            hub.submit(bundle)
    hub.close()
    gone = [r for r in caplog.records if "recorder process is gone" in r.getMessage()]
    assert len(gone) == 1
    assert "exit code -9" in gone[0].getMessage()
    assert hub.stats()["dropped"] >= 3


def test_a_restarted_service_keeps_the_previous_recording(tmp_path: Path) -> None:
    """The writers open their files "wb": a service restarted after a crash overwrote the
    recording of that crash (and left the old rotated files beside the new ones)."""
    from service.config import ServiceConfig
    from service.sinks.open import open_sinks, session_files

    mcap = tmp_path / "rec" / "cell.mcap"
    mcap.parent.mkdir()
    old = {mcap: b"first run", mcap.with_name("cell-0001.mcap"): b"first run, rotated"}
    for path, data in old.items():
        path.write_bytes(data)
    (tmp_path / "rec" / "cellar.mcap").write_bytes(b"another recording")
    hub = open_sinks(ServiceConfig(mcap=str(mcap)))
    assert hub is not None
    hub.submit(_bundle("ellipse", 0))
    hub.close()
    kept = {
        "rotated" if p.name.endswith("-0001.mcap") else "first": p.read_bytes()
        for p in mcap.parent.iterdir()
        if p.name.startswith("cell.") and p != mcap  # cell.<time>.mcap, cell.<time>-0001.mcap
    }
    assert kept == {"first": b"first run", "rotated": b"first run, rotated"}
    assert (tmp_path / "rec" / "cellar.mcap").read_bytes() == b"another recording"
    assert session_files(mcap) == [mcap]  # the new session, from the start
    assert mcap.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_record_keep_files_reaches_both_writers(tmp_path: Path) -> None:
    """``record_keep_files`` (TOML, --record-keep-files) is what each writer is made with."""
    from service.cli import build_parser, load_config
    from service.sinks.open import writer_specs

    rrd, mcap = str(tmp_path / "a.rrd"), str(tmp_path / "a.mcap")
    args = build_parser().parse_args(["--rrd", rrd, "--mcap", mcap, "--record-keep-files", "3"])
    config = load_config(args)
    assert config.record_keep_files == 3
    specs = writer_specs(config)
    assert [spec.kwargs["keep_files"] for spec in specs] == [3, 3]
    # And the writers take it (they are made in the recorder process from these specs).
    hub = ProcessSinkHub(specs, queue_depth=4)
    hub.submit(_bundle("ellipse", 0))
    hub.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "a.rrd"]


def test_a_nearly_full_disk_pauses_the_file_writers_and_counts(tmp_path: Path) -> None:
    """Below ``record_min_free_mib`` free, a file writer gets nothing (the health reply counts
    it); a writer without a file (a live viewer) goes on."""
    guarded, stream = tmp_path / "guarded.jsonl", tmp_path / "stream.jsonl"
    specs = [
        WriterSpec(DIGEST, {"path": str(guarded)}),
        WriterSpec("tests.service.recorder_writers:StreamWriter", {"out": str(stream)}),
    ]
    # More free space than any disk has: every file writer is paused from the start.
    hub = ProcessSinkHub(specs, min_free_bytes=1 << 60)
    for i in range(3):
        assert hub.submit(_bundle("square", i))
    hub.close()
    stats = hub.stats()
    assert stats["written"] == 3
    assert stats["skipped_low_disk"] == 3
    assert stats["failures"] == 0
    assert _lines(guarded) == ["closed"]
    assert [d["sequence"] for d in _lines(stream)[:-1]] == [0, 1, 2]  # type: ignore[index]


def test_record_min_free_mib_reaches_the_recorder(tmp_path: Path) -> None:
    """The TOML key reaches the recorder: an MCAP file on a disk with less free than asked
    for is left a valid, empty session; with 0 the plan is in it."""
    from mcap.reader import make_reader

    from service.config import ServiceConfig
    from service.sinks.open import open_sinks

    for min_free_mib, plans in ((1 << 30, 0), (0, 1)):
        mcap = tmp_path / f"rec-{min_free_mib}.mcap"
        hub = open_sinks(ServiceConfig(mcap=str(mcap), record_min_free_mib=min_free_mib))
        assert hub is not None
        hub.submit(_bundle("ellipse", 0))
        hub.close()
        assert hub.stats()["skipped_low_disk"] == 1 - plans
        with mcap.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        topics = {c.id: c.topic for c in summary.channels.values()}
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        requests = sum(n for cid, n in counts.items() if topics[cid] == "/quadgrasp/request")
        assert requests == plans


def test_session_files_past_9999_rotations(tmp_path: Path) -> None:
    """Rotated names grow to five digits at index 10000; a restart must move those aside too
    (they were missed, and the new session could overwrite them)."""
    from service.sinks.files import rotated_path
    from service.sinks.open import keep_previous, session_files

    path = tmp_path / "cell.mcap"
    names = [rotated_path(path, i) for i in (0, 1, 9999, 10000, 10001)]
    for n in names:
        n.write_bytes(b"x")
    for other in ("cell-1.mcap", "cell-0001.rrd", "cellar-0001.mcap", "cell-0002x.mcap"):
        (tmp_path / other).write_bytes(b"not this session")
    assert session_files(path) == names
    moved = keep_previous(path)
    assert len(moved) == 5
    assert session_files(path) == []
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("cell-")) == [
        "cell-0001.rrd",
        "cell-0002x.mcap",
        "cell-1.mcap",
    ]


def test_a_restart_keeps_a_suffixless_mcap_session_whole(tmp_path: Path) -> None:
    """``--mcap sess``: the MCAP writer names its rotated files sess-0001.mcap; a restart
    moved ``sess`` aside and left those to be overwritten."""
    from service.sinks.files import MCAP_SUFFIX, rotated_path
    from service.sinks.open import keep_previous

    path = tmp_path / "sess"
    files = [rotated_path(path, i, default_suffix=MCAP_SUFFIX) for i in range(3)]
    assert [f.name for f in files] == ["sess", "sess-0001.mcap", "sess-0002.mcap"]
    for f in files:
        f.write_bytes(b"first run")
    moved = keep_previous(path, default_suffix=MCAP_SUFFIX)
    assert len(moved) == 3
    assert not any(f.exists() for f in files)


class _FlakyWriter:
    """Fails while ``full`` is set, as a writer on a full disk does."""

    def __init__(self) -> None:
        self.full = False
        self.written = 0

    def write(self, bundle: PlanBundle) -> None:
        if self.full:
            raise OSError(28, "No space left on device")
        self.written += 1

    def close(self) -> None:
        pass


def test_a_run_of_writer_failures_is_logged_once(caplog: pytest.LogCaptureFixture) -> None:
    # A full disk logged two tracebacks for every plan (576 of 691 log lines in an audit).
    writer = _FlakyWriter()
    failing: dict[int, int] = {}
    bundle = _bundle("square", 0)
    with caplog.at_level(logging.WARNING, logger="service.sinks"):
        assert write_all([writer], bundle, failing=failing) == 0
        writer.full = True
        assert [write_all([writer], bundle, failing=failing) for _ in range(5)] == [1] * 5
        writer.full = False
        assert write_all([writer], bundle, failing=failing) == 0
    messages = [(r.getMessage(), r.exc_info is not None) for r in caplog.records]
    assert messages == [
        (
            "sink _FlakyWriter failed; planning goes on (further failures in a row are counted, "
            "not logged)",
            True,
        ),
        ("sink _FlakyWriter writes again", False),
    ]
    assert (writer.written, failing) == (2, {})


def test_refused_requests_are_recorded_with_the_camera_and_frame_they_asked_for(
    tmp_path: Path,
) -> None:
    """They were all recorded as camera '-', frame 0: a corrupt PNG from one camera among
    many left no trace of which camera or frame it was."""
    from quadgrasp_client import BadImage, CameraPublisher, FrameNotFound, GraspClient
    from quadgrasp_client.frames import FrameInfo
    from quadgrasp_client.protocol import Keys
    from quadgrasp_client.session import open_session

    from service.process import wait_for_frames
    from service.replay import summary
    from tests.conftest import start_service_in

    mcap = tmp_path / "session.mcap"
    svc = start_service_in(tmp_path, "--mcap", str(mcap))
    try:
        img = np.ascontiguousarray(demo_scene("square").image)
        with (
            CameraPublisher("cam0", connect=[svc.endpoint]) as cam,
            GraspClient(connect=[svc.endpoint], timeout_s=20) as client,
        ):
            cam.publish(img, frame_id=5)
            session = open_session(connect=[svc.endpoint])
            info = FrameInfo("png", frame_id=11, stamp_ns=1_800_000_000 * 10**9)
            session.put(
                Keys("cell0").camera("cam7"),
                b"\x89PNG\r\n\x1a\nnot really",
                attachment=info.to_json(),
            )
            session.close()
            assert wait_for_frames(client, 2)
            with pytest.raises(FrameNotFound):
                client.plan("cam0", frame_id=777)
            with pytest.raises(BadImage):
                client.plan("cam7", frame_id=11)
    finally:
        assert svc.stop() == 0, svc.log()
    refused = [
        (r["camera"], r["frame_id"], r["error"].split("]")[0]) for r in summary(mcap)["requests"]
    ]
    assert refused == [("cam0", 777, "[frame_not_found"), ("cam7", 11, "[bad_image")]
