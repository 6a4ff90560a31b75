"""Teleoperation input devices: leader arms and foot pedals, real or simulated.

``LeaderDevice`` gives both leader arms' joint angles (the gripper as its joint angle, as the
leader servos report it); ``PedalDevice`` gives both pedal pitches with their ages and the mark
button. ``SimLeader`` is the simulated cockpit (a ``LeaderDevice``, with ``pedal_device()`` for
the pedals), driven by a task's scripted expert: every step it turns the expert's action into
the leader readings and pedal pitches that would have produced it
(through the inverse mappings), so the whole ``TeleopSession`` runs, and is tested, in simulation.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hardware.interface import START_ARM_QPOS, FloatArray, Observation
from hardware.teleop.mapping import JointMapping, PedalMapping, leader_gripper_joint, pitch_from_quat

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LeaderReading:
    joints: FloatArray
    """(2, 7) left then right: six joint angles (rad) and the gripper joint angle (rad)."""
    t: float


@dataclass(frozen=True)
class PedalReading:
    left_pitch: float | None
    right_pitch: float | None
    left_age_s: float
    right_age_s: float
    button: bool = False
    """The mark button (pressed now)."""


@runtime_checkable
class LeaderDevice(Protocol):
    def connect(self) -> None: ...

    def read(self) -> LeaderReading: ...

    def disconnect(self) -> None: ...


@runtime_checkable
class PedalDevice(Protocol):
    def connect(self) -> None: ...

    def read(self) -> PedalReading: ...

    def disconnect(self) -> None: ...


@runtime_checkable
class ObservationDriven(Protocol):
    """A simulated device that must see each observation before it is read."""

    def feed(self, obs: Observation) -> None: ...


class SimLeader:
    """Leader arms (a ``LeaderDevice``) and pedals (``pedal_device()``) played by a scripted expert.

    Before the first ``feed`` it performs the ALOHA start-up gesture: it holds the start pose with
    the grippers open for ``gesture_reads`` reads, then closes both grippers. After that every
    ``feed(obs)`` runs the expert one step (switching subtask controllers on each subtask's
    ``done``, as the expert rollout does); ``poll_mark`` names a subtask that just ended and
    ``finished`` turns true once the task has succeeded.
    """

    def __init__(
        self,
        task: Any,
        mapping: JointMapping | None = None,
        pedals: PedalMapping | None = None,
        gesture_reads: int = 3,
    ) -> None:
        self.task = task
        self.mapping = mapping or JointMapping()
        self.pedals = pedals or PedalMapping.default()
        self.gesture_reads = gesture_reads
        self._subtasks = task.subtasks()
        self._controllers = task.controllers()
        missing = [s.name for s in self._subtasks if s.name not in self._controllers]
        if missing:
            raise ValueError(f"task {task.name!r} has no expert controller for subtask(s) {missing}")
        self._idx = 0
        self._steps_in_subtask = 0
        self._started = False
        self._reads = 0
        self._joints = np.stack([START_ARM_QPOS, START_ARM_QPOS]).copy()
        self._joints[:, 6] = leader_gripper_joint(1.0)
        self._pitch = (0.0, 0.0)
        self._t = 0.0
        self._marks: list[str] = []
        self.finished = False
        self.success = False

    def connect(self) -> None:
        """Nothing to open: the expert lives in this process."""

    def disconnect(self) -> None:
        """Nothing to close."""

    @property
    def active(self) -> str | None:
        return self._subtasks[self._idx].name if self._idx < len(self._subtasks) else None

    def feed(self, obs: Observation) -> None:
        state = obs.sim
        if state is None:
            raise ValueError("SimLeader needs simulated observations (obs.sim is None)")
        if not self._started:
            self._started = True
            self._controllers[self._subtasks[0].name].reset()
        self._t = obs.t
        while self._idx < len(self._subtasks) and self._subtasks[self._idx].done(state):
            if self._steps_in_subtask > 0:
                self._marks.append(self._subtasks[self._idx].name)
            self._idx += 1
            self._steps_in_subtask = 0
            if self._idx < len(self._subtasks):
                self._controllers[self._subtasks[self._idx].name].reset()
        if self.task.success(state):
            self.finished = self.success = True
            if self._steps_in_subtask > 0 and self._idx < len(self._subtasks):
                self._marks.append(self._subtasks[self._idx].name)
                self._steps_in_subtask = 0
            return
        name = self._subtasks[min(self._idx, len(self._subtasks) - 1)].name
        action = self._controllers[name].act(obs)
        self._steps_in_subtask += 1
        self._joints = self.mapping.to_leader(action.qpos)
        self._pitch = self.pedals.pitches_for(action.base_vel)

    def read(self) -> LeaderReading:
        if not self._started:
            self._reads += 1
            if self._reads > self.gesture_reads:
                self._joints[:, 6] = leader_gripper_joint(0.0)  # both grippers closed: "start"
        return LeaderReading(self._joints.copy(), self._t)

    def read_pedals(self) -> PedalReading:
        return PedalReading(self._pitch[0], self._pitch[1], 0.0, 0.0, False)

    def poll_mark(self) -> str | None:
        return self._marks.pop(0) if self._marks else None

    def pedal_device(self) -> SimPedals:
        return SimPedals(self)


class SimPedals:
    """The pedal half of a ``SimLeader`` as a ``PedalDevice``."""

    def __init__(self, cockpit: SimLeader) -> None:
        self.cockpit = cockpit

    def connect(self) -> None:
        """Nothing to open."""

    def read(self) -> PedalReading:
        return self.cockpit.read_pedals()

    def disconnect(self) -> None:
        """Nothing to close."""


class RealLeaders:
    """Both WidowX-250 leader arms as a ``LeaderDevice``."""

    def __init__(self, left: Any, right: Any) -> None:
        self.left = left
        self.right = right

    def connect(self) -> None:
        self.left.connect()
        try:
            self.right.connect()
        except Exception:
            self.left.disconnect()
            raise

    def read(self) -> LeaderReading:
        a, b = self.left.read(), self.right.read()
        return LeaderReading(np.stack([a.qpos, b.qpos]), max(a.t, b.t))

    def disconnect(self) -> None:
        for arm in (self.left, self.right):
            try:
                arm.disconnect()
            except Exception:  # release both
                log.exception("disconnecting a leader arm")


class ImuPedals:
    """Two pedal IMUs (anything with ``connect/latest/disconnect`` giving ``ImuSample``) as a ``PedalDevice``.

    ``button`` is an optional callable (a foot switch, a key) read as the mark button.
    """

    def __init__(self, left: Any, right: Any, button: Any = None) -> None:
        self.left = left
        self.right = right
        self.button = button

    def connect(self) -> None:
        self.left.connect()
        try:
            self.right.connect()
        except Exception:
            self.left.disconnect()
            raise

    def read(self) -> PedalReading:
        now = time.monotonic()
        a, b = self.left.latest(), self.right.latest()
        lp = pitch_from_quat(a.quat) if math.isfinite(a.t) else None
        rp = pitch_from_quat(b.quat) if math.isfinite(b.t) else None
        pressed = bool(self.button()) if self.button is not None else False
        return PedalReading(lp, rp, now - a.t, now - b.t, pressed)

    def disconnect(self) -> None:
        for imu in (self.left, self.right):
            try:
                imu.disconnect()
            except Exception:  # release both
                log.exception("disconnecting a pedal IMU")
