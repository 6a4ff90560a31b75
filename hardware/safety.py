"""SafetyFilter: the last gate between the tree and the robot.

It refuses non-finite commands, clamps joint targets to the joint limits, limits how far any
joint target may move in one control step, and clamps the base velocity to the robot's
operating limits. It is cheap (one pass over the command's numbers per tick).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from hardware.interface import ROBOMATCH, Action, ActionError, FloatArray, RobotSpec

log = logging.getLogger(__name__)

DEFAULT_MAX_JOINT_STEP = math.radians(5.0)
"""Largest change of an arm joint target per control step (rad): 5 degrees = 2.5 rad/s at 50 Hz."""
DEFAULT_MAX_GRIPPER_STEP = 0.25
"""Largest change of a normalised gripper target per control step."""


class SafetyFilter:
    """Clamp an action to what the robot may safely do next; count what was changed.

    Works on one vector in the robot's layout (``spec``, default RoboMatch: its joint targets, then
    the base command): per-step limits around the last target sent, intersected with the joint
    limits (grippers also to their normalised [0, 1]) and the base speed limits. The limit arrays
    and the work buffers are sized once, here.
    """

    def __init__(
        self,
        spec: RobotSpec | None = None,
        max_joint_step: float = DEFAULT_MAX_JOINT_STEP,
        max_gripper_step: float = DEFAULT_MAX_GRIPPER_STEP,
        max_base_linear: float | None = None,
        max_base_angular: float | None = None,
    ) -> None:
        spec = spec or ROBOMATCH
        n = spec.n_joints
        size = spec.action_dim
        self.n_joints = n
        self.size = size
        if spec.joint_lower and spec.joint_upper:
            lower, upper = spec.lower().copy(), spec.upper().copy()
        else:
            lower, upper = np.full(n, -np.inf), np.full(n, np.inf)
        grippers = list(spec.gripper_indices)
        lower[grippers] = np.maximum(lower[grippers], 0.0)
        upper[grippers] = np.minimum(upper[grippers], 1.0)
        self.max_v = float(max_base_linear if max_base_linear is not None else spec.max_base_linear)
        self.max_w = float(max_base_angular if max_base_angular is not None else spec.max_base_angular)
        base = spec.base_limits(self.max_v, self.max_w)
        self.lower: FloatArray = np.concatenate([lower, -base])
        self.upper: FloatArray = np.concatenate([upper, base])
        self.max_step: FloatArray = np.full(size, float(max_joint_step))
        self.max_step[grippers] = float(max_gripper_step)
        self.max_step[n:] = np.inf  # the base has speed limits, not step limits
        self.clamped_steps = 0
        """Ticks on which at least one value was changed by the filter."""
        self._last: list[float] | None = None
        """The last command sent, as plain floats (what filter_vector limits the next step from)."""
        # (lower, upper, max step) per entry as plain floats, read by filter_vector
        self._bounds = list(zip(self.lower.tolist(), self.upper.tolist(), self.max_step.tolist(), strict=True))

    def reset(self, qpos: FloatArray) -> None:
        """Start from the robot's measured joint positions (the first step is limited from here)."""
        n = self.n_joints
        q = np.clip(np.asarray(qpos, dtype=np.float64), self.lower[:n], self.upper[:n])
        self._last = [*q.tolist(), *([0.0] * (self.size - n))]

    @property
    def last_target(self) -> FloatArray | None:
        """The last joint targets sent (n_joints,), or None before the first."""
        return None if self._last is None else np.array(self._last[: self.n_joints])

    def filter_vector(self, cmd: FloatArray) -> Action:
        """Filter one command in the robot's layout (joint targets, then the base) into a new safe ``Action``."""
        return self.filter_values(cmd.tolist())

    def filter_values(self, values: list[float]) -> Action:
        """``filter_vector`` for a command as plain floats (what the executive's arbiter merges)."""
        # Plain floats, not numpy: for 16 numbers a scalar loop costs two thirds of the ten small
        # ufunc calls it replaces (8.7 us vs 13 us a tick, measured), with the same IEEE results.
        if len(values) != self.size:
            raise ActionError(f"the safety filter takes {self.size} entries, got {len(values)}")
        if not math.isfinite(sum(values)):  # a NaN or an inf anywhere makes the sum non-finite
            raise ActionError("refusing a non-finite command (NaN or inf) at the safety filter")
        out = values[:]
        moved = False
        last = self._last
        if last is None:
            for i, (lo, hi, _) in enumerate(self._bounds):
                x = values[i]
                if x > hi:
                    out[i], moved = hi, True
                elif x < lo:
                    out[i], moved = lo, True
        else:
            for i, (lo, hi, step) in enumerate(self._bounds):
                x, held = values[i], last[i]
                if held - step > lo:
                    lo = held - step
                if held + step < hi:
                    hi = held + step
                if x > hi:
                    out[i], moved = hi, True
                elif x < lo:
                    out[i], moved = lo, True
        if moved:
            self.clamped_steps += 1
        self._last = out
        arr = np.array(out)
        n = self.n_joints
        return _trusted_action(arr[:n], arr[n:])

    def filter_arrays(self, qpos: FloatArray, base_vel: FloatArray) -> Action:
        """Filter joint targets (n_joints,) and base command (base_dim,) into a safe ``Action``."""
        return self.filter_vector(self._checked(np.concatenate([qpos, base_vel])))

    def __call__(self, action: Action) -> Action:
        """Filter one ``Action`` (the input is not modified)."""
        return self.filter_vector(self._checked(action.vector()))

    def _checked(self, cmd: FloatArray) -> FloatArray:
        if cmd.shape != (self.size,):
            raise ActionError(
                f"the safety filter takes {self.n_joints} joint targets and {self.size - self.n_joints} base "
                f"entries ({self.size} in all), got {cmd.shape}"
            )
        return cmd


def _trusted_action(qpos: FloatArray, base_vel: FloatArray) -> Action:
    """An Action from arrays this module has already checked (shape, finiteness), without re-validating."""
    action = object.__new__(Action)
    object.__setattr__(action, "qpos", qpos)
    object.__setattr__(action, "base_vel", base_vel)
    return action
