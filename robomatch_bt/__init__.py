"""RoboMatch-BT: long-horizon robot tasks as behaviour trees whose leaves are learned skills.

The public API, loaded on first use so that ``import robomatch_bt`` (and the CLI) stays light:

- composition: ``skill``, ``sequence``, ``fallback``, ``parallel``, ``retry``, ``condition``,
  ``build``, ``load_tree``
- running: ``Executive``, ``RunResult``, ``FailureContext``, ``SafetyFilter``
- nodes: ``SkillNode``, ``ConditionNode``
- logging: ``TransitionLog``, ``TransitionEvent``, ``read_transitions``
- writing a skill (one import for a skill author): ``Skill``, ``SkillSpec``, ``Policy``,
  ``SuccessChecker``, ``Check``, ``SkillLibrary``, ``Observation``, ``Action``, ``run_tree_in_sim``
"""

from __future__ import annotations

import importlib
from typing import Any

from robomatch_bt._version import __version__

_EXPORTS = {
    "skill": "robomatch_bt.compose",
    "sequence": "robomatch_bt.compose",
    "fallback": "robomatch_bt.compose",
    "parallel": "robomatch_bt.compose",
    "retry": "robomatch_bt.compose",
    "condition": "robomatch_bt.compose",
    "build": "robomatch_bt.compose",
    "load_tree": "robomatch_bt.compose",
    "Executive": "robomatch_bt.executive",
    "RunResult": "robomatch_bt.result",
    "FailureContext": "robomatch_bt.replanner",
    "SafetyFilter": "hardware.safety",
    "SkillNode": "robomatch_bt.nodes",
    "ConditionNode": "robomatch_bt.nodes",
    "TransitionLog": "robomatch_bt.transitions",
    "TransitionEvent": "robomatch_bt.transitions",
    "read_transitions": "robomatch_bt.transitions",
    "Skill": "skills.base",
    "SkillSpec": "skills.base",
    "Policy": "skills.base",
    "SuccessChecker": "skills.base",
    "Check": "skills.base",
    "SkillLibrary": "skills.library",
    "Observation": "hardware.interface",
    "Action": "hardware.interface",
    "run_tree_in_sim": "robomatch_bt.testing",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'robomatch_bt' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
