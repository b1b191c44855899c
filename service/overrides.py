"""A query's planner settings, built once per distinct set of field overrides.

A cell sends the same few gripper sizes and config overrides again and again, and checking
every field of a ``Gripper`` or ``PlannerConfig`` took ~65 us of each query. The instances
are frozen, so one can serve every query that asks for it; overrides that fail are checked
(and refused) again each time.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping
from typing import Any, TypeVar, cast

from planner_core import Gripper, PlannerConfig

_Settings = TypeVar("_Settings", Gripper, PlannerConfig)


def from_overrides(cls: type[_Settings], overrides: Mapping[str, Any]) -> _Settings:
    """``cls.from_dict(overrides)``, cached (overrides are a request's JSON values).

    Raises whatever ``cls.from_dict`` raises (a PlannerError for a bad value or field).
    """
    return cast(_Settings, _built(cls.__name__, json.dumps(overrides, sort_keys=True)))


_CLASSES: dict[str, type[Gripper] | type[PlannerConfig]] = {
    c.__name__: c for c in (Gripper, PlannerConfig)
}


@functools.lru_cache(maxsize=512)
def _built(name: str, overrides_json: str) -> Gripper | PlannerConfig:
    """The instance of canonical JSON overrides (a JSON round trip keeps a request's values)."""
    built: Gripper | PlannerConfig = _CLASSES[name].from_dict(json.loads(overrides_json))
    return built
