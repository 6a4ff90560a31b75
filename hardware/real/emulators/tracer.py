"""An emulated AgileX Tracer on a python-can bus (``virtual`` for tests, or a vcan/can interface).

It answers 0x421 (control mode) and 0x111 (motion command), emits 0x211 (system state), 0x221
(motion state) and 0x311 (wheel odometry) every 20 ms, drives as a differential base, stops by
itself when no command has come for 500 ms, and can be put in e-stop or exception state, be
power-cycled (back in standby, wheel counters at zero) or be taken over by the RC transmitter
(standby while the transmitter has control; CAN mode requests are ignored until it lets go).
Every motion command it receives is logged with its own monotonic receive time, so tests can
measure what the base was told and when.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from typing import Any, NamedTuple

from hardware.real import tracer_frames as tf

log = logging.getLogger(__name__)


class ReceivedCommand(NamedTuple):
    """One 0x111 frame as the emulated base received it."""

    t: float
    """time.monotonic() when the base handled it"""
    v: float
    omega: float


class TracerEmulator:
    """The base side of the CAN conversation, run in a background thread."""

    def __init__(
        self,
        channel: str = "tracer",
        interface: str = "virtual",
        track: float = 0.5,
        max_linear: float = 1.8,
        max_angular: float = 1.0,
        command_timeout_s: float = 0.5,
        period_s: float = 0.02,
    ) -> None:
        self.channel = channel
        self.interface = interface
        self.track = track
        self.max_linear = max_linear
        self.max_angular = max_angular
        self.command_timeout_s = command_timeout_s
        self.period_s = period_s
        self.lock = threading.Lock()
        self.mode = tf.MODE_STANDBY
        self.vehicle_state = tf.STATE_NORMAL
        self.error_code = 0
        self.battery_v = 26.4
        self.cmd = (0.0, 0.0)
        self.last_cmd_t = -math.inf
        self.v = 0.0
        self.omega = 0.0
        self.left_m = 0.0
        self.right_m = 0.0
        self.commands_received = 0
        self.command_log: deque[ReceivedCommand] = deque(maxlen=5000)
        """The latest motion commands received, oldest first, with their receive times."""
        self.rc_control = False
        """True while the RC transmitter has control: the base is in standby and ignores 0x421."""
        self.timed_out = False
        """True while the base has stopped itself for lack of commands."""
        self.timed_out_at: float | None = None
        """Monotonic time at which the base last stopped itself for lack of commands (while moving)."""
        self.silent = False
        """When set, the base neither answers nor emits (a base that was switched off)."""
        self._counter = 0
        self._bus: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> TracerEmulator:
        import can

        self._bus = can.Bus(interface=self.interface, channel=self.channel, receive_own_messages=False)
        self._thread = threading.Thread(target=self._run, name=f"tracer-emulator {self.channel}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def __enter__(self) -> TracerEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_estop(self, on: bool) -> None:
        with self.lock:
            self.vehicle_state = tf.STATE_ESTOP if on else tf.STATE_NORMAL

    def set_exception(self, error_code: int) -> None:
        with self.lock:
            self.vehicle_state = tf.STATE_EXCEPTION
            self.error_code = error_code

    def power_cycle(self) -> None:
        """The base was switched off and on: standby mode, no command, wheel counters back at zero."""
        with self.lock:
            self.mode = tf.MODE_STANDBY
            self.cmd, self.last_cmd_t = (0.0, 0.0), -math.inf
            self.v = self.omega = 0.0
            self.left_m = self.right_m = 0.0
            self.vehicle_state, self.error_code = tf.STATE_NORMAL, 0

    def set_rc_control(self, on: bool) -> None:
        """The RC transmitter takes control (the base drops to standby) or lets go (it stays in standby)."""
        with self.lock:
            self.rc_control = on
            if on:
                self.mode = tf.MODE_STANDBY

    def commands_since(self, t: float) -> list[ReceivedCommand]:
        """Motion commands received at or after monotonic time ``t``."""
        with self.lock:
            return [c for c in self.command_log if c.t >= t]

    def _handle(self, arbitration_id: int, data: bytes) -> None:
        with self.lock:
            now = time.monotonic()
            if arbitration_id == tf.ID_CONTROL_MODE and data:
                if not self.rc_control:
                    self.mode = data[0]
            elif arbitration_id == tf.ID_MOTION_COMMAND and len(data) >= 4:
                self.cmd = tf.decode_motion(data)
                self.last_cmd_t = now
                self.commands_received += 1
                self.command_log.append(ReceivedCommand(now, *self.cmd))
            elif arbitration_id == tf.ID_ERROR_CLEAR and self.vehicle_state == tf.STATE_EXCEPTION:
                self.vehicle_state, self.error_code = tf.STATE_NORMAL, 0

    def _advance(self, dt: float) -> None:
        with self.lock:
            now = time.monotonic()
            fresh = now - self.last_cmd_t <= self.command_timeout_s
            if not fresh and not self.timed_out and (self.v or self.omega):
                self.timed_out_at = now
            self.timed_out = not fresh
            if self.mode == tf.MODE_CAN and self.vehicle_state == tf.STATE_NORMAL and fresh:
                v, w = self.cmd
                self.v = max(-self.max_linear, min(self.max_linear, v))
                self.omega = max(-self.max_angular, min(self.max_angular, w))
            else:
                self.v = self.omega = 0.0
            self.left_m += (self.v - self.omega * self.track / 2.0) * dt
            self.right_m += (self.v + self.omega * self.track / 2.0) * dt

    def _emit(self) -> None:
        import can

        with self.lock:
            self._counter = (self._counter + 1) & 0xFF
            frames = [
                (
                    tf.ID_SYSTEM_STATE,
                    tf.SystemState(
                        self.vehicle_state, self.mode, self.battery_v, self.error_code, self._counter
                    ).encode(),
                ),
                (tf.ID_MOTION_STATE, tf.encode_motion(self.v, self.omega)),
                (tf.ID_ODOMETRY, tf.encode_odometry(round(self.left_m * 1000), round(self.right_m * 1000))),
            ]
        for arbitration_id, data in frames:
            self._bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def _run(self) -> None:
        last = time.monotonic()
        next_emit = last
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=max(0.0, min(self.period_s, next_emit - time.monotonic())))
            if msg is not None and not self.silent:
                self._handle(msg.arbitration_id, bytes(msg.data))
            now = time.monotonic()
            if now >= next_emit:
                self._advance(now - last)
                last = now
                next_emit += self.period_s
                if now - next_emit > self.period_s:
                    next_emit = now + self.period_s
                if not self.silent:
                    self._emit()
