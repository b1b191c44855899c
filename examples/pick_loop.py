"""A cell controller's pick loop: frame in, ranked grasps out, the first reachable one picked.

Each cycle publishes a camera frame, asks the grasp service for the top 3 grasps of the best
part in table millimetres, maps them to the robot's base frame through ``robot_from_table``
and "moves" to the first one the robot can reach, falling back to the next. Reachability is
simulated here (a reach annulus around the robot base, and ``--unreachable-first N`` to make
the first N candidates fail as if the motion planner had refused them); a real cell calls its
robot's IK instead.

Each frame is asked for by its id, counted up from the clock in ms (``time.time_ns() //
10**6``) rather than from 0: the service keeps a camera's last frames by id, so a loop started
again from 0 could be answered on its previous run's frame with that id (a part already
picked) before the new frame arrived.

Needs a service whose camera is calibrated (``[cameras.NAME]`` in its config; see
``grasp-calibrate``). Prints one JSON line per cycle::

    python examples/pick_loop.py --connect tcp/127.0.0.1:7447 --camera cam0 frame.png \\
        --robot-from-table 400,-150,20,90 --unreachable-first 1
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from quadgrasp_client import (
    CameraPublisher,
    FrameNotFound,
    GraspClient,
    GraspInTable,
    PlanReply,
    QuadgraspError,
    UnknownCamera,
)

FloatArray = NDArray[np.float64]


def robot_from_table_pose(x_mm: float, y_mm: float, z_mm: float, yaw_deg: float) -> FloatArray:
    """The 4x4 transform of a table lying flat in the robot's base frame: its origin at
    (x, y, z) mm, turned by ``yaw_deg`` about the robot's Z."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return np.array(
        [[c, -s, 0.0, x_mm], [s, c, 0.0, y_mm], [0.0, 0.0, 1.0, z_mm], [0.0, 0.0, 0.0, 1.0]]
    )


@dataclass(frozen=True)
class RobotGrasp:
    """A grasp in the robot's base frame: the gripper centre (mm), the jaw axis's yaw about
    the robot's Z (rad, in [0, pi): a parallel gripper is symmetric) and the opening (mm)."""

    center_mm: tuple[float, float, float]
    yaw_rad: float
    width_mm: float


def to_robot(grasp: GraspInTable, robot_from_table: FloatArray) -> RobotGrasp:
    """Map a table-frame grasp into the robot's base frame."""
    center = robot_from_table @ np.array([*grasp.center_mm, 0.0, 1.0])
    axis = robot_from_table[:3, :3] @ np.array(
        [math.cos(grasp.angle_rad), math.sin(grasp.angle_rad), 0.0]
    )
    return RobotGrasp(
        center_mm=(float(center[0]), float(center[1]), float(center[2])),
        yaw_rad=math.atan2(axis[1], axis[0]) % math.pi,
        width_mm=grasp.width_mm,
    )


@dataclass
class SimulatedRobot:
    """Reachable: the grasp centre lies in the reach annulus around the base, and the first
    ``unreachable_first`` attempts of each cycle fail anyway (as a motion planner might)."""

    reach_mm: tuple[float, float] = (150.0, 900.0)
    unreachable_first: int = 0

    def reachable(self, grasp: RobotGrasp, attempt: int) -> tuple[bool, str]:
        """(reachable, why not)."""
        if attempt < self.unreachable_first:
            return False, "simulated motion-planning failure"
        r = math.hypot(grasp.center_mm[0], grasp.center_mm[1])
        if not self.reach_mm[0] <= r <= self.reach_mm[1]:
            return False, f"out of reach ({r:.0f} mm from the base)"
        return True, ""


def _plan_published(
    client: GraspClient, camera: str, frame_id: int, *, top_k: int, gripper: dict[str, float]
) -> PlanReply:
    """Ask for the grasps of a frame just published (it may take a moment to arrive)."""
    deadline = time.monotonic() + 5.0
    while True:
        try:
            return client.plan(camera, frame_id=frame_id, top_k=top_k, gripper=gripper)
        except (FrameNotFound, UnknownCamera):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.01)


def pick_cycle(
    client: GraspClient,
    publisher: CameraPublisher,
    image: Path,
    *,
    frame_id: int | None = None,
    robot: SimulatedRobot,
    robot_from_table: FloatArray,
    gripper: dict[str, float],
    top_k: int = 3,
) -> dict[str, object]:
    """One cycle: publish, plan, map, try the grasps in order. A JSON-able report.

    ``frame_id`` None: the publisher's next id (it must not repeat one the service keeps).
    """
    info = publisher.publish_file(image, frame_id=frame_id)
    reply = _plan_published(client, publisher.camera, info.frame_id, top_k=top_k, gripper=gripper)
    # (An uncalibrated camera never gets here: a gripper in mm is refused with BadRequest.)
    report: dict[str, object] = {"frame_id": info.frame_id, "status": reply.status, "tried": []}
    part = reply.parts[0] if reply.parts else None
    tried: list[dict[str, object]] = []
    report["tried"] = tried
    if part is None or not part.grasps_in_table:
        return report
    report["part"] = part.index
    for attempt, grasp in enumerate(part.grasps_in_table):
        target = to_robot(grasp, robot_from_table)
        ok, why = robot.reachable(target, attempt)
        tried.append(
            {
                "rank": attempt,
                "center_mm": list(target.center_mm),
                "yaw_rad": target.yaw_rad,
                "width_mm": target.width_mm,
                "reachable": ok,
                "why": why,
            }
        )
        if ok:
            report["picked"] = attempt
            break
    return report


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("image", type=Path, help="PNG/JPEG frame to publish each cycle")
    p.add_argument("--connect", action="append", default=None, help="Zenoh endpoint(s)")
    p.add_argument("--cell", default="cell0")
    p.add_argument("--camera", default="cam0")
    p.add_argument("--cycles", type=int, default=1)
    p.add_argument("--top-k", type=int, default=3)
    p.add_argument(
        "--robot-from-table",
        default="400,-150,0,90",
        metavar="X,Y,Z,YAW_DEG",
        help="the table frame in the robot's base frame: origin (mm) and yaw (deg)",
    )
    p.add_argument("--max-opening-mm", type=float, default=80.0)
    p.add_argument("--finger-width-mm", type=float, default=10.0)
    p.add_argument("--finger-thickness-mm", type=float, default=6.0)
    p.add_argument("--reach-mm", default="150,900", metavar="MIN,MAX")
    p.add_argument("--unreachable-first", type=int, default=0, metavar="N")
    p.add_argument("--timeout", type=float, default=5.0, help="per query, s")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the loop; 0 when every cycle picked a grasp."""
    args = build_parser().parse_args(argv)
    x, y, z, yaw = (float(v) for v in args.robot_from_table.split(","))
    lo, hi = (float(v) for v in args.reach_mm.split(","))
    robot = SimulatedRobot((lo, hi), args.unreachable_first)
    gripper = {
        "max_opening_mm": args.max_opening_mm,
        "finger_width_mm": args.finger_width_mm,
        "finger_thickness_mm": args.finger_thickness_mm,
    }
    connect = args.connect or ["tcp/127.0.0.1:7447"]
    picked_all = True
    try:
        with (
            GraspClient(args.cell, connect=connect, timeout_s=args.timeout) as client,
            CameraPublisher(
                args.camera, cell=args.cell, connect=connect, first_frame_id=time.time_ns() // 10**6
            ) as publisher,
        ):
            client.wait_for_service()
            for _ in range(args.cycles):
                report = pick_cycle(
                    client,
                    publisher,
                    args.image,
                    robot=robot,
                    robot_from_table=robot_from_table_pose(x, y, z, yaw),
                    gripper=gripper,
                    top_k=args.top_k,
                )
                print(json.dumps(report), flush=True)
                picked_all = picked_all and "picked" in report
    except QuadgraspError as exc:
        print(f"pick_loop: {exc}", file=sys.stderr)
        return 1
    return 0 if picked_all else 2


if __name__ == "__main__":
    sys.exit(main())
