"""The declared-arms rule: what a skill may command, and how posted commands become one.

A skill declares what it moves (``SkillSpec.arms``); it commands only those joints, in a tree or
run alone. The executive's arbiter merges every running skill's action with this rule each tick,
and code that runs one skill by itself (``robomatch eval``, aggregation) applies it through
``restrict_to_arms``: one implementation, in the lowest layer both can import.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from hardware.interface import Action, FloatArray

Arms = Literal["left", "right", "both", "base", "all"]
"""What a skill moves, and so the only part of the robot the executive lets it command:
``left`` / ``right`` one arm (its six joints and its gripper), ``both`` the two arms (not the
base), ``base`` the base velocity only, ``all`` both arms and the base (a whole-robot skill, e.g.
a whole-task policy on a mobile task, or a subtask that drives while it moves its arms). Joints
a running skill does not declare hold their last target; the base stops unless a ``base`` or
``all`` skill commands it."""

ARMS_VALUES: tuple[str, ...] = ("left", "right", "both", "base", "all")
"""The valid ``SkillSpec.arms`` values, in the order errors list them."""

ARMS_WITH_BASE: frozenset[str] = frozenset({"base", "all"})
"""``arms`` values that command the base velocity."""

ARM_SLICES: dict[str, slice] = {
    "left": slice(0, 7),
    "right": slice(7, 14),
    "both": slice(0, 14),
    "base": slice(0, 0),
    "all": slice(0, 14),
}
"""Which entries of ``Action.qpos`` a skill's ``arms`` covers (grippers included); ``base`` and
``all`` also cover ``base_vel`` (``ARMS_WITH_BASE``)."""


class ArmsCommand(Protocol):
    """One skill's offer for this step: its action, for the joints its ``arms`` declares."""

    @property
    def arms(self) -> str: ...

    @property
    def action(self) -> Action: ...


@dataclass(frozen=True)
class Posted:
    """The plainest ``ArmsCommand``."""

    arms: str
    action: Action


def merge_by_arms(out: FloatArray, hold_qpos: FloatArray, commands: Iterable[ArmsCommand]) -> FloatArray:
    """Write one command into ``out`` (joint targets, then base v and omega) and return it.

    Joints start at ``hold_qpos`` (the last command) and the base at zero; each command, in
    order, then overwrites only the entries its ``arms`` declares (``ARM_SLICES``, plus the base
    for ``ARMS_WITH_BASE``). Whatever it offers for anything else is ignored; where two declare
    the same joints the later one wins.
    """
    n = hold_qpos.shape[0]
    out[:n] = hold_qpos
    out[n:] = 0.0
    for c in commands:
        arms = c.arms
        sl = ARM_SLICES[arms]
        action = c.action
        out[sl] = action.qpos[sl]
        if arms in ARMS_WITH_BASE:
            out[n:] = action.base_vel
    return out


def commanded_indices(arms: str, n_joints: int = 14) -> list[int]:
    """The entries of a merged command (joints, then the two base entries) that ``arms`` covers."""
    idx = list(range(n_joints)[ARM_SLICES[arms]])
    if arms in ARMS_WITH_BASE:
        idx += [n_joints, n_joints + 1]
    return idx


def restrict_to_arms(action: Action, arms: str, hold: Action) -> Action:
    """What a skill declaring ``arms`` may command: its joints from ``action``, every other joint
    from ``hold`` (the last command), the base stopped unless ``arms`` drives it. The executive's
    rule (``merge_by_arms``) for code that runs one skill on a robot by itself."""
    hold_qpos = np.asarray(hold.qpos, dtype=np.float64)
    n = hold_qpos.shape[0]
    out = merge_by_arms(np.empty(n + 2), hold_qpos, (Posted(arms, action),))
    return Action(qpos=out[:n].copy(), base_vel=out[n:].copy())
