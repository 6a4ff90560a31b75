"""SafetyFilter: the last gate between the tree and the robot.

It refuses non-finite commands, clamps joint targets to the joint limits, limits how far any
joint target may move in one control step, and clamps the base velocity to the robot's
operating limits. It is cheap (a handful of small numpy operations per tick).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from hardware.interface import GRIPPER_INDICES, Action, ActionError, FloatArray, RobotSpec

log = logging.getLogger(__name__)

DEFAULT_MAX_JOINT_STEP = math.radians(5.0)
"""Largest change of an arm joint target per control step (rad): 5 degrees = 2.5 rad/s at 50 Hz."""
DEFAULT_MAX_GRIPPER_STEP = 0.25
"""Largest change of a normalised gripper target per control step."""


class SafetyFilter:
    """Clamp an action to what the robot may safely do next; count what was changed."""

    def __init__(
        self,
        spec: RobotSpec | None = None,
        max_joint_step: float = DEFAULT_MAX_JOINT_STEP,
        max_gripper_step: float = DEFAULT_MAX_GRIPPER_STEP,
        max_base_linear: float | None = None,
        max_base_angular: float | None = None,
    ) -> None:
        spec = spec or RobotSpec()
        n = spec.n_joints
        if spec.joint_lower and spec.joint_upper:
            self.lower: FloatArray = spec.lower().copy()
            self.upper: FloatArray = spec.upper().copy()
        else:
            self.lower = np.full(n, -np.inf)
            self.upper = np.full(n, np.inf)
        grippers = [i for i in GRIPPER_INDICES if i < n]
        self.lower[grippers] = np.maximum(self.lower[grippers], 0.0)
        self.upper[grippers] = np.minimum(self.upper[grippers], 1.0)
        self.max_step = np.full(n, float(max_joint_step))
        self.max_step[grippers] = float(max_gripper_step)
        self.max_v = float(max_base_linear if max_base_linear is not None else spec.max_base_linear)
        self.max_w = float(max_base_angular if max_base_angular is not None else spec.max_base_angular)
        self.clamped_steps = 0
        """Ticks on which at least one value was changed by the filter."""
        self._last: FloatArray | None = None
        self._lo = np.empty(n)
        self._hi = np.empty(n)

    def reset(self, qpos: FloatArray) -> None:
        """Start from the robot's measured joint positions (the first step is limited from here)."""
        self._last = np.clip(np.asarray(qpos, dtype=np.float64), self.lower, self.upper)

    @property
    def last_target(self) -> FloatArray | None:
        return self._last

    def filter_arrays(self, qpos: FloatArray, base_vel: FloatArray) -> Action:
        """Filter raw target arrays (modified in place) into a safe ``Action``."""
        if not (np.isfinite(qpos).all() and np.isfinite(base_vel).all()):
            raise ActionError("refusing a non-finite command (NaN or inf) at the safety filter")
        changed = False
        last = self._last
        if last is not None:
            lo, hi = self._lo, self._hi
            np.subtract(last, self.max_step, out=lo)
            np.add(last, self.max_step, out=hi)
            np.maximum(lo, self.lower, out=lo)
            np.minimum(hi, self.upper, out=hi)
        else:
            lo, hi = self.lower, self.upper
        if (qpos < lo).any() or (qpos > hi).any():
            np.clip(qpos, lo, hi, out=qpos)
            changed = True
        v, w = float(base_vel[0]), float(base_vel[1])
        if abs(v) > self.max_v or abs(w) > self.max_w:
            base_vel[0] = max(-self.max_v, min(self.max_v, v))
            base_vel[1] = max(-self.max_w, min(self.max_w, w))
            changed = True
        if changed:
            self.clamped_steps += 1
        self._last = qpos.copy()
        return _trusted_action(qpos, base_vel)

    def __call__(self, action: Action) -> Action:
        """Filter one ``Action`` (the inputs are not modified)."""
        return self.filter_arrays(action.qpos.astype(np.float64, copy=True), action.base_vel.astype(np.float64))


def _trusted_action(qpos: FloatArray, base_vel: FloatArray) -> Action:
    """An Action from arrays this module has already checked (shape, finiteness), without re-validating."""
    action = object.__new__(Action)
    object.__setattr__(action, "qpos", qpos)
    object.__setattr__(action, "base_vel", base_vel)
    return action
