"""Planners: an instruction plus a scene image become a validated ``TreeSpec`` grounded in a skill library.

``OfflinePlanner`` (embedded grammar + OpenCV scene parsing, no network) and ``VLMPlanner`` (any
OpenAI-compatible chat-completions server) share the ``Planner`` protocol. The backends load on
first use, so importing ``planners`` (or ``planners.spec``) stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

from planners.base import Plan, PlanContext, PlanError, Planner

_LAZY = {
    "VLMPlanner": "planners.vlm",
    "OfflinePlanner": "planners.offline",
    "parse_scene": "planners.scene",
    "Scene": "planners.scene",
    "remaining_work": "planners.replan",
}

__all__ = [
    "OfflinePlanner",
    "Plan",
    "PlanContext",
    "PlanError",
    "Planner",
    "Scene",
    "VLMPlanner",
    "parse_scene",
    "remaining_work",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'planners' has no attribute {name!r}")
