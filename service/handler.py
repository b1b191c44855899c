"""One plan request, start to finish: decode, call the planner, encode the reply.

No Zenoh here: bytes in, reply bytes out, or a :class:`~service.errors.RequestError` that the
server turns into an error reply. This is the only place planner errors become wire errors.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from quadgrasp_client.errors import ProtocolError
from quadgrasp_client.protocol import PROTOCOL_VERSION, PartSelector, PlanRequest

from planner_core import PlannerConfig, PlannerError, plan_grasp
from service.calibration import TableMapping, UnmappablePointError
from service.config import ServiceConfig
from service.decode import decode_frame
from service.errors import RequestError
from service.frames import FrameStore, StoredFrame
from service.overrides import from_overrides
from service.parts import select_part
from service.sinks.base import BundleSink, PlanBundle, PlanContext, PlanRecorder
from service.table import GripperSpec, describe_in_table


def _planner_settings(
    req: PlanRequest, mapping: TableMapping | None
) -> tuple[GripperSpec, PlannerConfig]:
    """The request's gripper and config overrides, validated by the planner's own types."""
    gripper = GripperSpec.from_request(req.gripper)
    gripper.check(mapping)  # a gripper in mm on an uncalibrated camera: refused before planning
    overrides = dict(req.config)
    if req.top_k is not None:
        if "top_k" in overrides:
            raise RequestError("bad_request", "give top_k once: request.top_k or config.top_k")
        overrides["top_k"] = req.top_k
    try:
        return gripper, planner_config(overrides)
    except (PlannerError, TypeError) as exc:
        raise RequestError("bad_request", str(exc)) from exc


def planner_config(overrides: dict[str, Any]) -> PlannerConfig:
    """The request's PlannerConfig (see :mod:`service.overrides`)."""
    return from_overrides(PlannerConfig, overrides)


@dataclass(frozen=True)
class PlanJob:
    """A validated request and its frame, ready to plan. Picklable: it may be planned in a
    planner process."""

    request: PlanRequest
    gripper: GripperSpec
    config: PlannerConfig
    frame: StoredFrame
    parse_ms: float
    mapping: TableMapping | None = None


def plan_reply(
    image: NDArray[np.uint8],
    *,
    gripper: GripperSpec,
    config: PlannerConfig,
    mapping: TableMapping | None,
    part: PartSelector | None,
    trace: PlanRecorder | None = None,
) -> dict[str, Any]:
    """Plan and build the planner part of a reply: the result dict, in the table frame, the
    requested part kept. Shared by the service and the replay's verification.

    Raises PlannerError, or RequestError: ``part_not_found``; ``bad_request`` (millimetres
    asked of an uncalibrated camera, a table point the camera cannot see); ``bad_image`` (a
    part beyond the horizon of the camera's table mapping: the calibration does not fit).
    """
    try:
        result = plan_grasp(image, gripper=gripper.for_planner(mapping), config=config, trace=trace)
        if trace is not None and gripper.mm:
            # The recording draws each part's fingers as they were planned.
            trace.bundle.part_grippers = {
                p.index: gripper.at(mapping, p.centroid) for p in result.parts
            }
        if part is not None:
            result = select_part(result, part, mapping=mapping)
        reply = result.to_dict()
        describe_in_table(reply, mapping=mapping, gripper=gripper)
    except UnmappablePointError as exc:
        raise RequestError("bad_image", f"camera's table mapping: {exc}") from exc
    return reply


@dataclass
class PlanOutcome:
    """What planning a job gave: the reply, or an error (code, message); and the recording
    bundle when asked for."""

    reply: dict[str, Any] | None
    error: tuple[str, str] | None = None
    bundle: PlanBundle | None = None


def prepare_plan(
    payload: bytes | None, attachment: bytes | None, *, store: FrameStore, config: ServiceConfig
) -> PlanJob:
    """Parse and check a plan query and find its frame (cheap: no pixel is touched).

    Raises RequestError: ``bad_request`` (also a gripper in mm for an uncalibrated camera),
    ``too_large``, ``bad_image``, ``unknown_camera`` or ``frame_not_found``.
    """
    t0 = time.perf_counter()
    try:
        req = PlanRequest.from_json(payload)
    except ProtocolError as exc:
        raise RequestError(exc.code, str(exc)) from exc
    mapping = config.cameras.get(req.camera)
    gripper, planner_config = _planner_settings(req, mapping)
    if req.image is not None:
        if not attachment:
            raise RequestError(
                "bad_request",
                "request.image is set but the query carries no attachment with the image bytes",
            )
        frame = StoredFrame(attachment, req.image)
    else:
        frame = store.get(req.camera, req.frame_id)
    return PlanJob(req, gripper, planner_config, frame, (time.perf_counter() - t0) * 1e3, mapping)


def execute_plan(
    job: PlanJob, *, config: ServiceConfig, record: bool = False, sequence: int = 0
) -> PlanOutcome:
    """Decode the frame, plan, build the reply dict (and the recording bundle if ``record``).

    Never raises for a bad frame or a refusal: those come back as ``error`` (``bad_image``,
    ``too_large``, ``planner_error``, ``part_not_found``, ``bad_request`` for millimetres the
    camera's mapping cannot give), with the bundle of what was planned.
    """
    t0 = time.perf_counter()
    req, frame = job.request, job.frame
    try:
        image = decode_frame(
            frame.data,
            frame.info,
            max_bytes=config.max_frame_bytes,
            max_pixels=config.max_frame_pixels,
        )
    except RequestError as exc:
        bundle = None
        if record:  # recorded with the camera and frame it came from (not its pixels)
            bundle = PlanBundle(
                PlanContext.without_frame(
                    stamp_ns=frame.info.stamp_ns,
                    service_id=config.service_id,
                    request_id=req.request_id,
                    sequence=sequence,
                    camera=req.camera,
                    frame_id=frame.info.frame_id,
                ),
                error=(exc.code, exc.message),
            )
        return PlanOutcome(None, (exc.code, exc.message), bundle)
    recorder = None
    if record:
        recorder = PlanRecorder(
            PlanContext(
                camera=req.camera,
                frame_id=frame.info.frame_id,
                stamp_ns=frame.info.stamp_ns,
                image=image,
                gripper=job.gripper.px,
                request_id=req.request_id,
                service_id=config.service_id,
                sequence=sequence,
                config=job.config,
                part=None if req.part is None else req.part.to_obj(),
                gripper_mm=dict(job.gripper.mm),
                calibration=None if job.mapping is None else job.mapping.to_dict(),
                compressed=(frame.info.encoding, frame.data)
                if frame.info.encoding in ("png", "jpeg")
                else None,
                query_image=req.image is not None,
            )
        )
    t1 = time.perf_counter()
    try:
        reply = plan_reply(
            image,
            gripper=job.gripper,
            config=job.config,
            mapping=job.mapping,
            part=req.part,
            trace=recorder,
        )
    except (PlannerError, RequestError) as exc:
        error = (
            (exc.code, exc.message)
            if isinstance(exc, RequestError)
            else ("planner_error", str(exc))
        )
        bundle = None
        if recorder is not None:
            recorder.bundle.error = error
            bundle = recorder.bundle
        return PlanOutcome(None, error, bundle)
    t2 = time.perf_counter()
    reply.update(
        v=PROTOCOL_VERSION,
        request_id=req.request_id,
        camera=req.camera,
        frame_id=frame.info.frame_id,
        stamp_ns=frame.info.stamp_ns,
        service_id=config.service_id,
    )
    timing = reply["timing_ms"]
    timing["decode"] = job.parse_ms + (t1 - t0) * 1e3
    timing["plan"] = (t2 - t1) * 1e3
    # Building the reply; the JSON serialisation that follows cannot time itself.
    timing["encode"] = (time.perf_counter() - t2) * 1e3
    if recorder is not None:
        recorder.bundle.reply = reply
    return PlanOutcome(reply, None, None if recorder is None else recorder.bundle)


def finish_plan(outcome: PlanOutcome, *, sinks: BundleSink | None) -> tuple[bytes, dict[str, Any]]:
    """Queue the outcome's bundle for recording; the reply bytes and dict, or RequestError."""
    recorded = False
    if sinks is not None and outcome.bundle is not None:
        sinks.submit(outcome.bundle)
        recorded = True
    if outcome.error is not None:
        raise RequestError(*outcome.error, recorded=recorded)
    assert outcome.reply is not None
    # NaN or infinity would not be JSON: refuse to send it (a bug if it ever happens).
    return json.dumps(outcome.reply, allow_nan=False).encode(), outcome.reply


def handle_plan(
    payload: bytes | None,
    attachment: bytes | None,
    *,
    store: FrameStore,
    config: ServiceConfig,
    sinks: BundleSink | None = None,
    sequence: int = 0,
) -> tuple[bytes, dict[str, Any]]:
    """Answer one plan query in this process: prepare, execute and finish.

    With ``sinks``, the plan is traced and its bundle (frame, every level and candidate, the
    reply) is queued for recording; query number ``sequence`` is its place on the ``query``
    timeline. Recording never blocks: a full queue drops the bundle (counted by the hub).

    Returns
    -------
    (bytes, dict)
        The reply's UTF-8 JSON and the same as a dict.

    Raises
    ------
    RequestError
        With the wire code: ``bad_request``, ``unknown_camera``, ``frame_not_found``,
        ``bad_image``, ``too_large``, ``planner_error`` or ``part_not_found``.
    """
    job = prepare_plan(payload, attachment, store=store, config=config)
    outcome = execute_plan(job, config=config, record=sinks is not None, sequence=sequence)
    return finish_plan(outcome, sinks=sinks)
