"""``TeleopSession``: one operator, two leader arms and two pedals driving a ``Robot`` at 50 Hz.

A session records episodes. Each begins with the ALOHA start-up gesture (the followers glide to
the start pose, then the session waits until the operator closes both leader grippers); then
every step it observes the robot, reads the leaders and pedals, maps them to an ``Action``,
records (observation, action), acts, and takes the operator's subtask marks (a key, the pedal
button, or a simulated device's marks). The robot is stopped on every exit path: a clean end,
the operator's stop, an exception, Ctrl-C.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hardware.episodes import Compress, EpisodeWriter
from hardware.interface import DT, START_ARM_QPOS, Action, Observation, Robot
from hardware.teleop.devices import LeaderDevice, ObservationDriven, PedalDevice
from hardware.teleop.mapping import JointMapping, PedalMapping, leader_gripper_normalised

log = logging.getLogger(__name__)

MarkSource = Callable[[], "str | bool | None"]
"""Polled once per step: a subtask name to mark, True to mark the next expected name, or None/False."""


class StartupTimeout(TimeoutError):
    """The operator did not close both leader grippers in time."""


@dataclass
class SessionResult:
    """One recorded episode."""

    path: Path | None
    steps: int
    marks: list[tuple[str, int]]
    mean_rate_hz: float
    stopped_by: str
    """'finished' (the device says the task is done), 'operator', 'max_steps' or 'error'."""
    overruns: int = 0
    """Steps that took longer than the period (real time only)."""
    extra: dict[str, object] = field(default_factory=dict)


class TeleopSession:
    """Runs the teleoperation loop. ``realtime=False`` steps as fast as the robot allows (simulation)."""

    def __init__(
        self,
        robot: Robot,
        leader: LeaderDevice,
        pedals: PedalDevice | None,
        out_dir: str | os.PathLike[str],
        task: str,
        instruction: str = "",
        subtask_names: list[str] | None = None,
        marks: list[MarkSource] | None = None,
        should_stop: Callable[[], bool] | None = None,
        mapping: JointMapping | None = None,
        pedal_mapping: PedalMapping | None = None,
        realtime: bool = True,
        rate_hz: float = 1.0 / DT,
        compress: Compress = "none",
        start_steps: int = 50,
        grip_closed_below: float = 0.2,
        startup_timeout_s: float = 120.0,
    ) -> None:
        self.robot = robot
        self.leader = leader
        self.pedals = pedals
        self.out_dir = Path(out_dir)
        self.task = task
        self.instruction = instruction
        self.subtask_names = list(subtask_names or [])
        self.marks = list(marks or [])
        self.should_stop = should_stop
        self.mapping = mapping or JointMapping(spec=robot.spec)
        self.pedal_mapping = pedal_mapping or PedalMapping.default()
        self.realtime = realtime
        self.period = 1.0 / rate_hz
        self.compress: Compress = compress
        self.start_steps = start_steps
        self.grip_closed_below = grip_closed_below
        self.startup_timeout_s = startup_timeout_s
        self._button_was = False

    # start-up ------------------------------------------------------------------------------

    def _tick(self, deadline: float) -> float:
        """In real time, sleep until ``deadline``; returns the deadline the next period counts from
        (now, if the loop fell more than a period behind: no burst of catch-up steps)."""
        if not self.realtime:
            return deadline
        now = time.monotonic()
        if deadline > now:
            time.sleep(deadline - now)
            return deadline
        return now if now - deadline > self.period else deadline

    def move_to_start(self) -> None:
        """Glide the followers from where they are to the start pose over ``start_steps`` steps."""
        q0 = self.robot.observe().qpos
        goal = np.concatenate([START_ARM_QPOS, START_ARM_QPOS])
        next_t = time.monotonic()
        for k in range(1, self.start_steps + 1):
            a = k / self.start_steps
            self.robot.act(Action(qpos=(1 - a) * q0 + a * goal))
            next_t = self._tick(next_t + self.period)

    def wait_for_start_gesture(self) -> None:
        """Block until both leader grippers are closed (normalised below ``grip_closed_below``)."""
        deadline = time.monotonic() + self.startup_timeout_s
        next_t = time.monotonic()
        while True:
            j = self.leader.read().joints
            g = [leader_gripper_normalised(float(j[0, 6])), leader_gripper_normalised(float(j[1, 6]))]
            if max(g) < self.grip_closed_below:
                log.info("start gesture seen: both leader grippers closed")
                return
            if time.monotonic() > deadline:
                raise StartupTimeout(
                    f"both leader grippers must be closed to start (normalised < {self.grip_closed_below}); "
                    f"they read {g[0]:.2f} and {g[1]:.2f} for {self.startup_timeout_s} s"
                )
            next_t = self._tick(next_t + self.period)

    def calibrate_pedals(self) -> None:
        """Take the pedals' current pitch as neutral (the operator's feet at rest)."""
        if self.pedals is None:
            return
        r = self.pedals.read()
        self.pedal_mapping.calibrate(r.left_pitch or 0.0, r.right_pitch or 0.0)

    # one step ------------------------------------------------------------------------------

    def _action(self) -> Action:
        qpos = self.mapping.to_follower(self.leader.read().joints)
        spec = self.robot.spec
        base = np.zeros(spec.base_dim)
        if self.pedals is not None:
            p = self.pedals.read()
            base = self.pedal_mapping.update(p.left_pitch, p.right_pitch, p.left_age_s, p.right_age_s, self.period)
            if p.button and not self._button_was:
                self._pending_button = True
            self._button_was = p.button
        return Action(qpos=qpos, base_vel=base, spec=spec)

    def _poll_marks(self, writer: EpisodeWriter) -> None:
        names: list[str | bool] = []
        if self._pending_button:
            names.append(True)
            self._pending_button = False
        for source in self.marks:
            got = source()
            if got:
                names.append(got)
        for got in names:
            if len(writer) == 0 or (writer.marks and writer.marks[-1][1] == len(writer) - 1):
                log.info("ignored a subtask mark with no steps since the last one")
                continue
            if isinstance(got, str):
                name = got
            else:
                k = len(writer.marks)
                name = self.subtask_names[k] if k < len(self.subtask_names) else f"subtask_{k}"
            writer.mark_subtask_end(name)
            log.info("subtask %r ends at step %d", name, len(writer) - 1)

    # the episode ---------------------------------------------------------------------------

    def record_episode(self, max_steps: int = 3000, startup: bool = True) -> SessionResult:
        """Start-up gesture, then record one episode until finished / stopped / ``max_steps``."""
        self._pending_button = False
        self._button_was = False
        writer: EpisodeWriter | None = None
        stopped_by = "error"
        overruns = 0
        try:
            if startup:
                self.move_to_start()
                self.wait_for_start_gesture()
            self.calibrate_pedals()
            writer = EpisodeWriter(
                self.out_dir,
                task=self.task,
                instruction=self.instruction,
                fps=1.0 / self.period,
                spec=self.robot.spec,
                compress=self.compress,
            )
            next_t = time.monotonic()
            while True:
                obs: Observation = self.robot.observe()
                if isinstance(self.leader, ObservationDriven):
                    self.leader.feed(obs)
                action = self._action()
                self._poll_marks(writer)
                if getattr(self.leader, "finished", False):
                    stopped_by = "finished"
                    break
                if self.should_stop is not None and self.should_stop():
                    stopped_by = "operator"
                    break
                if len(writer) >= max_steps:
                    stopped_by = "max_steps"
                    break
                writer.add(obs, action)
                self.robot.act(action)
                if self.realtime:
                    if time.monotonic() > next_t + self.period:
                        overruns += 1
                    next_t = self._tick(next_t + self.period)
            self.robot.stop()
            if len(writer) == 0:
                writer.discard()
                return SessionResult(None, 0, [], 0.0, stopped_by, overruns)
            marks = writer.marks
            steps = len(writer)
            path = writer.close()
            from hardware.episodes import EpisodeReader

            with EpisodeReader(path) as r:
                rate = float(r.meta["mean_rate_hz"])
            return SessionResult(path, steps, marks, rate, stopped_by, overruns)
        except BaseException:
            if writer is not None:
                writer.keep_partial()
            raise
        finally:
            self.robot.stop()

    def run(self, episodes: int = 1, max_steps: int = 3000) -> list[SessionResult]:
        """Connect the devices, record ``episodes`` episodes, always stop and release everything."""
        results = []
        self.leader.connect()
        try:
            if self.pedals is not None:
                self.pedals.connect()
            for _ in range(episodes):
                results.append(self.record_episode(max_steps=max_steps))
        finally:
            self.robot.stop()
            for dev in (self.pedals, self.leader):
                if dev is not None:
                    try:
                        dev.disconnect()
                    except Exception:  # release the rest
                        log.exception("disconnecting %s", dev)
        return results
