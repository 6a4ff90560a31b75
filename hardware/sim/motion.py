"""Motion primitives the scripted experts share: joint-trajectory playback and base go-to-pose.

Both act on observations only and keep their own small state, so a controller built from them
can start from whatever state it finds.
"""

from __future__ import annotations

import math

import numpy as np

from hardware.interface import FloatArray
from hardware.sim.ik import min_jerk, steps_for
from hardware.sim.model import Vec


def wrap(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


class JointPlayer:
    """Plays a queue of joint-space segments (min-jerk), then holds the last target."""

    def __init__(self, start: Vec) -> None:
        self.target = np.asarray(start, dtype=np.float64).copy()
        self._queue: list[FloatArray] = []

    def go(self, goal: Vec, steps: int | None = None, max_speed: float = 1.0) -> None:
        """Append a min-jerk move from the end of the queue to ``goal``."""
        start = self._queue[-1] if self._queue else self.target
        goal_arr = np.asarray(goal, dtype=np.float64)
        n = steps if steps is not None else steps_for(start, goal_arr, max_speed)
        self._queue.extend(list(min_jerk(start, goal_arr, n)))

    def hold(self, steps: int) -> None:
        """Append ``steps`` steps of holding the end of the queue."""
        last = self._queue[-1] if self._queue else self.target
        self._queue.extend([last.copy() for _ in range(int(steps))])

    @property
    def idle(self) -> bool:
        return not self._queue

    @property
    def pending(self) -> int:
        """Steps left in the queue."""
        return len(self._queue)

    def next(self) -> FloatArray:
        """The next target (the held one once the queue is empty)."""
        if self._queue:
            self.target = self._queue.pop(0)
        return self.target.copy()


class BaseGoTo:
    """Drives a differential base to a pose: turn towards the goal, drive, turn to the final heading.

    With ``allow_reverse`` a goal behind the base is reached backing up (no turn round first).

    Commands are acceleration-limited so that what the grippers hold is not jolted.
    """

    def __init__(
        self,
        goal: Vec,
        max_v: float = 0.5,
        max_w: float = 1.0,
        accel_v: float = 0.6,
        accel_w: float = 1.5,
        pos_tol: float = 0.01,
        yaw_tol: float = 0.01,
        dt: float = 0.02,
        allow_reverse: bool = False,
    ) -> None:
        self.allow_reverse = allow_reverse
        self.goal = np.asarray(goal, dtype=np.float64)
        self.max_v, self.max_w = max_v, max_w
        self.dv, self.dw = accel_v * dt, accel_w * dt
        self.pos_tol, self.yaw_tol = pos_tol, yaw_tol
        self.cmd = np.zeros(2)
        self._arrived = False

    def _desired(self, pose: FloatArray) -> tuple[float, float]:
        gx, gy, gth = self.goal
        x, y, th = pose
        dx, dy = gx - x, gy - y
        dist = math.hypot(dx, dy)
        if dist < self.pos_tol or (self._arrived and dist < 4 * self.pos_tol):
            self._arrived = True
            e = wrap(gth - th)
            if abs(e) < 0.5 * self.yaw_tol:
                return 0.0, 0.0
            # Turn at least 0.1 rad/s so the last few hundredths of a radian do not take seconds.
            w = float(np.clip(2.5 * e, -self.max_w, self.max_w))
            return 0.0, math.copysign(max(abs(w), 0.1), e)
        self._arrived = False
        bearing = math.atan2(dy, dx)
        e = wrap(bearing - th)
        sign = 1.0
        if self.allow_reverse and abs(e) > math.pi / 2:
            # The goal is behind: back up to it instead of turning round twice.
            sign, e = -1.0, wrap(e + math.pi)
        # Brake speed that stops within the remaining distance at the acceleration limit.
        v_stop = math.sqrt(2 * (self.dv / 0.02) * dist)
        if abs(e) > 0.15:
            return 0.0, float(np.clip(2.5 * e, -self.max_w, self.max_w))
        v = sign * max(min(self.max_v, 0.9 * v_stop), 0.03) * math.cos(e)
        return v, float(np.clip(3.0 * e, -self.max_w, self.max_w))

    def done(self, pose: Vec) -> bool:
        p = np.asarray(pose, dtype=np.float64)
        return (
            math.hypot(self.goal[0] - p[0], self.goal[1] - p[1]) < 2 * self.pos_tol
            and abs(wrap(self.goal[2] - p[2])) < 2 * self.yaw_tol
        )

    def step(self, pose: Vec) -> FloatArray:
        """The next (v, omega) command for the base at ``pose`` (x, y, theta)."""
        v, w = self._desired(np.asarray(pose, dtype=np.float64))
        self.cmd[0] += float(np.clip(v - self.cmd[0], -self.dv, self.dv))
        self.cmd[1] += float(np.clip(w - self.cmd[1], -self.dw, self.dw))
        return self.cmd.copy()
