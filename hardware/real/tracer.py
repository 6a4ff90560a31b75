"""The AgileX Tracer base on python-can: CAN command mode, motion commands, state and odometry.

Only the control loop moves the base: each ``set_velocity`` sends one 0x111 frame at once, and
nothing re-sends it. A background thread parses 0x211 (system state), 0x221 (measured motion)
and 0x311 (wheel odometry) as they arrive and is the driver's own watchdog: when the loop has
been silent for more than ``command_timeout_s`` (100 ms by default, five missed 50 Hz cycles),
when the base reports an e-stop or an exception, when it leaves CAN command mode, or when its
state frames stop, it commands zero, and keeps streaming zero every 20 ms while that lasts (zero
is the safe direction; if this process dies the stream stops and the base's own 500 ms command
timeout stops it). A loop that wants the base to keep moving must keep commanding it (at 50 Hz;
anything slower than 10 Hz is treated as silence).

Errors surface on the next ``set_velocity`` (and ``check()``): :class:`TracerEStopError`,
:class:`TracerStandbyError` (the base dropped to standby after a power cycle, or the RC
transmitter took over) and :class:`TracerError` for the rest. An e-stop clears itself when the
base reports normal again; standby does not: the driver never assumes command mode, and only
``enable_command_mode()`` (an explicit decision by the caller) asks for it again.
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

ODOMETRY_JUMP_M = 1.0
"""A wheel-distance change larger than this between two 0x311 frames is a counter reset (a power cycle), not motion."""


class TracerError(RuntimeError):
    """A Tracer failure: no answer, a bus error, stale state, a base exception."""


class TracerEStopError(TracerError):
    """The base reports its emergency stop: it will not move until the e-stop is released."""


class TracerStandbyError(TracerError):
    """The base left CAN command mode (power-cycled, or the RC transmitter took over); it ignores commands.

    It stays until ``TracerBase.enable_command_mode()`` (or a reconnect) succeeds.
    """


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

    @property
    def standby(self) -> bool:
        """The base reports a control mode other than CAN command mode (it will not take commands)."""
        return self.control_mode != tf.MODE_CAN


class TracerBase:
    """Tracer over CAN. ``connect()`` enables CAN command mode and starts the receive/watchdog thread."""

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
        command_timeout_s: float = 0.1,
    ) -> None:
        self.channel = channel
        self.interface = interface
        self.max_linear = max_linear
        self.max_angular = max_angular
        self.track = track
        self.period = 1.0 / rate_hz
        self.state_timeout_s = state_timeout_s
        self.connect_timeout_s = connect_timeout_s
        self.command_timeout_s = command_timeout_s
        """Silence of the control loop after which the driver commands zero itself."""
        self._bus: Any = None
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        """Held around every motion frame, so a fresh command and a watchdog zero never interleave."""
        self._cmd = (0.0, 0.0)
        self._cmd_t = -math.inf
        self._error: TracerError | None = None
        self._stop_evt = threading.Event()
        self._thread: threading.Thread | None = None
        self._armed = False
        """True once CAN command mode was confirmed: from then on a report of any other mode is a fault."""
        self._v = 0.0
        self._omega = 0.0
        self._sys: tf.SystemState | None = None
        self._sys_t = 0.0
        self._odo_last: tuple[int, int] | None = None
        self._pose = np.zeros(3)
        self.sent = 0
        self.silence_stops = 0
        """How many times the watchdog zeroed a command because the loop went silent."""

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
        with self._lock:
            self._error = None
            self._cmd, self._cmd_t = (0.0, 0.0), -math.inf
            self._armed = False
            self._sys, self._sys_t = None, 0.0  # a reconnect must see the base's mode afresh
        self._send(tf.ID_CONTROL_MODE, bytes([tf.MODE_CAN]))
        deadline = time.monotonic() + self.connect_timeout_s
        while time.monotonic() < deadline:
            self._receive(timeout=0.02)
            if self._sys is not None and self._sys.control_mode == tf.MODE_CAN:
                break
            if self._sys is not None:
                self._send(tf.ID_CONTROL_MODE, bytes([tf.MODE_CAN]))
        else:
            mode = self._sys.control_mode if self._sys is not None else None
            self._bus.shutdown()
            self._bus = None
            if mode is not None:
                raise TracerStandbyError(
                    f"the Tracer on CAN channel {self.channel!r} stays in control mode {mode} "
                    f"({tf.CONTROL_MODES.get(mode, 'unknown')}) and does not enter CAN command mode: hand control "
                    "back from the RC transmitter (mode switch to CAN) and connect again"
                )
            raise TracerError(
                f"no Tracer answered on CAN channel {self.channel!r} within {self.connect_timeout_s} s "
                "(expected a 0x211 state frame in CAN command mode): check the base is on and the CAN wiring"
            )
        with self._lock:
            self._armed = True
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
        with self._lock:
            self._armed = False
        if self._bus is not None:
            try:
                self._send(tf.ID_MOTION_COMMAND, tf.encode_motion(0.0, 0.0))
                self._send(tf.ID_CONTROL_MODE, bytes([tf.MODE_STANDBY]))
            except TracerError:
                log.warning("could not put the Tracer back in standby")
            self._bus.shutdown()
            self._bus = None

    def enable_command_mode(self, timeout_s: float | None = None) -> None:
        """Ask the base for CAN command mode again after it dropped to standby, and clear the standby fault.

        The command stays zero: the base moves again only on the loop's next ``set_velocity``. Raises
        :class:`TracerStandbyError` if the base does not report CAN command mode within ``timeout_s``
        (the RC transmitter still has control, for example).
        """
        if self._bus is None:
            raise TracerError("the Tracer is not connected; call connect() first")
        timeout = self.connect_timeout_s if timeout_s is None else timeout_s
        with self._lock:
            self._cmd = (0.0, 0.0)
        t_req = time.monotonic()
        deadline = t_req + timeout
        next_req = t_req
        while True:
            now = time.monotonic()
            with self._lock:
                s, s_t = self._sys, self._sys_t
                if s is not None and s_t > t_req and s.control_mode == tf.MODE_CAN:
                    if isinstance(self._error, TracerStandbyError):
                        self._error = None
                    break
            if now > deadline:  # checked before sending: no request may outlive the refusal
                mode = s.control_mode if s is not None else -1
                raise TracerStandbyError(
                    f"the Tracer on {self.channel!r} did not return to CAN command mode within {timeout} s "
                    f"(it reports control mode {mode}, {tf.CONTROL_MODES.get(mode, 'unknown')}): put the RC "
                    "transmitter's mode switch back to CAN (or turn the transmitter off) and try again"
                )
            if now >= next_req:
                self._send(tf.ID_CONTROL_MODE, bytes([tf.MODE_CAN]))
                next_req = now + 0.1
            time.sleep(0.01)
        log.info("Tracer on %s is back in CAN command mode; the command stays zero until the next one", self.channel)

    # commands ------------------------------------------------------------------------------

    def check(self) -> None:
        """Raise the pending error, if any (an e-stop, standby, a lost base, a bus failure)."""
        with self._lock:
            err = self._error
        if err is not None:
            raise err

    @property
    def fault(self) -> TracerError | None:
        """The pending error (what the next ``set_velocity`` would raise), or None."""
        with self._lock:
            return self._error

    def set_velocity(self, v: float, omega: float) -> tuple[float, float]:
        """Command (v m/s, omega rad/s), clamped to the limits, and send it now; returns what was sent.

        The command holds for ``command_timeout_s`` only: call this every control cycle.
        """
        if self._bus is None:
            raise TracerError("the Tracer is not connected; call connect() first")
        if not (math.isfinite(v) and math.isfinite(omega)):
            self.stop()
            raise TracerError(f"refusing a non-finite base command ({v}, {omega})")
        cmd = (max(-self.max_linear, min(self.max_linear, v)), max(-self.max_angular, min(self.max_angular, omega)))
        with self._send_lock:
            self.check()  # under the send lock: a fault found by the thread meanwhile is zeroed after this frame
            with self._lock:
                self._cmd, self._cmd_t = cmd, time.monotonic()
            try:
                self._send(tf.ID_MOTION_COMMAND, tf.encode_motion(*cmd))
            except TracerError as exc:
                self._fail(_BusError(str(exc)))
                raise
        return cmd

    def stop(self) -> None:
        """Zero the command at once (and send a zero frame now); never raises."""
        with self._lock:
            self._cmd = (0.0, 0.0)
        if self._bus is not None:
            try:
                with self._send_lock:
                    self._send(tf.ID_MOTION_COMMAND, tf.encode_motion(0.0, 0.0))
            except Exception:  # stop paths must not raise
                log.exception("could not send the zero command to the Tracer")

    @property
    def command(self) -> tuple[float, float]:
        """What the base is being commanded now: the loop's last command while fresh, else zero."""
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

    def _fail(self, err: TracerError, level: int = logging.ERROR) -> None:
        with self._lock:
            first = self._error is None or type(self._error) is not type(err)
            self._error = err
            self._cmd = (0.0, 0.0)
        if first:
            log.log(level, "%s", err)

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
                armed = self._armed
            if s.vehicle_state == tf.STATE_ESTOP:
                self._fail(TracerEStopError(f"the Tracer on {self.channel!r} is in emergency stop; release the e-stop"))
            elif s.vehicle_state == tf.STATE_EXCEPTION:
                self._fail(
                    TracerError(
                        f"the Tracer on {self.channel!r} reports an exception (error code 0x{s.error_code:04x})"
                    )
                )
            elif armed and s.control_mode != tf.MODE_CAN:
                if not isinstance(err, TracerStandbyError):
                    self._fail(
                        TracerStandbyError(
                            f"the Tracer on {self.channel!r} dropped out of CAN command mode (it reports control "
                            f"mode {s.control_mode}, {tf.CONTROL_MODES.get(s.control_mode, 'unknown')}): it was "
                            "power-cycled or the RC transmitter took over, and it ignores CAN commands. Once it is "
                            "safe, call enable_command_mode() (RealRobot.clear_fault()) to take control again"
                        ),
                        level=logging.WARNING,
                    )
                    if s.control_mode == tf.MODE_STANDBY:
                        with self._lock:
                            self._odo_last = None  # a power cycle restarts the wheel counters
            elif err is not None and not isinstance(err, _BusError | TracerStandbyError):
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
                    if max(abs(dl), abs(dr)) > ODOMETRY_JUMP_M:
                        log.warning(
                            "Tracer on %s: wheel counters jumped by (%.2f, %.2f) m; taken as a counter reset",
                            self.channel,
                            dl,
                            dr,
                        )
                    else:
                        d, dth = (dl + dr) / 2.0, (dr - dl) / self.track
                        th = self._pose[2]
                        self._pose += [d * math.cos(th + dth / 2.0), d * math.sin(th + dth / 2.0), dth]
                self._odo_last = (left, right)

    def _loop(self) -> None:
        next_zero = time.monotonic()
        while not self._stop_evt.is_set():
            try:
                with self._lock:
                    silence_at = self._cmd_t + self.command_timeout_s
                    zeroing = self._error is not None or time.monotonic() > silence_at
                wake = next_zero if zeroing else min(next_zero, silence_at + 0.001)
                self._receive(timeout=max(0.0, min(self.period, wake - time.monotonic())))
                if time.monotonic() - self._sys_t > self.state_timeout_s:
                    self._fail(
                        TracerError(f"no state from the Tracer on {self.channel!r} for {self.state_timeout_s} s")
                    )
                with self._send_lock:
                    now = time.monotonic()
                    with self._lock:
                        silent = now - self._cmd_t > self.command_timeout_s
                        zeroing = self._error is not None or silent
                        dropped = silent and self._cmd != (0.0, 0.0)
                        if zeroing:
                            self._cmd = (0.0, 0.0)
                    if dropped:
                        self.silence_stops += 1
                        log.warning(
                            "no base command from the control loop for %.0f ms on %s: commanding zero",
                            (now - self._cmd_t) * 1000.0,
                            self.channel,
                        )
                    if zeroing and (dropped or now >= next_zero):
                        self._send(tf.ID_MOTION_COMMAND, tf.encode_motion(0.0, 0.0))
                        next_zero = now + self.period
            except TracerError as exc:
                self._fail(_BusError(str(exc)))
                self._stop_evt.wait(self.period)
            except Exception as exc:  # a dying bus must zero the command, not kill the thread silently
                self._fail(_BusError(f"CAN failure on {self.channel!r}: {exc}"))
                self._stop_evt.wait(self.period)


class _BusError(TracerError):
    """The CAN bus itself failed; it stays until reconnect."""
