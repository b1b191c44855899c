"""quadgrasp_client: a lean client of the quadgrasp grasp-planning service (zenoh + numpy only).

>>> from quadgrasp_client import CameraPublisher, GraspClient
>>> with CameraPublisher("cam0") as cam, GraspClient() as client:  # doctest: +SKIP
...     cam.publish(frame)
...     print(client.plan("cam0").grasp)
"""

from quadgrasp_client.client import AsyncGraspClient, GraspClient
from quadgrasp_client.errors import (
    BadImage,
    BadRequest,
    Busy,
    FrameNotFound,
    GraspTimeout,
    InternalError,
    PlannerFailed,
    ProtocolError,
    QuadgraspError,
    ServiceError,
    ServiceUnavailable,
    TooLarge,
    UnknownCamera,
)
from quadgrasp_client.protocol import FrameInfo, Keys, PlanRequest
from quadgrasp_client.publisher import CameraPublisher
from quadgrasp_client.results import Grasp, PartResult, PlanReply

__all__ = [
    "AsyncGraspClient",
    "BadImage",
    "BadRequest",
    "Busy",
    "CameraPublisher",
    "FrameInfo",
    "FrameNotFound",
    "Grasp",
    "GraspClient",
    "GraspTimeout",
    "InternalError",
    "Keys",
    "PartResult",
    "PlanReply",
    "PlanRequest",
    "PlannerFailed",
    "ProtocolError",
    "QuadgraspError",
    "ServiceError",
    "ServiceUnavailable",
    "TooLarge",
    "UnknownCamera",
]
