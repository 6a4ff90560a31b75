"""The rate keeper: how fast the executive steps the robot, chosen explicitly.

A simulated robot (its ``RobotSpec.lockstep``) runs in ``Lockstep``: one tick is one control step,
no sleeping, deterministic for a seed. Any other runs on the ``WallClock``: one step per period,
sleeping out what is left of it, and counting the steps that overran their deadline.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Protocol

from hardware.interface import Robot

log = logging.getLogger(__name__)


class RateKeeper(Protocol):
    """Paces control steps; ``lockstep`` says whether the run's clock is simulated time."""

    lockstep: bool
    dt: float
    missed_deadlines: int

    def start(self) -> None:
        """A run starts now: the first deadline is one period away, no deadline missed yet."""

    def pace(self, end: float) -> None:
        """A step ended at ``end`` (``time.perf_counter``): wait for the next one, or count a miss."""


class Lockstep:
    """Simulated time: a step takes no wall time and never misses a deadline."""

    lockstep = True

    def __init__(self, dt: float) -> None:
        self.dt = float(dt)
        self.missed_deadlines = 0

    def start(self) -> None:
        self.missed_deadlines = 0

    def pace(self, end: float) -> None:
        return None


class WallClock:
    """Real time: one step per ``dt`` of wall clock; a step that overruns is a missed deadline and
    the schedule restarts from its end (no burst of catch-up steps)."""

    lockstep = False

    def __init__(
        self,
        dt: float,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.dt = float(dt)
        self.missed_deadlines = 0
        self._clock = clock
        self._sleep = sleep
        self._next = 0.0

    def start(self) -> None:
        self.missed_deadlines = 0
        self._next = self._clock() + self.dt

    def pace(self, end: float) -> None:
        if end > self._next:
            self.missed_deadlines += 1
            self._next = end + self.dt
        else:
            self._sleep(self._next - end)
            self._next += self.dt


def rate_keeper(robot: Robot, dt: float, lockstep: bool | None = None) -> Lockstep | WallClock:
    """``Lockstep`` or ``WallClock`` for ``robot``: as ``lockstep`` says, else as its spec declares."""
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt}")
    chosen = bool(robot.spec.lockstep) if lockstep is None else bool(lockstep)
    log.debug("rate: %s at dt=%g s", "lockstep" if chosen else "wall clock", dt)
    return Lockstep(dt) if chosen else WallClock(dt)
