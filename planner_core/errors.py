"""The planner's exceptions: one root, :class:`PlannerError`, and a subclass per problem."""

from __future__ import annotations


class PlannerError(Exception):
    """Root of every error raised by :mod:`planner_core`.

    Catch this to handle any planner failure; the subclasses say what went wrong and carry the
    offending values as attributes so callers (e.g. the service) can build error replies.
    """


class InvalidImageError(PlannerError, ValueError):
    """The image is not something the planner can read (dtype, shape, size)."""

    def __init__(self, problem: str) -> None:
        self.problem = problem
        super().__init__(f"invalid image: {problem}")


class InvalidConfigError(PlannerError, ValueError):
    """A :class:`~planner_core.PlannerConfig` or :class:`~planner_core.Gripper` field is invalid
    (``owner`` is the class), or :func:`~planner_core.plan_grasp` was given a ``gripper`` or
    ``config`` of the wrong type (``owner`` is ``"plan_grasp"``)."""

    def __init__(self, owner: str, field: str, value: object, requirement: str) -> None:
        self.owner = owner
        self.field = field
        self.value = value
        self.requirement = requirement
        super().__init__(f"invalid {owner}.{field}={value!r}: {requirement}")


class PartClippedError(PlannerError):
    """A part touches the image edge, so its boundary is not fully visible (paper assumption 5)."""

    def __init__(self, bbox: tuple[int, int, int, int], image_hw: tuple[int, int]) -> None:
        self.bbox = bbox
        self.image_hw = image_hw
        super().__init__(
            f"{self.problem} (move the part into view, or set "
            f"PlannerConfig(on_clipped_part='skip'))"
        )

    @property
    def problem(self) -> str:
        """What is wrong, without the remedy (a caller may name its own)."""
        x, y, w, h = self.bbox
        return (
            f"part clipped by the image edge: bbox x={x} y={y} w={w} h={h} touches the border "
            f"of a {self.image_hw[1]}x{self.image_hw[0]} image"
        )
