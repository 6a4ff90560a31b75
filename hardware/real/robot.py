"""``RealRobot``: the Dynamixel arms, the Tracer base, the IMUs and the cameras as one ``Robot``.

Built from a YAML file (``RealRobot.from_config``); nothing touches hardware until ``connect()``,
which opens every device and fails with a message that names the port, channel, source or servo
ID that was wrong, after releasing whatever it had already opened.

When any part fails in ``observe()`` or ``act()`` (a servo lost, a serial port gone, the base in
e-stop or dropped to standby, a stale IMU or camera), the robot stops itself at once (base to zero,
arms hold where they are: the ``stop()`` policy) and latches the fault: the failing call raises the
part's own error, and every later ``act()`` raises :class:`RobotFaultError` until the caller calls
``clear_fault()``. ``observe()`` keeps working while it can, so the caller can look at the robot.
"""

from __future__ import annotations

import logging
import math
import os
import time
from typing import Any, Protocol

import numpy as np

from hardware.interface import (
    CAMERA_NAMES,
    DT,
    JOINT_NAMES,
    Action,
    Observation,
    RobotBase,
    RobotSpec,
)
from hardware.real.arms import ViperX300Follower
from hardware.real.cameras import CaptureFactory, OpenCVCamera
from hardware.real.config import ImuConfig, RealRobotConfig, load_config
from hardware.real.dynamixel import DynamixelBus
from hardware.real.imu import Bno055, Bno055Uart, ImuSample, Wt901Reader
from hardware.real.tracer import TracerBase, TracerStandbyError

log = logging.getLogger(__name__)

VX300S_LOWER = (-3.14158, -1.85005, -1.76278, -3.14158, -1.8675, -3.14158, 0.0)
VX300S_UPPER = (3.14158, 1.25664, 1.6057, 3.14158, 2.23402, 3.14158, 1.0)


class RobotFaultError(RuntimeError):
    """The robot stopped itself after a part failed and refuses to move until ``clear_fault()``."""

    def __init__(self, message: str, cause: BaseException) -> None:
        super().__init__(message)
        self.cause = cause


class Imu(Protocol):
    def connect(self) -> None: ...

    def latest(self) -> ImuSample: ...

    def disconnect(self) -> None: ...


class Bno055Serial:
    """A BNO055 on its own serial port (UART mode), with the ``Imu`` methods."""

    def __init__(self, port: str, baudrate: int = 115200, name: str = "imu") -> None:
        self.port = port
        self.baudrate = baudrate
        self.name = name
        self._serial: Any = None
        self.chip: Bno055 | None = None

    def connect(self) -> None:
        import serial

        try:
            self._serial = serial.Serial(self.port, self.baudrate, timeout=0.05)
        except Exception as exc:  # SerialException / OSError
            raise OSError(f"IMU {self.name!r}: cannot open serial port {self.port!r} ({exc})") from exc
        self.chip = Bno055(Bno055Uart(self._serial), self.name)
        self.chip.connect()

    def latest(self) -> ImuSample:
        if self.chip is None:
            raise OSError(f"IMU {self.name!r} is not connected")
        return self.chip.latest()

    def disconnect(self) -> None:
        if self._serial is not None:
            self._serial.close()
            self._serial = None


def make_imu(cfg: ImuConfig, name: str) -> Imu:
    if cfg.kind == "wt901":
        return Wt901Reader(cfg.port, cfg.baudrate, name=name)
    return Bno055Serial(cfg.port, cfg.baudrate, name=name)


class RealRobot(RobotBase):
    """The physical RoboMatch behind the ``Robot`` interface.

    Fault policy: a failure of any part in ``observe()`` or ``act()`` stops the whole robot (what
    ``stop()`` does: base command zero, both arms hold where they are, torque stays on so nothing
    falls) and latches it in ``fault``. From then on ``act()`` refuses with :class:`RobotFaultError`
    until ``clear_fault()`` succeeds (or a fresh ``connect()``). The latch is deliberate: a loop that
    catches the exception and carries on (a replanning executive, a teleop session, a user script)
    must not drive a robot it can no longer see; a servo that answers again or a released e-stop is
    not proof that the robot is where the loop thinks. ``stop()`` does not clear it, because every
    exit path calls ``stop()`` and that says nothing about the cause being fixed; ``clear_fault()``
    is the explicit acknowledgement, and it checks every part before the robot may move again.
    """

    def __init__(self, config: RealRobotConfig, capture_factory: CaptureFactory | None = None) -> None:
        self.config = config
        step = math.radians(config.max_step_deg)
        self.arms: dict[str, ViperX300Follower] = {
            side: ViperX300Follower(
                DynamixelBus(c.port, c.baudrate, latency_ms=c.latency_ms), name=side, max_step_rad=step
            )
            for side, c in sorted(config.arms.items())
        }
        b = config.base
        self.base: TracerBase | None = (
            TracerBase(
                b.channel,
                b.interface,
                b.max_linear,
                b.max_angular,
                track=b.track,
                connect_timeout_s=b.connect_timeout_s,
            )
            if b is not None
            else None
        )
        self.imus: dict[str, Imu] = {side: make_imu(c, f"{side}_ee") for side, c in config.ee_imus.items()}
        self.cameras = {
            name: OpenCVCamera(c.source, name, config.image_shape, c.fps, capture_factory=capture_factory)
            for name, c in config.cameras.items()
        }
        self._spec = RobotSpec(
            joint_names=JOINT_NAMES,
            joint_lower=VX300S_LOWER * 2,
            joint_upper=VX300S_UPPER * 2,
            camera_names=tuple(n for n in CAMERA_NAMES if n in self.cameras)
            + tuple(n for n in self.cameras if n not in CAMERA_NAMES),
            image_shape=config.image_shape,
            dt=DT,
            max_base_linear=b.max_linear if b else 0.0,
            max_base_angular=b.max_angular if b else 0.0,
        )
        self._connected: list[Any] = []
        self._last_pose = np.zeros(3)
        self._fault: BaseException | None = None
        self.fault_reason: str | None = None
        """What stopped the robot (None while it may move)."""

    @classmethod
    def from_config(cls, path: str | os.PathLike[str], capture_factory: CaptureFactory | None = None) -> RealRobot:
        """Build (not connect) a robot from a YAML file; a malformed file fails here, a wrong device at connect."""
        return cls(load_config(path), capture_factory=capture_factory)

    @property
    def spec(self) -> RobotSpec:
        return self._spec

    def connect(self) -> None:
        """Open every device in turn; on the first failure close the others and re-raise (naming the device)."""
        devices: list[tuple[str, Any]] = [(f"{s} arm", a) for s, a in self.arms.items()]
        if self.base is not None:
            devices.append(("base", self.base))
        devices += [(f"{s} end-effector IMU", i) for s, i in self.imus.items()]
        devices += [(f"camera {n}", c) for n, c in self.cameras.items()]
        try:
            for label, dev in devices:
                log.info("connecting %s", label)
                self._connected.append(dev)  # listed first so a half-opened device is released too
                dev.connect()
            for imu in self.imus.values():
                if isinstance(imu, Wt901Reader):
                    imu.wait_for_data(1.0)
        except Exception:
            self.disconnect()
            raise
        self._fault, self.fault_reason = None, None

    # faults --------------------------------------------------------------------------------

    @property
    def fault(self) -> BaseException | None:
        """The failure that stopped the robot, or None while it may move."""
        return self._fault

    def _trip(self, where: str, exc: BaseException) -> None:
        """Latch the first failure and stop the whole robot."""
        if self._fault is not None:
            return  # already stopped; the first cause is the one to fix
        self._fault = exc
        self.fault_reason = f"{where}() failed: {type(exc).__name__}: {exc}"
        log.error("robot stopped: %s. It refuses to move until clear_fault()", self.fault_reason)
        self.stop()

    def clear_fault(self) -> None:
        """Acknowledge the fault after fixing its cause, and let the robot move again.

        Reopens arm buses whose port was lost (``arm.reconnect()``), asks a base that dropped to
        standby for CAN command mode again, then reads every part once; any part still failing raises
        its error and the robot stays stopped. On success both arms hold where they now are (so the
        per-step limit starts from there) and the base command stays zero until the next ``act()``.
        """
        if self._fault is None:
            return
        for arm in self.arms.values():
            if not arm.bus.is_open:
                arm.reconnect()
        if self.base is not None:
            if isinstance(self.base.fault, TracerStandbyError):
                self.base.enable_command_mode()
            self.base.check()
        self._observe()
        for arm in self.arms.values():
            arm.hold()
        log.warning("robot fault cleared (was: %s)", self.fault_reason)
        self._fault, self.fault_reason = None, None

    # the control step ----------------------------------------------------------------------

    def observe(self) -> Observation:
        """One observation of every part; a failing part stops the robot (see the class docstring)."""
        try:
            return self._observe()
        except Exception as exc:
            self._trip("observe", exc)
            raise

    def _observe(self) -> Observation:
        qpos, qvel, effort = np.zeros(14), np.zeros(14), np.zeros(14)
        for k, side in enumerate(("left", "right")):
            s = self.arms[side].read()
            qpos[7 * k : 7 * k + 7] = s.qpos
            qvel[7 * k : 7 * k + 7] = s.qvel
            effort[7 * k : 7 * k + 7] = s.effort
        ee_quat = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
        ee_gyro = np.zeros((2, 3))
        for k, side in enumerate(("left", "right")):
            imu = self.imus.get(side)
            if imu is not None:
                sample = imu.latest()
                ee_quat[k] = sample.quat
                ee_gyro[k] = sample.gyro
        base_vel, base_pose = np.zeros(2), np.zeros(3)
        if self.base is not None:
            bs = self.base.state()
            base_vel = np.array([bs.v, bs.omega])
            base_pose = bs.pose
        images = {n: c.latest(self.config.camera_max_age_s)[0] for n, c in self.cameras.items()}
        return Observation(
            t=time.monotonic(),
            qpos=qpos,
            qvel=qvel,
            effort=effort,
            ee_quat=ee_quat,
            ee_gyro=ee_gyro,
            base_vel=base_vel,
            base_pose=base_pose,
            images=images,
        )

    def act(self, action: Action) -> None:
        """Send the arm targets (step-limited by each arm) and the base velocity (clamped by the base).

        Raises :class:`RobotFaultError` while a fault is latched; a failing part stops the robot.
        """
        if not isinstance(action, Action):
            raise TypeError(f"act() takes an Action, got {type(action).__name__}")
        if self._fault is not None:
            raise RobotFaultError(
                f"the robot stopped itself ({self.fault_reason}) and refuses to move: fix the cause, then call "
                "clear_fault()",
                self._fault,
            ) from self._fault
        try:
            self.arms["left"].command(action.qpos[:7])
            self.arms["right"].command(action.qpos[7:])
            if self.base is not None:
                self.base.set_velocity(float(action.base_vel[0]), float(action.base_vel[1]))
        except Exception as exc:
            self._trip("act", exc)
            raise

    def stop(self) -> None:
        """Hold both arms where they are and zero the base; never raises."""
        if self.base is not None:
            self.base.stop()
        for arm in self.arms.values():
            if arm.connected:
                arm.hold()

    def disconnect(self) -> None:
        for dev in reversed(self._connected):
            try:
                dev.disconnect()
            except Exception:  # release the rest even if one fails
                log.exception("disconnecting %s", dev)
        self._connected.clear()
