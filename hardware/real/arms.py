"""Interbotix arms on a Dynamixel bus: the ViperX-300 follower and the WidowX-250 leader.

Both use the Interbotix IDs: 1 waist, 2 shoulder + 3 its shadow, 4 elbow + 5 its shadow,
6 forearm_roll, 7 wrist_angle, 8 wrist_rotate, 9 gripper. Shadows are set to follow their
master through Secondary_ID and turn the other way (Drive_Mode reverse), so only the master is
ever commanded. Followers run their joints in position mode and the gripper in current-based
position mode, with torque on; leaders keep torque off so the operator can move them.
"""

from __future__ import annotations

import abc
import logging
import math
from dataclasses import dataclass

import numpy as np

from hardware.interface import FloatArray
from hardware.real.dynamixel import (
    MODE_CURRENT_POSITION,
    MODE_POSITION,
    DynamixelBus,
    DynamixelError,
    DynamixelHardwareError,
    MotorState,
)
from hardware.teleop.mapping import follower_gripper_joint, follower_gripper_normalised, leader_gripper_normalised

log = logging.getLogger(__name__)

JOINT_IDS = (1, 2, 4, 6, 7, 8, 9)
"""The commanded servo of each of the 7 joints (waist .. gripper)."""
SHADOWS = {3: 2, 5: 4}
"""shadow ID -> master ID."""
ALL_IDS = (1, 2, 3, 4, 5, 6, 7, 8, 9)
ID_NAMES = {
    1: "waist",
    2: "shoulder",
    3: "shoulder_shadow",
    4: "elbow",
    5: "elbow_shadow",
    6: "forearm_roll",
    7: "wrist_angle",
    8: "wrist_rotate",
    9: "gripper",
}
MAX_STEP_RAD = math.radians(5.0)
"""Largest change of a follower joint target per control step (the ALOHA tooling's safety habit)."""


@dataclass(frozen=True)
class ArmState:
    """One arm's reading: 7 joint positions (gripper as configured by the arm), velocities, efforts."""

    qpos: FloatArray
    qvel: FloatArray
    effort: FloatArray
    t: float


class InterbotixArm(abc.ABC):
    """Common part of the two arms: the bus, ID checks at connect, one sync read per step."""

    role = "arm"

    def __init__(self, bus: DynamixelBus, name: str = "arm") -> None:
        self.bus = bus
        self.name = name
        self.connected = False

    def _verify_ids(self) -> None:
        for dxl_id in ALL_IDS:
            try:
                self.bus.ping(dxl_id)
            except DynamixelError as exc:
                raise DynamixelError(
                    f"{self.role} arm {self.name!r}: servo ID {dxl_id} ({ID_NAMES[dxl_id]}) did not answer on "
                    f"{self.bus.port_name}. Check the port in the config belongs to this arm and that servo "
                    f"{ID_NAMES[dxl_id]} has ID {dxl_id} ({exc})"
                ) from exc

    def _setup_shadows(self) -> None:
        self.bus.set_torque(ALL_IDS, False)
        for shadow, master in SHADOWS.items():
            self.bus.set_shadow(shadow, master)
            self.bus.set_drive_mode_reverse(shadow, True)

    def connect(self) -> None:
        if not self.bus.is_open:
            self.bus.open()
        self._verify_ids()
        self._setup_shadows()
        self._configure()
        self.connected = True
        log.info("%s arm %s connected on %s", self.role, self.name, self.bus.port_name)

    def reconnect(self) -> None:
        """Reopen a lost bus (the U2D2 was unplugged and is back) and make the arm whole again.

        Unlike ``connect()`` this does not switch every servo's torque off first: servos that kept their
        power still hold their goal and are left holding; shadows and modes are rewritten only where they
        differ, and a servo that lost power comes back holding where it now is.
        """
        self.connected = False
        self.bus.reopen()
        self._verify_ids()
        for shadow, master in SHADOWS.items():
            self.bus.set_shadow(shadow, master)
            self.bus.set_drive_mode_reverse(shadow, True)
        self._reconfigure()
        self.connected = True
        log.info("%s arm %s reconnected on %s", self.role, self.name, self.bus.port_name)

    @abc.abstractmethod
    def _configure(self) -> None:
        """Set modes and torque for this arm's role."""

    def _reconfigure(self) -> None:
        """Restore modes and torque after ``reconnect()``; by default the same as at connect."""
        self._configure()

    def read_raw(self) -> MotorState:
        """The 7 joints' servo readings (gripper as its joint angle)."""
        try:
            return self.bus.read_state(JOINT_IDS)
        except DynamixelHardwareError as exc:
            self._recover(exc)
            return self.bus.read_state(JOINT_IDS)

    def _recover(self, exc: DynamixelHardwareError) -> None:
        raise exc

    def disconnect(self) -> None:
        self.bus.close()
        self.connected = False


class ViperX300Follower(InterbotixArm):
    """A follower arm: position mode, torque on, per-step target limit, normalised gripper."""

    role = "follower"

    def __init__(self, bus: DynamixelBus, name: str = "follower", max_step_rad: float = MAX_STEP_RAD) -> None:
        super().__init__(bus, name)
        self.max_step_rad = max_step_rad
        self.last_target: FloatArray | None = None

    def _configure(self) -> None:
        for dxl_id in ALL_IDS:
            self.bus.set_operating_mode(dxl_id, MODE_CURRENT_POSITION if dxl_id == 9 else MODE_POSITION)
        self.bus.set_torque(ALL_IDS, True)
        self.last_target = self.read().qpos

    def _reconfigure(self) -> None:
        for dxl_id in ALL_IDS:
            self.bus.set_operating_mode(dxl_id, MODE_CURRENT_POSITION if dxl_id == 9 else MODE_POSITION)
        s = self.read_raw()
        # goal = present before torque comes back, so a servo that lost power does not jump to an old goal
        self.bus.write_positions({dxl_id: float(s.position[k]) for k, dxl_id in enumerate(JOINT_IDS)})
        self.bus.set_torque(ALL_IDS, True)
        self.last_target = self.read().qpos

    def read(self) -> ArmState:
        """Joints in radians, gripper normalised (0 closed, 1 open)."""
        s = self.read_raw()
        q = s.position.copy()
        q[6] = follower_gripper_normalised(float(q[6]))
        return ArmState(q, s.velocity, s.current, s.t)

    def limit(self, target: FloatArray) -> FloatArray:
        """Clamp each joint's change from the last target to ``max_step_rad`` (gripper untouched)."""
        t = np.asarray(target, dtype=np.float64).reshape(7).copy()
        if self.last_target is not None:
            d = np.clip(t[:6] - self.last_target[:6], -self.max_step_rad, self.max_step_rad)
            t[:6] = self.last_target[:6] + d
        return t

    def command(self, target: FloatArray) -> FloatArray:
        """Send 7 targets (joints rad, gripper normalised) after the step limit; returns what was sent."""
        t = self.limit(target)
        goals = {dxl_id: float(t[k]) for k, dxl_id in enumerate(JOINT_IDS)}
        goals[9] = follower_gripper_joint(float(t[6]))
        try:
            self.bus.write_positions(goals)
        finally:
            self.last_target = t
        return t

    def hold(self) -> None:
        """Hold where the arm is now (goal = present); never raises, for stop paths."""
        try:
            s = self.read_raw()
            self.bus.write_positions({dxl_id: float(s.position[k]) for k, dxl_id in enumerate(JOINT_IDS)})
            q = s.position.copy()
            q[6] = follower_gripper_normalised(float(q[6]))
            self.last_target = q
        except Exception:  # stop paths must not raise
            log.exception("could not hold %s arm %s", self.role, self.name)

    def _recover(self, exc: DynamixelHardwareError) -> None:
        """Reboot the failed servo, restore its mode and torque, and hold it where it now is."""
        dxl_id = exc.dxl_id
        self.bus.recover(dxl_id, MODE_CURRENT_POSITION if dxl_id == 9 else MODE_POSITION, torque=True)
        if dxl_id in SHADOWS.values():
            for shadow, master in SHADOWS.items():
                if master == dxl_id:
                    self.bus.set_torque([shadow], True)


class WidowX250Leader(InterbotixArm):
    """A leader arm: torque off, read only; the gripper is read as its joint angle."""

    role = "leader"

    def _configure(self) -> None:
        self.bus.set_torque(ALL_IDS, False)

    def read(self) -> ArmState:
        """Joints in radians, gripper as its joint angle (what the teleop mapping expects)."""
        s = self.read_raw()
        return ArmState(s.position, s.velocity, s.current, s.t)

    def gripper_normalised(self) -> float:
        return leader_gripper_normalised(float(self.read().qpos[6]))
