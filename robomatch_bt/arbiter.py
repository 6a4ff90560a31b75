"""The arbiter: the commands the running skills posted in one tick become one robot command.

Each skill, in or out of a parallel node, commands only what its ``arms`` declares; joints no
running skill declares hold their last target, and the base stops unless a ``base`` or ``all``
skill drives it. Which entries each ``arms`` value covers comes from the robot's ``RobotSpec``.
The rule itself is ``skills.arms.merge_by_arms``, the same one code running a
single skill applies; the arbiter adds the memory (the last target) and a warning, once per pair,
when two running skills declare the same joints (the later one in tick order wins).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from hardware.interface import FloatArray, RobotSpec
from robomatch_bt.context import Command
from skills.arms import arms_layout, merge_by_arms

log = logging.getLogger(__name__)


class Arbiter:
    """Merges posted commands by declared arms around the last target (see the module docstring).

    The entries each ``arms`` value covers come from the robot's ``spec`` (default RoboMatch),
    worked out once here, so a tick's merge is only list slicing on plain floats."""

    def __init__(self, spec: RobotSpec | None = None) -> None:
        self.layout = arms_layout(spec) if spec is not None else arms_layout()
        self.n_joints = self.layout.n_joints
        self._target: list[float] | None = None
        self._roster: list[str] = []
        self.warned: set[tuple[str, str]] = set()
        """Pairs of node paths already warned about (each pair once per arbiter)."""

    def reset(self, qpos: FloatArray) -> None:
        """Start a run from the measured joint positions: uncommanded joints hold them."""
        target = np.array(qpos, dtype=np.float64)
        if target.shape != (self.n_joints,):
            raise ValueError(
                f"the robot reports {target.shape} joint positions but its spec declares {self.n_joints} joints"
            )
        self._target = target.tolist()
        self._roster = []

    def sent(self, qpos: FloatArray) -> None:
        """The joint targets actually sent (after the safety filter): what idle joints hold next."""
        self._target = qpos.tolist()

    @property
    def target(self) -> FloatArray | None:
        """What joints no skill commands hold: the last targets sent (None before ``reset``)."""
        return None if self._target is None else np.array(self._target)

    def merge(self, commands: Sequence[Command]) -> list[float]:
        """One command (joint targets, then the base command) from this tick's posted commands, as
        a new list of plain floats (what ``SafetyFilter.filter_values`` takes).

        A skill declaring arms this robot lacks is a ``ValueError``."""
        if self._target is None:
            raise RuntimeError("Arbiter.merge before reset(qpos): there is no last target to hold")
        roster = [c.node_path for c in commands]
        if roster != self._roster:  # a skill started or stopped: may it run here, who shares joints now?
            for cmd in commands:
                self.layout.require(cmd.arms, f"the skill at {cmd.node_path}")
            self._roster = roster
            self._warn_overlaps(commands)
        return merge_by_arms(self._target, commands, self.layout)

    def _warn_overlaps(self, commands: Sequence[Command]) -> None:
        seen: dict[int, str] = {}
        for cmd in commands:
            for j in self.layout.indices(cmd.arms):
                other = seen.get(j)
                if other is not None and other != cmd.node_path:
                    pair = (other, cmd.node_path)
                    if pair not in self.warned:
                        self.warned.add(pair)
                        log.warning("skills at %s and %s command the same joints; the later one wins", *pair)
                seen[j] = cmd.node_path
