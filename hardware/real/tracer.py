"""The AgileX Tracer base on python-can: CAN command mode, a 50 Hz command stream, state and odometry.

A background thread sends 0x111 every 20 ms with the latest command (the base stops itself when
commands stop for 500 ms, so the stream is the keep-alive) and parses 0x211 (system state),
0x221 (measured motion) and 0x311 (wheel odometry) as they arrive. Commands are clamped to the
configured limits. On ``stop``, on any error and while the base reports an e-stop, the stream
sends zero velocity; the error surfaces on the next ``set_velocity``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from hardware.interface import FloatArray
from hardware.real import tracer_frames as tf

log = logging.getLogger(__name__)


class TracerError(RuntimeError):
    """A Tracer failure: no answer, a bus error, stale state, a base exception."""


class TracerEStopError(TracerError):
    """The base reports its emergency stop: it will not move until the e-stop is released."""


@dataclass(frozen=True)
class BaseState:
    """The latest base reading."""

    v: float
    omega: float
    pose: FloatArray
    """(x, y, theta) from wheel odometry since connect."""
    vehicle_state: int
    control_mode: int
    battery_v: float
    error_code: int
    t: float
    """monotonic time of the last system-state frame"""

    @property
    def estop(self) -> bool:
        return self.vehicle_state == tf.STATE_ESTOP


class TracerBase:
    """Tracer over CAN. ``connect()`` enables CAN command mode and starts the stream thread."""

    def __init__(
        self,
        channel: str = "can0",
        interface: str = "socketcan",
        max_linear: float = 0.5,
        max_angular: float = 1.0,
        track: float = 0.5,
        rate_hz: float = 50.0,
        state_timeout_s: float = 0.5,
        connect_timeout_s: float = 1.0,
    ) -> None:
        self.channel = channel
        self.interface = interface
        self.max_linear = max_linear
        self.max_angular = max_angular
        self.track = track
        self.period = 1.0 / rate_hz
        self.state_timeout_s = state_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self._bus: Any = None
        self._lock = threading.Lock()
        self._cmd = (0.0, 0.0)
        self._error: TracerError | None = None
        self._stop_evt = threading.Event()
        self._thread: threading.Thread | None = None
        self._v = 0.0
        self._omega = 0.0
        self._sys: tf.SystemState | None = None
        self._sys_t = 0.0
        self._odo_last: tuple[int, int] | None = None
        self._pose = np.zeros(3)
        self.sent = 0

    # lifecycle -----------------------------------------------------------------------------

    def connect(self) -> None:
        import can

        try:
            self._bus = can.Bus(interface=self.interface, channel=self.channel, receive_own_messages=False)
        except Exception as exc:  # python-can raises CanError / OSError subclasses
            raise TracerError(
                f"cannot open CAN channel {self.channel!r} ({self.interface}): {exc}. Bring the interface up "
                f"(ip link set {self.channel} up type can bitrate 500000) or fix the channel in the config"
            ) from exc
        self._send(tf.ID_CONTROL_MODE, bytes([tf.MODE_CAN]))
        deadline = time.monotonic() + self.connect_timeout_s
        while time.monotonic() < deadline:
            self._receive(timeout=0.02)
            if self._sys is not None and self._sys.control_mode == tf.MODE_CAN:
                break
            if self._sys is not None:
                self._send(tf.ID_CONTROL_MODE, bytes([tf.MODE_CAN]))
        else:
            self._bus.shutdown()
            self._bus = None
            raise TracerError(
                f"no Tracer answered on CAN channel {self.channel!r} within {self.connect_timeout_s} s "
                "(expected a 0x211 state frame in CAN command mode): check the base is on and the CAN wiring"
            )
        self._stop_evt.clear()
        self._thread = threading.Thread(target=self._loop, name=f"tracer {self.channel}", daemon=True)
        self._thread.start()
        log.info("Tracer connected on %s", self.channel)

    def disconnect(self) -> None:
        self.stop()
        self._stop_evt.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._bus is not None:
            try:
                self._send(tf.ID_MOTION_COMMAND, tf.encode_motion(0.0, 0.0))
                self._send(tf.ID_CONTROL_MODE, bytes([tf.MODE_STANDBY]))
            except TracerError:
                log.warning("could not put the Tracer back in standby")
            self._bus.shutdown()
            self._bus = None

    # commands ------------------------------------------------------------------------------

    def check(self) -> None:
        """Raise the pending error, if any (an e-stop, a lost base, a bus failure)."""
        with self._lock:
            err = self._error
        if err is not None:
            raise err

    def set_velocity(self, v: float, omega: float) -> tuple[float, float]:
        """Command (v m/s, omega rad/s), clamped to the limits; returns what will be sent."""
        if self._bus is None:
            raise TracerError("the Tracer is not connected; call connect() first")
        if not (math.isfinite(v) and math.isfinite(omega)):
            self.stop()
            raise TracerError(f"refusing a non-finite base command ({v}, {omega})")
        self.check()
        cmd = (max(-self.max_linear, min(self.max_linear, v)), max(-self.max_angular, min(self.max_angular, omega)))
        with self._lock:
            self._cmd = cmd
        return cmd

    def stop(self) -> None:
        """Zero the command at once (and send a zero frame now); never raises."""
        with self._lock:
            self._cmd = (0.0, 0.0)
        if self._bus is not None:
            try:
                self._send(tf.ID_MOTION_COMMAND, tf.encode_motion(0.0, 0.0))
            except Exception:  # stop paths must not raise
                log.exception("could not send the zero command to the Tracer")

    @property
    def command(self) -> tuple[float, float]:
        with self._lock:
            return self._cmd

    def state(self) -> BaseState:
        with self._lock:
            s = self._sys
            return BaseState(
                v=self._v,
                omega=self._omega,
                pose=self._pose.copy(),
                vehicle_state=s.vehicle_state if s else -1,
                control_mode=s.control_mode if s else -1,
                battery_v=s.battery_v if s else float("nan"),
                error_code=s.error_code if s else 0,
                t=self._sys_t,
            )

    # internals -----------------------------------------------------------------------------

    def _send(self, arbitration_id: int, data: bytes) -> None:
        import can

        try:
            self._bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
            self.sent += 1
        except Exception as exc:
            raise TracerError(f"sending CAN frame 0x{arbitration_id:03x} on {self.channel!r} failed: {exc}") from exc

    def _fail(self, err: TracerError) -> None:
        with self._lock:
            first = self._error is None or type(self._error) is not type(err)
            self._error = err
            self._cmd = (0.0, 0.0)
        if first:
            log.error("%s", err)

    def _receive(self, timeout: float) -> None:
        msg = self._bus.recv(timeout=timeout)
        while msg is not None:
            self._parse(msg.arbitration_id, bytes(msg.data))
            msg = self._bus.recv(timeout=0.0)

    def _parse(self, arbitration_id: int, data: bytes) -> None:
        if arbitration_id == tf.ID_SYSTEM_STATE and len(data) >= 8:
            s = tf.SystemState.decode(data)
            with self._lock:
                self._sys = s
                self._sys_t = time.monotonic()
                err = self._error
            if s.vehicle_state == tf.STATE_ESTOP:
                self._fail(TracerEStopError(f"the Tracer on {self.channel!r} is in emergency stop; release the e-stop"))
            elif s.vehicle_state == tf.STATE_EXCEPTION:
                self._fail(
                    TracerError(
                        f"the Tracer on {self.channel!r} reports an exception (error code 0x{s.error_code:04x})"
                    )
                )
            elif err is not None and not isinstance(err, _BusError):
                with self._lock:
                    self._error = None  # the base is normal again; the command stays zero until a new one
                log.info("Tracer on %s is back to normal", self.channel)
        elif arbitration_id == tf.ID_MOTION_STATE and len(data) >= 4:
            v, w = tf.decode_motion(data)
            with self._lock:
                self._v, self._omega = v, w
        elif arbitration_id == tf.ID_ODOMETRY and len(data) >= 8:
            left, right = tf.decode_odometry(data)
            with self._lock:
                if self._odo_last is not None:
                    dl = (left - self._odo_last[0]) / 1000.0
                    dr = (right - self._odo_last[1]) / 1000.0
                    d, dth = (dl + dr) / 2.0, (dr - dl) / self.track
                    th = self._pose[2]
                    self._pose += [d * math.cos(th + dth / 2.0), d * math.sin(th + dth / 2.0), dth]
                self._odo_last = (left, right)

    def _loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop_evt.is_set():
            try:
                self._receive(timeout=0.0)
                if time.monotonic() - self._sys_t > self.state_timeout_s:
                    self._fail(
                        TracerError(f"no state from the Tracer on {self.channel!r} for {self.state_timeout_s} s")
                    )
                v, w = self.command
                self._send(tf.ID_MOTION_COMMAND, tf.encode_motion(v, w))
            except TracerError as exc:
                self._fail(_BusError(str(exc)))
            except Exception as exc:  # a dying bus must zero the command, not kill the thread silently
                self._fail(_BusError(f"CAN failure on {self.channel!r}: {exc}"))
            next_t += self.period
            delay = next_t - time.monotonic()
            if delay < -self.period:
                next_t = time.monotonic()
            else:
                self._stop_evt.wait(max(0.0, delay))


class _BusError(TracerError):
    """The CAN bus itself failed; it stays until reconnect."""
