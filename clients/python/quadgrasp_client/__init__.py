"""quadgrasp_client: a lean client of the quadgrasp grasp-planning service (zenoh + numpy only).

>>> from quadgrasp_client import CameraPublisher, GraspClient
>>> with CameraPublisher("cam0") as cam, GraspClient() as client:  # doctest: +SKIP
...     info = cam.publish(frame)  # asynchronous: FrameNotFound (or UnknownCamera) until there
...     print(client.plan("cam0", frame_id=info.frame_id).grasp)

(The README's example waits for the frame and gives ids that do not repeat.)
"""

from quadgrasp_client.client import AsyncGraspClient, GraspClient
from quadgrasp_client.errors import (
    BadImage,
    BadRequest,
    Busy,
    FrameNotFound,
    GraspTimeout,
    InternalError,
    PartNotFound,
    PlannerFailed,
    ProtocolError,
    QuadgraspError,
    ServiceError,
    ServiceUnavailable,
    TooLarge,
    UnknownCamera,
)
from quadgrasp_client.protocol import FrameInfo, Keys, PartSelector, PlanRequest
from quadgrasp_client.publisher import CameraPublisher
from quadgrasp_client.results import Grasp, GraspInTable, PartResult, PlanReply
from quadgrasp_client.session import Credentials, SessionConfigError, TlsClientSettings

__all__ = [
    "AsyncGraspClient",
    "BadImage",
    "BadRequest",
    "Busy",
    "CameraPublisher",
    "Credentials",
    "FrameInfo",
    "FrameNotFound",
    "Grasp",
    "GraspClient",
    "GraspInTable",
    "GraspTimeout",
    "InternalError",
    "Keys",
    "PartNotFound",
    "PartResult",
    "PartSelector",
    "PlanReply",
    "PlanRequest",
    "PlannerFailed",
    "ProtocolError",
    "QuadgraspError",
    "ServiceError",
    "ServiceUnavailable",
    "SessionConfigError",
    "TlsClientSettings",
    "TooLarge",
    "UnknownCamera",
]
