"""planner_core: vision-based planar grasp planning (quadtree expansion + image cost function).

Pure: numpy in, frozen dataclasses out; no I/O, no middleware.

>>> from planner_core import Gripper, PlannerConfig, plan_grasp
>>> result = plan_grasp(image, gripper=Gripper(), config=PlannerConfig())  # doctest: +SKIP
"""

from planner_core.config import Gripper, PlannerConfig
from planner_core.encoding import code_to_theta, encode_boundary
from planner_core.errors import (
    InvalidConfigError,
    InvalidImageError,
    PartClippedError,
    PlannerError,
)
from planner_core.planner import plan_grasp
from planner_core.result import Grasp, GraspFeatures, LevelStats, Part, PlanResult, Timing
from planner_core.trace import (
    Candidate,
    CandidateBatch,
    ChoiceEvent,
    KeptWindows,
    LevelEvent,
    PartEvent,
    Reason,
    ScoredCandidates,
    TraceObserver,
    TraceRecorder,
)

__all__ = [
    "Candidate",
    "CandidateBatch",
    "ChoiceEvent",
    "Grasp",
    "GraspFeatures",
    "Gripper",
    "InvalidConfigError",
    "InvalidImageError",
    "KeptWindows",
    "LevelEvent",
    "LevelStats",
    "Part",
    "PartClippedError",
    "PartEvent",
    "PlanResult",
    "PlannerConfig",
    "PlannerError",
    "Reason",
    "ScoredCandidates",
    "Timing",
    "TraceObserver",
    "TraceRecorder",
    "code_to_theta",
    "encode_boundary",
    "plan_grasp",
]
