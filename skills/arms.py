"""The declared-arms rule: what a skill may command, and how posted commands become one.

A skill declares what it moves (``SkillSpec.arms``); it commands only those joints, in a tree or
run alone. The executive's arbiter merges every running skill's action with this rule each tick,
and code that runs one skill by itself (``robomatch eval``, aggregation) applies it through
``restrict_to_arms``: one implementation, in the lowest layer both can import.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal, Protocol

import numpy as np

from hardware.interface import ROBOMATCH, Action, RobotSpec

Arms = Literal["left", "right", "both", "base", "all"]
"""What a skill moves, and so the only part of the robot the executive lets it command:
``left`` / ``right`` one arm (its joints and its gripper), ``both`` every arm (not the base),
``base`` the base velocity only, ``all`` the whole robot, every joint and the base (a whole-robot
skill, e.g. a whole-task policy on a mobile task, or a subtask that drives while it moves its
arms). Joints a running skill does not declare hold their last target; the base stops unless a
``base`` or ``all`` skill commands it. The entries each value covers come from the robot's
``RobotSpec`` (``arms_layout``)."""

ARMS_VALUES: tuple[str, ...] = ("left", "right", "both", "base", "all")
"""The valid ``SkillSpec.arms`` values, in the order errors list them."""

ARMS_WITH_BASE: frozenset[str] = frozenset({"base", "all"})
"""``arms`` values that command the base velocity."""

Entries = slice | tuple[int, ...]
"""Entries of ``Action.qpos``: a slice where they are contiguous (the fast case), else indices."""


@dataclass(frozen=True)
class ArmsLayout:
    """Which entries of one robot's command each ``arms`` value covers, precomputed from its ``RobotSpec``.

    ``left`` / ``right``: that arm group's joints (gripper included); ``both``: every arm group's
    joints; ``all``: every joint, and the base; ``base``: the base only. A value the robot has no
    part for (``left`` on a one-arm robot, ``base`` without a base) is absent from ``joints``.
    """

    n_joints: int
    base_dim: int
    joints: dict[str, Entries]

    @property
    def size(self) -> int:
        """Entries of a merged command: joint targets, then the base."""
        return self.n_joints + self.base_dim

    def require(self, arms: str, who: str = "a skill") -> None:
        """A ``ValueError`` when this robot has nothing ``arms`` names, saying what it has instead."""
        if arms not in self.joints:
            raise ValueError(
                f"{who} declares arms={arms!r}, which this robot does not have; it takes "
                f"{[a for a in ARMS_VALUES if a in self.joints]}"
            )

    def indices(self, arms: str) -> list[int]:
        """The entries of a merged command (joints, then the base entries) that ``arms`` covers."""
        self.require(arms)
        entries = self.joints[arms]
        idx = list(range(self.n_joints)[entries]) if isinstance(entries, slice) else list(entries)
        if arms in ARMS_WITH_BASE:
            idx += list(range(self.n_joints, self.size))
        return idx


def _entries(idx: list[int]) -> Entries:
    """Sorted joint indices as a slice when they are contiguous, else as an index array."""
    if not idx:
        return slice(0, 0)
    if idx == list(range(idx[0], idx[-1] + 1)):
        return slice(idx[0], idx[-1] + 1)
    return tuple(idx)


@lru_cache(maxsize=32)
def arms_layout(spec: RobotSpec = ROBOMATCH) -> ArmsLayout:
    """The ``ArmsLayout`` of ``spec`` (default the RoboMatch robot), computed once per spec. An arm
    group is addressed by its name (``left``, ``right``); ``both`` and ``all`` take every group."""
    joints: dict[str, Entries] = {}
    for arm in spec.arms:
        if arm.name in ("both", "base", "all"):
            raise ValueError(f"an arm group cannot be named {arm.name!r}: skills use that word for {arm.name}")
        joints[arm.name] = _entries(sorted(arm.joints))
    if spec.arms:
        joints["both"] = _entries(sorted(j for arm in spec.arms for j in arm.joints))
    joints["all"] = slice(0, spec.n_joints)
    if spec.has_base:
        joints["base"] = slice(0, 0)
    return ArmsLayout(spec.n_joints, spec.base_dim, joints)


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


def merge_by_arms(hold_qpos: list[float], commands: Iterable[ArmsCommand], layout: ArmsLayout) -> list[float]:
    """One command as a new list of plain floats: joint targets, then the base command.

    Joints start at ``hold_qpos`` (the last command) and the base at zero; each command, in
    order, then overwrites only the entries its ``arms`` declares (``layout.joints``, plus the
    base for ``ARMS_WITH_BASE``). Whatever it offers for anything else is ignored; where two
    declare the same joints the later one wins. Plain floats, not numpy: for ~16 numbers list
    slicing costs a fraction of the array operations it replaces, and the safety filter reads
    floats (the executive merges and filters every tick).
    """
    joints = layout.joints
    out = [*hold_qpos] + [0.0] * layout.base_dim
    n = layout.n_joints
    for c in commands:
        arms = c.arms
        entries = joints[arms]
        action = c.action
        if isinstance(entries, slice):
            if entries.stop:
                out[entries] = action.qpos[entries].tolist()
        else:
            q = action.qpos
            for i in entries:
                out[i] = float(q[i])
        if arms in ARMS_WITH_BASE:
            out[n:] = action.base_vel.tolist()
    return out


def restrict_to_arms(action: Action, arms: str, hold: Action, spec: RobotSpec = ROBOMATCH) -> Action:
    """What a skill declaring ``arms`` may command on a robot of ``spec``: its joints from ``action``,
    every other joint from ``hold`` (the last command), the base stopped unless ``arms`` drives it.
    The executive's rule (``merge_by_arms``) for code that runs one skill on a robot by itself."""
    layout = arms_layout(spec)
    layout.require(arms)
    n = layout.n_joints
    out = np.array(merge_by_arms(np.asarray(hold.qpos, dtype=np.float64).tolist(), (Posted(arms, action),), layout))
    return Action(qpos=out[:n], base_vel=out[n:], spec=spec)
