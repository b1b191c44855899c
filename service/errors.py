"""The service's exceptions: one root, :class:`GraspServiceError`."""

from __future__ import annotations


class GraspServiceError(Exception):
    """Root of the errors raised by :mod:`service`."""


class ConfigError(GraspServiceError, ValueError):
    """The service configuration (TOML file or command line) is invalid."""

    def __init__(self, where: str, problem: str) -> None:
        self.where = where
        self.problem = problem
        super().__init__(f"invalid service config ({where}): {problem}")


class RecordingError(GraspServiceError):
    """A file that cannot be read as a recorded quadgrasp session (grasp-replay)."""

    def __init__(self, path: object, problem: str) -> None:
        self.path = path
        self.problem = problem
        super().__init__(f"{path}: {problem}")


class RequestError(GraspServiceError):
    """A request the service refuses: becomes an error reply ``{"code", "message"}``."""

    def __init__(self, code: str, message: str, *, recorded: bool = False) -> None:
        self.code = code
        self.message = message
        # True when the refused plan was already queued for recording (with its frame).
        self.recorded = recorded
        super().__init__(f"{code}: {message}")
