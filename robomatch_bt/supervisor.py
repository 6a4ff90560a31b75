"""The supervisor: what keeps a run safe whatever the tree does.

It owns the watchdogs (a stuck observation clock, a slow ``observe()``, a skill whose policy
gives no action or is too slow for one, and in real time the ``StallGuard`` thread that stops the
robot while the loop itself hangs), the ``SafetyFilter`` every command passes, and the rule that
``robot.stop()`` runs on every way out of a run, once. A tripped watchdog raises ``WatchdogTrip``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from contextlib import contextmanager

import numpy as np

from hardware.interface import Action, Observation, Robot
from hardware.safety import SafetyFilter
from robomatch_bt.nodes import SkillNode
from robomatch_bt.stall_guard import StallGuard

log = logging.getLogger(__name__)


class WatchdogTrip(RuntimeError):
    """Observations or policy output went stale: the robot is stopped."""


class Supervisor:
    """Watchdogs, safety filter and stop-on-exit for the runs of one robot (module docstring)."""

    def __init__(
        self,
        robot: Robot,
        safety: SafetyFilter | None = None,
        watchdog_s: float | None = 0.5,
        lockstep: bool = True,
    ) -> None:
        self.robot = robot
        self.safety = safety if safety is not None else SafetyFilter(robot.spec)
        self.watchdog_s = watchdog_s
        self.lockstep = lockstep
        self._guard: StallGuard | None = None
        self._last_t = -np.inf
        self._last_t_change = 0.0
        self._started = False

    # -- a run ----------------------------------------------------------------------------------
    @contextmanager
    def session(self) -> Iterator[None]:
        """One run: watchdog state reset on entry; stall guard closed and robot stopped on exit."""
        self._guard = None
        self._last_t = -np.inf
        self._started = False
        try:
            yield
        finally:
            if self._guard is not None:
                self._guard.close()
            self.stop()

    def arm(self) -> None:
        """Start the stall guard (real time with a watchdog only): the control loop begins now."""
        if self.watchdog_s and not self.lockstep and self._guard is None:
            self._guard = StallGuard(self.stop, self.watchdog_s)
            self._guard.start()

    def stop(self) -> None:
        """``robot.stop()``, never raising (it must not, but a driver bug must not hide the cause)."""
        try:
            self.robot.stop()
        except Exception:
            log.exception("robot.stop() raised (it must not); continuing")

    @contextmanager
    def holding(self) -> Iterator[None]:
        """The loop pauses (a replan takes seconds): in real time the robot is stopped and the stall
        guard waits; in lockstep nothing moves meanwhile anyway."""
        guard = self._guard
        if guard is None:
            yield
            return
        self.stop()
        with guard.paused():
            yield

    # -- each step ------------------------------------------------------------------------------
    def kick(self) -> None:
        """A control step starts now (the stall guard's heartbeat)."""
        if self._guard is not None:
            self._guard.kick()

    def observed(self, obs: Observation, now: float, observe_s: float) -> None:
        """Check one observation taken at run time ``now`` in ``observe_s`` seconds.

        The first of a run also starts the safety filter from the measured joints."""
        if not self._started:
            self._started = True
            self.safety.reset(np.asarray(obs.qpos, dtype=np.float64))
            self._last_t_change = now
        wd = self.watchdog_s
        if wd is None:
            return
        if obs.t > self._last_t:
            self._last_t = obs.t
            self._last_t_change = now
        elif now - self._last_t_change > wd:
            raise WatchdogTrip(f"observation timestamp stuck at t={obs.t:.3f} s for {now - self._last_t_change:.2f} s")
        if not self.lockstep and observe_s > wd:
            raise WatchdogTrip(f"robot.observe() took {observe_s:.3f} s (watchdog {wd} s)")

    def check_skills(self, running: Iterable[SkillNode], now: float) -> None:
        """Trip when a running skill's policy gave no action for longer than the watchdog, or (in
        real time) took longer than it for its last one (``running``: the skill leaves running)."""
        wd = self.watchdog_s
        if wd is None:
            return
        stale_before = now - wd
        realtime = not self.lockstep
        for node in running:
            if node.last_output_at < stale_before:
                raise WatchdogTrip(
                    f"policy of {node.skill.name!r} gave no action for {now - node.last_output_at:.2f} s"
                )
            if realtime and node.last_act_s > wd:
                raise WatchdogTrip(
                    f"policy of {node.skill.name!r} took {node.last_act_s:.3f} s for one action (watchdog {wd} s)"
                )

    def filter(self, cmd: list[float]) -> Action:
        """The safe action for ``cmd`` (the arbiter's merge: plain floats); ``WatchdogTrip`` instead
        when the stall guard has stopped the robot meanwhile (it is never commanded again in this run)."""
        action = self.safety.filter_values(cmd)
        guard = self._guard
        if guard is not None and guard.tripped is not None:
            raise WatchdogTrip(guard.tripped)
        return action

    @property
    def clamped_steps(self) -> int:
        """Steps the safety filter changed, over this supervisor's life."""
        return self.safety.clamped_steps
