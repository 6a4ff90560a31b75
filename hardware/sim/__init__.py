"""The MuJoCo RoboMatch: model, ``SimRobot``, tasks, kinematics, rendering, gym wrapper.

Names are loaded on first use so that ``import hardware.sim`` stays light (no MuJoCo until a
simulator is built): ``from hardware.sim import SimRobot, rollout_expert, get_task``.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "SimRobot": "hardware.sim.robot",
    "SimulationDiverged": "hardware.sim.robot",
    "LazyFrames": "hardware.sim.frames",
    "StaleFrameError": "hardware.sim.frames",
    "rollout_expert": "hardware.sim.rollout",
    "ExpertResult": "hardware.sim.rollout",
    "StageResult": "hardware.sim.rollout",
    "ArmKinematics": "hardware.sim.ik",
    "build_model": "hardware.sim.model",
    "build_mjcf": "hardware.sim.model",
    "Scene": "hardware.sim.model",
    "get_task": "hardware.sim.tasks",
    "task_names": "hardware.sim.tasks",
    "register_task": "hardware.sim.tasks",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'hardware.sim' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
