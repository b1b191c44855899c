"""The client's exceptions: one root, :class:`QuadgraspError`."""

from __future__ import annotations


class QuadgraspError(Exception):
    """Root of every error raised by :mod:`quadgrasp_client`."""


class ProtocolError(QuadgraspError, ValueError):
    """A name, request, attachment or reply does not follow the wire contract.

    ``code`` is the wire error code the service answers such input with (``bad_request`` or
    ``bad_image``; ``too_large`` for JSON over its size limit).
    """

    def __init__(self, message: str, *, code: str = "bad_request") -> None:
        self.code = code
        super().__init__(message)


class GraspTimeout(QuadgraspError, TimeoutError):
    """No reply arrived within the timeout; or, with ``reason``, why none will come (the
    instance asked went away before answering, or Zenoh ended the query: no instance took
    it)."""

    def __init__(self, what: str, timeout_s: float, *, reason: str | None = None) -> None:
        self.what = what
        self.timeout_s = timeout_s
        self.reason = reason
        super().__init__(f"{what}: {reason or f'no reply within {timeout_s:g} s'}")


class ServiceUnavailable(QuadgraspError):
    """No grasp service is alive for the cell (no liveliness token seen)."""

    def __init__(self, cell: str, timeout_s: float) -> None:
        self.cell = cell
        self.timeout_s = timeout_s
        super().__init__(f"no grasp service alive for cell {cell!r} within {timeout_s:g} s")


class ServiceError(QuadgraspError):
    """The service answered with an error reply ``{"code": ..., "message": ...}``.

    Raised as the subclass for its code (:class:`BadRequest`, :class:`UnknownCamera`, ...);
    unknown codes raise this class itself.
    """

    code = "error"

    def __init__(self, code: str, message: str) -> None:
        self.code = code
        self.message = message
        super().__init__(f"{code}: {message}")


class BadRequest(ServiceError):
    """``bad_request``: the query was malformed."""

    code = "bad_request"


class UnknownCamera(ServiceError):
    """``unknown_camera``: no frame of that camera is kept (none was received, or the
    service's frame store limits dropped them all)."""

    code = "unknown_camera"


class FrameNotFound(ServiceError):
    """``frame_not_found``: the requested frame id is no longer (or not yet) kept."""

    code = "frame_not_found"


class BadImage(ServiceError):
    """``bad_image``: the image could not be decoded or does not match its description."""

    code = "bad_image"


class PlannerFailed(ServiceError):
    """``planner_error``: the planner refused the input (e.g. a part clipped by the edge)."""

    code = "planner_error"


class Busy(ServiceError):
    """``busy``: the service's queue is full; retry later or on another replica."""

    code = "busy"


class TooLarge(ServiceError):
    """``too_large``: a payload exceeds the service's configured limits."""

    code = "too_large"


class PartNotFound(ServiceError):
    """``part_not_found``: no part matches ``request.part`` (index, point or region)."""

    code = "part_not_found"


class InternalError(ServiceError):
    """``internal``: the service failed unexpectedly (a bug; it is logged there)."""

    code = "internal"


ERROR_CLASSES: dict[str, type[ServiceError]] = {
    cls.code: cls
    for cls in (
        BadRequest,
        UnknownCamera,
        FrameNotFound,
        BadImage,
        PlannerFailed,
        Busy,
        TooLarge,
        PartNotFound,
        InternalError,
    )
}


def service_error(code: str, message: str) -> ServiceError:
    """The typed exception for an error reply."""
    return ERROR_CLASSES.get(code, ServiceError)(code, message)
