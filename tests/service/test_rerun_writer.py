"""The Rerun sink: files read back with rerun's own reader match the planner's trace."""

from __future__ import annotations

import collections
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planner_core import Gripper, PlannerConfig, Reason, plan_grasp
from planner_core.scenes import demo_scene
from service.sinks.base import PlanBundle, PlanContext, PlanRecorder
from service.sinks.rerun_writer import MAX_LAYOUT_CAMERAS, RerunWriter
from tests.conftest import mcap_topic_counts, rrd_rows

rerun_chunk = pytest.importorskip("rerun.chunk")


def _bundle(shape: str, sequence: int, **cfg: object) -> PlanBundle:
    img = np.ascontiguousarray(demo_scene(shape).image)
    ctx = PlanContext(
        camera="cam0",
        frame_id=10 + sequence,
        stamp_ns=1_700_000_000 * 10**9,
        image=img,
        gripper=Gripper(),
        request_id=f"r{sequence}",
        service_id="svc",
        sequence=sequence,
    )
    rec = PlanRecorder(ctx)
    plan_grasp(img, gripper=ctx.gripper, config=PlannerConfig(**cfg), trace=rec)  # type: ignore[arg-type]
    return rec.bundle


def test_every_level_and_candidate_is_recorded(tmp_path: Path) -> None:
    path = tmp_path / "plans.rrd"
    bundles = [_bundle("u_shape", 0, early_stop=False), _bundle("circle", 1)]
    writer = RerunWriter(path)
    for b in bundles:
        writer.write(b)
    writer.close()
    rows = rrd_rows(path)
    assert rows["/camera/cam0/image"] == 2
    assert rows["/camera/cam0/boundary"] == 2
    # One row per level per plan for windows, candidates and pairs: entity paths per level.
    levels = collections.Counter(ev.level for b in bundles for ev in b.levels)
    assert set(levels) == {1, 2, 3, 4, 5}
    # The second plan stops earlier: it clears the deeper levels the first drew (one row).
    cleared = {ev.level for ev in bundles[0].levels} - {ev.level for ev in bundles[1].levels}
    assert cleared
    for level, n in levels.items():
        drawn = n + (level in cleared)
        assert rows[f"/camera/cam0/windows/level_{level}"] == drawn
        assert rows[f"/camera/cam0/candidates/level_{level}"] == drawn
        assert rows[f"/camera/cam0/pairs/level_{level}"] == drawn
        assert rows[f"/timing/level_{level}"] == n
    assert rows["/timing/total"] == 2
    assert rows["/camera/cam0/grasp"] == 2
    assert rows["/log"] == 2
    # And the number of candidate points logged equals the trace's.
    points = 0
    for chunk in rerun_chunk.RrdReader(path).store().stream():
        if str(chunk.entity_path).startswith("/camera/cam0/candidates/"):
            batch = chunk.to_record_batch()
            if "Points2D:positions" not in batch.schema.names:  # a Clear
                continue
            column = batch.column(batch.schema.get_field_index("Points2D:positions"))
            points += sum(len(v) for v in column.to_pylist())
    assert points == sum(len(c) for b in bundles for c in b.candidates)


def test_errors_are_text_logs_and_images_are_optional(tmp_path: Path) -> None:
    path = tmp_path / "err.rrd"
    writer = RerunWriter(path)
    writer.write(
        PlanBundle(
            PlanContext("cam0", 0, 0, None, Gripper(), sequence=3),
            error=("unknown_camera", "no frame received from camera 'cam0'"),
        )
    )
    writer.close()
    rows = rrd_rows(path)
    assert rows["/log"] == 1
    assert "/camera/cam0/image" not in rows


def _log_texts(path: Path) -> list[str]:
    """Every text on the ``log`` entity of an .rrd file, from rerun's own reader."""
    texts: list[str] = []
    for chunk in rerun_chunk.RrdReader(path).stream():
        if str(chunk.entity_path) != "/log":
            continue
        batch = chunk.to_record_batch()
        for name, column in zip(batch.schema.names, batch.columns, strict=True):
            if name.endswith(":text"):
                texts += [str(v[0] if isinstance(v, list) else v) for v in column.to_pylist()]
    return texts


def test_a_plan_refused_after_planning_is_logged_with_its_error(tmp_path: Path) -> None:
    """The plan line said status=ok for a request answered part_not_found."""
    path = tmp_path / "refused.rrd"
    bundle = _bundle("circle", 0)
    bundle.error = ("part_not_found", "no part matches request.part 5")
    writer = RerunWriter(path)
    writer.write(bundle)
    writer.write(_bundle("square", 1))
    writer.close()
    texts = _log_texts(path)
    plans = [t for t in texts if t.startswith("plan query=")]
    assert len(plans) == 2
    assert "status=part_not_found" in plans[0]
    assert "status=ok" in plans[1]


def test_files_rotate_by_size(tmp_path: Path) -> None:
    path = tmp_path / "rot.rrd"
    writer = RerunWriter(path, max_bytes=200_000)
    for i in range(4):
        writer.write(_bundle("square", i))
    writer.close()
    assert len(writer.files) >= 2
    assert writer.files[1].name == "rot-0001.rrd"
    total = sum(rrd_rows(f)["/camera/cam0/image"] for f in writer.files)
    assert total == 4
    for f in writer.files:  # every file carries the static annotation context
        assert rrd_rows(f)["/camera"] == 1


def test_rotation_keeps_the_newest_files(tmp_path: Path) -> None:
    path = tmp_path / "kept.rrd"
    writer = RerunWriter(path, max_bytes=200_000, keep_files=1)
    for i in range(4):
        writer.write(_bundle("square", i))
    writer.close()
    assert len(writer.files) >= 3
    # The one being written last (it rotated after the last plan: nothing in it yet) and the
    # one finished before it, with that plan.
    assert sorted(tmp_path.iterdir()) == sorted(writer.files[-2:])
    assert rrd_rows(writer.files[-1])["/camera/cam0/image"] == 0
    rows = rrd_rows(writer.files[-2])
    assert rows["/camera"] == 1
    assert rows["/camera/cam0/image"] >= 1


def test_grasp_plan_writes_an_rrd(tmp_path: Path) -> None:
    import cv2

    png = tmp_path / "scene.png"
    cv2.imwrite(str(png), np.asarray(demo_scene("hexagon").image))
    rrd = tmp_path / "one.rrd"
    out = subprocess.run(
        [sys.executable, "-m", "service.plan_cli", str(png), "--rrd", str(rrd)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    rows = rrd_rows(rrd)
    # grasp-plan names the camera after the image file.
    assert rows["/camera/scene/image"] == 1
    assert rows["/camera/scene/windows/level_1"] == 1


def test_the_service_records_every_plan_error_and_warning(tmp_path: Path) -> None:
    from quadgrasp_client import GraspClient, UnknownCamera
    from quadgrasp_client.protocol import Keys
    from quadgrasp_client.session import open_session

    from tests.conftest import start_service_in

    rrd, mcap = tmp_path / "session.rrd", tmp_path / "session.mcap"
    svc = start_service_in(tmp_path, "--rrd", str(rrd), "--mcap", str(mcap))
    try:
        img = np.ascontiguousarray(demo_scene("u_shape").image)
        with GraspClient(connect=[svc.endpoint], timeout_s=20) as client:
            for _ in range(3):
                assert client.plan("c", image=img).status == "ok"
            with pytest.raises(UnknownCamera):
                client.plan("nocam")
            session = open_session(connect=[svc.endpoint])
            session.put(Keys("cell0").camera("cam0"), b"junk", attachment=b"not json")
            session.close()
            while client.health()["bad_frames"] < 1:
                time.sleep(0.05)
            recording = client.health()["recording"]
    finally:
        assert svc.stop() == 0, svc.log()
    assert recording["dropped"] == 0
    rows = rrd_rows(rrd)
    assert rows["/camera/c/image"] == 3  # as the MCAP file's /c/image
    assert rows["/log"] == 5  # three plans, one error reply, one warning (the refused frame)
    counts = mcap_topic_counts(mcap)
    assert counts["/c/image"] == 3
    assert counts["/quadgrasp/reply"] == 3
    assert counts["/quadgrasp/log"] == 1
    assert counts["/quadgrasp/service_log"] == 1


# Polling the .rrd while the recorder is still finishing it can meet it without its footer.
@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_recordings_survive_a_killed_service(tmp_path: Path) -> None:
    """kill -9 the service: the recorder process notices, finishes both files and exits; the
    MCAP is readable by mcap's own reader and the .rrd by rerun's."""
    import os
    import signal

    from quadgrasp_client import GraspClient

    from service.replay import read_plans
    from tests.conftest import start_service_in

    rrd, mcap = tmp_path / "k.rrd", tmp_path / "k.mcap"
    svc = start_service_in(tmp_path, "--rrd", str(rrd), "--mcap", str(mcap))
    img = np.ascontiguousarray(demo_scene("square").image)
    with GraspClient(connect=[svc.endpoint], timeout_s=20) as client:
        for _ in range(3):
            client.plan("c", image=img)
        while client.health()["recording"]["written"] < 3:
            time.sleep(0.05)
    os.kill(svc.proc.pid, signal.SIGKILL)
    svc.proc.wait(timeout=10)
    # The recorder exits within about a second of its parent, having finished both files:
    # then the seeking reader (which needs the footer) reads the MCAP.
    from mcap.reader import make_reader

    summary = None
    for _ in range(200):
        try:
            with mcap.open("rb") as f:
                summary = make_reader(f).get_summary()
            if summary is not None:
                break
        except Exception:  # still being finished
            pass
        time.sleep(0.1)
    assert summary is not None
    assert len(list(read_plans(mcap))) == 3
    assert rrd_rows(rrd)["/camera/c/image"] == 3


def test_overlays_sit_on_the_pixels_they_name(tmp_path: Path) -> None:
    """Rerun puts the top-left pixel's centre at (0.5, 0.5), the planner at (0, 0): the
    candidates were drawn half a pixel up and left of their contacts."""
    img = np.ascontiguousarray(demo_scene("ellipse").image)
    rec = PlanRecorder(PlanContext("cam0", 0, 0, img, Gripper()))
    plan_grasp(img, trace=rec)
    path = tmp_path / "px.rrd"
    writer = RerunWriter(path)
    writer.write(rec.bundle)
    writer.close()
    logged = []
    for chunk in rerun_chunk.RrdReader(path).store().stream():
        if str(chunk.entity_path) == "/camera/cam0/candidates/level_1":
            batch = chunk.to_record_batch()
            column = batch.column(batch.schema.get_field_index("Points2D:positions"))
            logged += [p for row in column.to_pylist() for p in row]
    want = next(b for b in rec.bundle.candidates if b.level == 1).p1
    # (In another order: the accepted ones are drawn last, see the test below.)
    got = np.array(logged)
    np.testing.assert_allclose(
        got[np.lexsort(got.T)], (want + 0.5)[np.lexsort((want + 0.5).T)], atol=1e-4
    )


def test_accepted_candidates_are_drawn_over_the_rejected(tmp_path: Path) -> None:
    """The viewer draws a later point over an earlier one: an accepted candidate whose dot
    came before a rejected neighbour's was hidden by it. Accepted ones are logged last."""
    img = np.ascontiguousarray(demo_scene("u_shape").image)
    rec = PlanRecorder(PlanContext("cam0", 0, 0, img, Gripper()))
    plan_grasp(img, config=PlannerConfig(early_stop=False, max_level=3), trace=rec)
    path = tmp_path / "order.rrd"
    writer = RerunWriter(path)
    writer.write(rec.bundle)
    writer.close()
    classes: dict[str, list[int]] = collections.defaultdict(list)
    for chunk in rerun_chunk.RrdReader(path).store().stream():
        entity = str(chunk.entity_path)
        if entity.startswith("/camera/cam0/candidates/"):
            batch = chunk.to_record_batch()
            column = batch.column(batch.schema.get_field_index("Points2D:class_ids"))
            classes[entity] += [c for row in column.to_pylist() for c in row]
    assert len(classes) == 3
    mixed = 0
    for entity, ids in classes.items():
        accepted = [c == Reason.ACCEPTED for c in ids]
        assert accepted == sorted(accepted), entity  # all the accepted ones at the end
        mixed += 0 < sum(accepted) < len(accepted)
    assert mixed  # some level has both
    for level, entity_ids in enumerate(sorted(classes.items()), start=1):
        want = np.concatenate([b.reason for b in rec.bundle.candidates if b.level == level])
        assert sorted(entity_ids[1]) == sorted(want.tolist())


def test_a_plan_with_fewer_levels_clears_the_deeper_ones(tmp_path: Path) -> None:
    """The viewer shows each entity's latest value: a plan stopping at level 1 after one that
    went to level 4 showed the older plan's level 2-4 windows and candidates over its frame.
    They are cleared at the new plan's time now (and a frame without parts clears the
    boundary image)."""
    path = tmp_path / "fewer.rrd"
    writer = RerunWriter(path)
    levels = []
    for i, name in enumerate(["merged_ellipses", "rectangle"]):
        img = np.ascontiguousarray(demo_scene(name).image)
        rec = PlanRecorder(PlanContext("cam0", i, 10**9 * (i + 1), img, Gripper(), sequence=i))
        levels.append([lv.level for lv in plan_grasp(img, trace=rec).levels])
        writer.write(rec.bundle)
    writer.close()
    assert levels == [[1, 2, 3, 4], [1]]
    cleared: dict[str, list[int]] = collections.defaultdict(list)
    for chunk in rerun_chunk.RrdReader(path).store().stream():
        batch = chunk.to_record_batch()
        if "Clear:is_recursive" in batch.schema.names:
            queries = batch.column(batch.schema.get_field_index("query")).to_pylist()
            cleared[str(chunk.entity_path)] += queries
    deeper = {
        f"/camera/cam0/{e}/level_{lv}"
        for e in ("windows", "candidates", "pairs")
        for lv in (2, 3, 4)
    }
    assert {e for e, q in cleared.items() if q == [1]} >= deeper
    assert not any(e.endswith("level_1") for e in cleared)


def _view_origins(path: Path) -> list[str]:
    """The origins of the camera views of an .rrd file's latest blueprint (the layout is sent
    again for each new camera; the viewer shows the last one)."""
    reader = rerun_chunk.RrdReader(path)
    latest: tuple[object, list[str]] = (None, [])
    for store in reader.blueprints():
        origins: list[str] = []
        logged = []
        for chunk in reader.stream(store=store):
            batch = chunk.to_record_batch()
            logged += (
                batch.column(batch.schema.get_field_index("log_time")).cast("int64").to_pylist()
            )
            if "ViewBlueprint:space_origin" in batch.schema.names:
                for value in batch.column("ViewBlueprint:space_origin").to_pylist():
                    origins += [str(v) for v in value if str(v).startswith("/camera/")]
        if latest[0] is None or max(logged) > latest[0]:  # type: ignore[operator]
            latest = (max(logged), origins)
    return sorted(latest[1])


def test_each_camera_has_its_own_entities_and_views(tmp_path: Path) -> None:
    # Two cameras whose frame ids coincide (each counts its own frames): each camera's image
    # and overlays go under its own entity, so neither draws over the other on the frame
    # timeline, and the layout shows both. It used to be one "camera/" for all.
    path = tmp_path / "two.rrd"
    writer = RerunWriter(path)
    for i, (camera, shape) in enumerate(
        [("top", "circle"), ("side", "l_shape"), ("top", "square")]
    ):
        img = np.ascontiguousarray(demo_scene(shape).image)
        rec = PlanRecorder(PlanContext(camera, 7, 10**9 * (i + 1), img, Gripper(), sequence=i))
        plan_grasp(img, trace=rec)
        writer.write(rec.bundle)
    writer.close()
    rows = rrd_rows(path)
    assert (rows["/camera/top/image"], rows["/camera/side/image"]) == (2, 1)
    assert (rows["/camera/top/grasp"], rows["/camera/side/grasp"]) == (2, 1)
    assert "/camera/image" not in rows
    # The side camera's plan of a deeper level does not clear the top camera's levels.
    assert rows["/camera/top/windows/level_1"] == 2
    assert _view_origins(path) == ["/camera/side"] * 3 + ["/camera/top"] * 3


def test_the_layout_stops_growing_after_max_layout_cameras(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # The layout is sent whole for each new camera: a client naming every query's image
    # afresh made each plan send a larger one, without bound. The first MAX_LAYOUT_CAMERAS
    # cameras have views; later ones are recorded all the same, and a warning says so once.
    path = tmp_path / "many.rrd"
    writer = RerunWriter(path)
    bundle = _bundle("square", 0)
    cameras = [f"c{i:02d}" for i in range(MAX_LAYOUT_CAMERAS + 3)]
    with caplog.at_level("WARNING", logger="service.sinks.rerun"):
        for i, camera in enumerate(cameras):
            ctx = replace(bundle.context, camera=camera, frame_id=i, sequence=i)
            writer.write(replace(bundle, context=ctx))
    writer.close()
    rows = rrd_rows(path)
    assert all(rows[f"/camera/{c}/image"] == 1 for c in cameras)
    assert _view_origins(path) == sorted(
        f"/camera/{c}" for c in cameras[:MAX_LAYOUT_CAMERAS] for _ in range(3)
    )
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1
    assert repr(cameras[MAX_LAYOUT_CAMERAS]) in warnings[0]


def test_the_stamp_timeline_is_exact_to_the_nanosecond(tmp_path: Path) -> None:
    # It was float seconds: today's stamps rounded by ~0.2 us, and a stamp near 2**63 (the
    # protocol allows any int64) raised OverflowError: that plan was missing from the .rrd.
    path = tmp_path / "stamps.rrd"
    writer = RerunWriter(path)
    bundle = _bundle("square", 0)
    stamps = [1_700_000_000_123_456_789, 2**63 - 1]
    for i, stamp in enumerate(stamps):
        writer.write(replace(bundle, context=replace(bundle.context, stamp_ns=stamp, sequence=i)))
    writer.close()
    got = []
    for chunk in rerun_chunk.RrdReader(path).store().stream():
        if str(chunk.entity_path) == "/camera/cam0/image":
            batch = chunk.to_record_batch()
            got += batch.column(batch.schema.get_field_index("stamp")).cast("int64").to_pylist()
    assert sorted(got) == stamps


@pytest.mark.parametrize("to_file", [True, False])
def test_a_live_viewer_gets_every_plan_beside_the_file(tmp_path: Path, to_file: bool) -> None:
    """With both ``rrd`` and ``rerun_connect``, saving to the file replaced the stream to the
    viewer: the viewer got nothing. The viewer here is rerun's own server, saving what it
    receives (``rerun --save``)."""
    from tests.conftest import free_port

    port = free_port()
    got = tmp_path / "viewer.rrd"
    rerun_cli = Path(sys.executable).with_name("rerun")
    server = subprocess.Popen(
        [str(rerun_cli), "--save", str(got), "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # until it listens
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                time.sleep(0.1)
        path = tmp_path / "plans.rrd" if to_file else None
        writer = RerunWriter(path, connect_url=f"rerun+http://127.0.0.1:{port}/proxy")
        for i, shape in enumerate(("u_shape", "circle", "square")):
            writer.write(_bundle(shape, i))
        writer.close()
        time.sleep(2.0)  # the server writes what it has received
    finally:
        server.terminate()
        server.wait(timeout=30)
    assert rrd_rows(got)["/camera/cam0/image"] == 3
    if path is not None:
        assert rrd_rows(path)["/camera/cam0/image"] == 3
