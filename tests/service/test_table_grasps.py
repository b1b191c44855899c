"""Grasps in table millimetres, grippers in mm and part selection, through a real service."""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from quadgrasp_client import BadRequest, GraspClient, PartNotFound, PartSelector, ProtocolError

from planner_core import Gripper, PlannerConfig
from service.calibration import TableMapping
from service.config import ServiceConfig
from service.errors import RequestError
from service.frames import FrameStore
from service.handler import plan_reply, prepare_plan
from service.replay import read_plans, verify
from service.sinks.base import PlanContext, PlanRecorder
from service.table import GripperSpec
from service.tabletop import (
    disc_shader,
    overhead_camera,
    rectangle_boundary_distance_mm,
    rectangle_shader,
    render,
    union,
)
from tests.conftest import ServiceProcess, start_service_in

# The table scene: a 100 x 40 mm bar turned 0.4 rad, and a disc of 25 mm radius.
BAR_CENTER_MM, BAR_SIZE_MM, BAR_ANGLE = (60.0, 55.0), (100.0, 40.0), 0.4
DISC_CENTER_MM, DISC_RADIUS_MM = (160.0, 105.0), 25.0
GRIPPER_MM = {"max_opening_mm": 80.0, "finger_width_mm": 10.0, "finger_thickness_mm": 6.0}


@pytest.fixture(scope="module")
def camera() -> TableMapping:
    """A tilted camera with a distorting lens, 500 mm over the table."""
    return overhead_camera(
        tilt_rad=(0.18, -0.12),
        yaw_rad=0.3,
        dist_coeffs=(-0.22, 0.06, 0.001, -0.001, 0.0),
        look_at_mm=(110.0, 80.0),
    )


@pytest.fixture(scope="module")
def image(camera: TableMapping) -> np.ndarray:
    """The scene through that camera, with blur and noise."""
    shader = union(
        rectangle_shader(BAR_CENTER_MM, BAR_SIZE_MM, BAR_ANGLE),
        disc_shader(DISC_CENTER_MM, DISC_RADIUS_MM),
    )
    return render(shader, camera, supersample=3, blur_sigma_px=0.8, noise_sigma=2.0, seed=5)


@pytest.fixture
def service(tmp_path: Path, camera: TableMapping) -> Iterator[ServiceProcess]:
    """A service whose camera ``cam0`` is calibrated (``cam1`` is not), recording to MCAP."""
    toml = tmp_path / "service.toml"
    toml.write_text(camera.to_toml("cam0"))
    svc = start_service_in(tmp_path, "--config", str(toml), "--mcap", str(tmp_path / "s.mcap"))
    yield svc
    assert svc.stop() == 0, svc.log()


def _bar_part(reply_parts: tuple, camera: TableMapping):  # type: ignore[no-untyped-def]
    """The part whose centroid maps onto the bar."""
    for p in reply_parts:
        c = camera.to_table([p.centroid])[0]
        if math.dist(c, BAR_CENTER_MM) < 10:
            return p
    raise AssertionError(f"no part on the bar: {[p.centroid for p in reply_parts]}")


def test_mm_grasp_matches_the_true_part(
    service: ServiceProcess, camera: TableMapping, image: np.ndarray
) -> None:
    with GraspClient(connect=[service.endpoint]) as client:
        reply = client.plan("cam0", image=image, gripper=GRIPPER_MM)
    assert reply.calibrated
    assert reply.frame == "table"
    assert reply.gripper_units == "mm"
    assert len(reply.parts) == 2
    bar = _bar_part(reply.parts, camera)
    g = bar.grasp_in_table
    assert g is not None
    assert bar.grasp is not None
    # The contacts lie on the bar's true outline, within 1 mm.
    dist = rectangle_boundary_distance_mm(
        np.array([g.p1_mm, g.p2_mm]), BAR_CENTER_MM, BAR_SIZE_MM, BAR_ANGLE
    )
    assert dist.max() < 1.0, dist
    # 100 mm is longer than the 80 mm opening: gripped across, 40 mm, square to the bar.
    assert abs(g.width_mm - BAR_SIZE_MM[1]) < 1.0
    across = (BAR_ANGLE + math.pi / 2) % math.pi
    off = abs((g.angle_rad - across + math.pi / 2) % math.pi - math.pi / 2)
    assert off < math.radians(3), math.degrees(off)
    # The axis passes within 1 mm of the bar's long centre line... it may sit anywhere along
    # the bar, but the centre is mid-way across it.
    c, s = math.cos(BAR_ANGLE), math.sin(BAR_ANGLE)
    d = np.subtract(g.center_mm, BAR_CENTER_MM)
    assert abs(-d[0] * s + d[1] * c) < 1.0
    # The disc: both contacts on its rim, the axis through its centre (the paper's radial
    # grasp), the width its diameter; all within 1 mm.
    disc = next(p for p in reply.parts if p.index != bar.index)
    gd = disc.grasp_in_table
    assert gd is not None
    rim = np.hypot(*(np.array([gd.p1_mm, gd.p2_mm]) - DISC_CENTER_MM).T) - DISC_RADIUS_MM
    assert np.abs(rim).max() < 1.0, rim
    assert abs(gd.width_mm - 2 * DISC_RADIUS_MM) < 1.0
    assert math.dist(gd.center_mm, DISC_CENTER_MM) < 1.0
    # The same grasp, mapped again here from its pixels.
    again = camera.grasp_in_table({"p1": list(bar.grasp.p1), "p2": list(bar.grasp.p2)})
    np.testing.assert_allclose(again["p1_mm"], g.p1_mm, atol=1e-9)
    # The gripper in px is the mm gripper at the part's own scale, which differs between the
    # two parts under this tilted camera.
    for p in reply.parts:
        assert p.px_per_mm == pytest.approx(camera.px_per_mm_at(p.centroid), rel=1e-9)
        assert p.gripper_px is not None
        assert p.gripper_px["max_opening_px"] == pytest.approx(80.0 * p.px_per_mm)
        assert p.gripper_px["finger_width_px"] == pytest.approx(10.0 * p.px_per_mm)
    scales = [p.px_per_mm for p in reply.parts]
    assert abs(scales[0] - scales[1]) / min(scales) > 0.01  # type: ignore[operator, type-var]
    assert bar.grasp.width_px <= bar.gripper_px["max_opening_px"]  # type: ignore[index]


def test_uncalibrated_camera_answers_pixels_only(
    service: ServiceProcess, image: np.ndarray
) -> None:
    with GraspClient(connect=[service.endpoint]) as client:
        reply = client.plan("cam1", image=image)
        assert not reply.calibrated
        assert reply.frame is None
        assert reply.grasp_in_table is None
        assert reply.grasp is not None
        assert all(p.grasp_in_table is None and p.px_per_mm is None for p in reply.parts)
        with pytest.raises(BadRequest, match="not calibrated"):
            client.plan("cam1", image=image, gripper={"max_opening_mm": 80.0})
        with pytest.raises(BadRequest, match="calibrated camera"):
            client.plan("cam1", image=image, part=PartSelector("near_mm", (0.0, 0.0)))
        # Refused by the client's own request check (the service's decoder is the same).
        with pytest.raises(ProtocolError, match="both in mm and in px"):
            client.plan(
                "cam0", image=image, gripper={"max_opening_mm": 80.0, "max_opening_px": 100.0}
            )


def test_part_selection_by_index_point_and_region(
    service: ServiceProcess, camera: TableMapping, image: np.ndarray
) -> None:
    with GraspClient(connect=[service.endpoint]) as client:
        every = client.plan("cam0", image=image, gripper=GRIPPER_MM)
        bar = _bar_part(every.parts, camera)
        disc = next(p for p in every.parts if p.index != bar.index)

        def only(part: int | PartSelector) -> int:
            reply = client.plan("cam0", image=image, gripper=GRIPPER_MM, part=part)
            assert len(reply.parts) == 1
            assert reply.grasp is not None
            assert reply.grasp.part_index == reply.parts[0].index
            assert reply.grasp_in_table == reply.parts[0].grasp_in_table
            return reply.parts[0].index

        assert only(disc.index) == disc.index
        assert only(PartSelector("index", (bar.index,))) == bar.index
        # A point on the disc's rim is nearer the disc than the bar.
        rim_px = camera.to_image([(DISC_CENTER_MM[0] - 20.0, DISC_CENTER_MM[1])])[0]
        assert only(PartSelector("near_px", (float(rim_px[0]), float(rim_px[1])))) == disc.index
        assert only(PartSelector("near_mm", (BAR_CENTER_MM[0] - 45.0, BAR_CENTER_MM[1]))) == (
            bar.index
        )
        x, y, w, h = bar.bbox
        assert only(PartSelector("roi_px", (x, y, w, h))) == bar.index
        assert only(PartSelector("roi_mm", (130.0, 75.0, 190.0, 135.0))) == disc.index
        both = client.plan(
            "cam0", image=image, gripper=GRIPPER_MM, part=PartSelector("roi_px", (0, 0, 640, 480))
        )
        assert {p.index for p in both.parts} == {bar.index, disc.index}
        for missing in (
            7,
            PartSelector("roi_px", (0, 0, 5, 5)),
            PartSelector("roi_mm", (-500.0, -500.0, -400.0, -400.0)),
        ):
            with pytest.raises(PartNotFound, match="no part matches"):
                client.plan("cam0", image=image, gripper=GRIPPER_MM, part=missing)


def test_calibrated_session_replays_bit_for_bit(
    service: ServiceProcess, image: np.ndarray, tmp_path: Path
) -> None:
    """The recording holds the mapping and the mm gripper: grasp-replay --verify reproduces the
    mm grasps and the part selection."""
    with GraspClient(connect=[service.endpoint]) as client:
        client.plan("cam0", image=image, gripper=GRIPPER_MM, top_k=3)
        client.plan(
            "cam0", image=image, gripper=GRIPPER_MM, part=PartSelector("near_mm", DISC_CENTER_MM)
        )
        with pytest.raises(PartNotFound):
            client.plan("cam0", image=image, part=PartSelector("roi_px", (0, 0, 4, 4)))
    assert service.stop() == 0, service.log()
    plans = list(read_plans(tmp_path / "s.mcap"))
    assert len(plans) == 3
    assert plans[0].request["calibration"] is not None
    assert plans[0].request["gripper_mm"] == GRIPPER_MM
    assert plans[1].request["part"] == {"near_mm": list(DISC_CENTER_MM)}
    assert plans[1].reply is not None
    assert plans[1].reply["grasp_in_table"] is not None
    assert verify(tmp_path / "s.mcap") == 0


def test_recording_draws_each_parts_own_fingers(camera: TableMapping, image: np.ndarray) -> None:
    """With a gripper in mm, each part's recorded gripper is the one it was planned with."""
    recorder = PlanRecorder(
        PlanContext(camera="cam0", frame_id=0, stamp_ns=0, image=image, gripper=Gripper())
    )
    reply = plan_reply(
        image,
        gripper=GripperSpec.from_request(GRIPPER_MM),
        config=PlannerConfig(),
        mapping=camera,
        part=None,
        trace=recorder,
    )
    bundle = recorder.bundle
    for part in reply["parts"]:
        assert bundle.gripper_of(part["index"]).to_dict() == part["gripper_px"]
    assert len({bundle.gripper_of(p["index"]) for p in reply["parts"]}) == 2


def test_a_mapping_whose_horizon_crosses_the_image_is_a_typed_error() -> None:
    """Parts beyond the horizon cannot be mapped: bad_image naming it, never NaN in a reply."""
    # w = -0.01 y + 1: the horizon is the row y = 100; the part below it is beyond.
    beyond = TableMapping(np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, -0.01, 1.0]]))
    img = np.full((240, 320), 40, np.uint8)
    img[140:200, 100:220] = 200
    spec = GripperSpec.from_request({})
    with pytest.raises(RequestError, match="horizon") as excinfo:
        plan_reply(img, gripper=spec, config=PlannerConfig(), mapping=beyond, part=None)
    assert excinfo.value.code == "bad_image"
    with pytest.raises(RequestError, match="horizon") as excinfo:
        plan_reply(
            np.full((240, 320), 40, np.uint8),
            gripper=spec,
            config=PlannerConfig(),
            mapping=beyond,
            part=PartSelector("near_mm", (0.0, 500.0)),
        )
    assert excinfo.value.code == "bad_request"


@pytest.mark.parametrize(
    "payload",
    [
        {"v": 1, "camera": "cam0", "part": {"near_px": [10**400, 1]}},
        {"v": 1, "camera": "cam0", "gripper": {"max_opening_mm": 10**400}},
        {"v": 1, "camera": "cam0", "gripper": {"max_opening_px": 10**400}},
        {"v": 1, "camera": "cam0", "config": {"accept_cost": 10**400}},
        {"v": 1, "camera": "cam0", "gripper": {"finger_width_mm": True}},
    ],
)
def test_huge_or_odd_numbers_are_bad_requests(payload: dict[str, object], tmp_path: Path) -> None:
    """A 400-digit JSON integer is valid JSON but no size: a bad_request, never internal."""
    cfg = ServiceConfig(cameras={"cam0": overhead_camera()})
    with pytest.raises(RequestError) as excinfo:
        prepare_plan(json.dumps(payload).encode(), None, store=FrameStore(2), config=cfg)
    assert excinfo.value.code == "bad_request"
