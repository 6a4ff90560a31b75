"""Teleoperation mappings as small pure classes: leader arms -> follower targets, pedals -> base.

Gripper constants follow the ALOHA convention (FACTS.md): normalise(x) = (x - close) / (open - close),
so 0 is closed and 1 open, and the leader's gripper joint angle becomes the follower's through the
normalised value. Pedal pitch becomes a base velocity through calibration to a neutral pose, a
deadband, a linear ramp to saturation, a first-order low-pass, a slew (acceleration) limit and a
forced zero when the pedal IMU data is stale.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, Field, model_validator

from hardware.interface import ROBOMATCH, FloatArray, RobotSpec

LEADER_GRIPPER_JOINT_OPEN = 0.3083
LEADER_GRIPPER_JOINT_CLOSE = -0.6842
FOLLOWER_GRIPPER_JOINT_OPEN = 1.4910
FOLLOWER_GRIPPER_JOINT_CLOSE = -0.6213
LEADER_GRIPPER_POSITION_OPEN = 0.02417
LEADER_GRIPPER_POSITION_CLOSE = 0.01244
FOLLOWER_GRIPPER_POSITION_OPEN = 0.05800
FOLLOWER_GRIPPER_POSITION_CLOSE = 0.01844


def normalise(x: float, open_: float, close: float) -> float:
    """(x - close) / (open - close): 0 closed, 1 open."""
    return (x - close) / (open_ - close)


def unnormalise(y: float, open_: float, close: float) -> float:
    """y * (open - close) + close: the inverse of ``normalise``."""
    return y * (open_ - close) + close


def leader_gripper_normalised(joint_rad: float) -> float:
    return normalise(joint_rad, LEADER_GRIPPER_JOINT_OPEN, LEADER_GRIPPER_JOINT_CLOSE)


def leader_gripper_joint(normalised: float) -> float:
    return unnormalise(normalised, LEADER_GRIPPER_JOINT_OPEN, LEADER_GRIPPER_JOINT_CLOSE)


def follower_gripper_normalised(joint_rad: float) -> float:
    return normalise(joint_rad, FOLLOWER_GRIPPER_JOINT_OPEN, FOLLOWER_GRIPPER_JOINT_CLOSE)


def follower_gripper_joint(normalised: float) -> float:
    return unnormalise(normalised, FOLLOWER_GRIPPER_JOINT_OPEN, FOLLOWER_GRIPPER_JOINT_CLOSE)


def follower_finger_normalised(position_m: float) -> float:
    return normalise(position_m, FOLLOWER_GRIPPER_POSITION_OPEN, FOLLOWER_GRIPPER_POSITION_CLOSE)


def follower_finger_position(normalised: float) -> float:
    return unnormalise(normalised, FOLLOWER_GRIPPER_POSITION_OPEN, FOLLOWER_GRIPPER_POSITION_CLOSE)


def leader_to_follower_gripper_joint(leader_joint_rad: float) -> float:
    """Leader gripper joint angle -> follower gripper joint angle (unnormalise_follower(normalise_leader(x)))."""
    return follower_gripper_joint(leader_gripper_normalised(leader_joint_rad))


class JointMapping:
    """Leader joint readings (radians, each gripper as its joint angle) <-> follower targets.

    One leader arm per follower arm of ``spec`` (RoboMatch by default: 2 arms x 7). The arm joints
    copy one to one (same kinematics); each gripper goes through the normalised value, clipped to
    [0, 1] so that a leader squeezed past its calibrated range never drives the follower past its own.
    """

    def __init__(self, clip_gripper: bool = True, spec: RobotSpec = ROBOMATCH) -> None:
        self.clip_gripper = clip_gripper
        self.spec = spec
        self._grippers = spec.gripper_indices

    def to_follower(self, leader: FloatArray) -> FloatArray:
        """Leader joint angles, one row per arm or flat ((2, 7) or (14,) on RoboMatch) -> follower qpos
        (``spec.n_joints``) with normalised grippers."""
        arr = np.asarray(leader, dtype=np.float64).reshape(self.spec.n_joints).copy()
        for i in self._grippers:
            g = leader_gripper_normalised(float(arr[i]))
            arr[i] = min(max(g, 0.0), 1.0) if self.clip_gripper else g
        return arr

    def to_leader(self, follower_qpos: FloatArray) -> FloatArray:
        """Follower qpos (normalised grippers) -> leader joint angles that map back to it, one row per
        arm ((2, 7) on RoboMatch)."""
        arr = np.asarray(follower_qpos, dtype=np.float64).reshape(self.spec.n_joints).copy()
        for i in self._grippers:
            arr[i] = leader_gripper_joint(float(arr[i]))
        return arr.reshape(max(self.spec.n_arms, 1), -1)


class PedalConfig(BaseModel):
    """One pedal axis: pitch (relative to neutral) -> a velocity in [-max_output, max_output]."""

    deadband_deg: float = Field(default=4.0, ge=0.0)
    saturation_deg: float = Field(default=18.0, gt=0.0)
    max_output: float = Field(default=0.5, gt=0.0)
    """Output at saturation (m/s for the linear pedal, rad/s for the turn pedal)."""
    tau_s: float = Field(default=0.15, ge=0.0)
    """Low-pass time constant."""
    max_rate: float = Field(default=1.0, gt=0.0)
    """Slew limit: the largest change of the output per second (m/s^2 or rad/s^2)."""
    stale_s: float = Field(default=0.2, gt=0.0)
    """Older IMU data than this forces the output to zero."""
    invert: bool = False

    @model_validator(mode="after")
    def _ordered(self) -> PedalConfig:
        if self.saturation_deg <= self.deadband_deg:
            raise ValueError(f"saturation_deg ({self.saturation_deg}) must exceed deadband_deg ({self.deadband_deg})")
        return self


def shape_pitch(delta_rad: float, deadband_rad: float, saturation_rad: float) -> float:
    """Pitch offset -> command in [-1, 1]: zero inside the deadband, linear to 1 at saturation."""
    mag = abs(delta_rad)
    if mag <= deadband_rad:
        return 0.0
    return math.copysign(min((mag - deadband_rad) / (saturation_rad - deadband_rad), 1.0), delta_rad)


class PedalAxis:
    """One pedal: calibrate a neutral pitch, then ``update`` once per control step."""

    def __init__(self, config: PedalConfig | None = None) -> None:
        self.config = config or PedalConfig()
        self.neutral = 0.0
        self.output = 0.0

    @property
    def deadband(self) -> float:
        return math.radians(self.config.deadband_deg)

    @property
    def saturation(self) -> float:
        return math.radians(self.config.saturation_deg)

    def calibrate(self, neutral_pitch: float) -> None:
        """Take the pitch the operator's resting foot gives as zero."""
        self.neutral = float(neutral_pitch)
        self.output = 0.0

    def target(self, pitch: float) -> float:
        """The unfiltered velocity a pitch asks for."""
        sign = -1.0 if self.config.invert else 1.0
        return sign * self.config.max_output * shape_pitch(pitch - self.neutral, self.deadband, self.saturation)

    def update(self, pitch: float | None, age_s: float, dt: float) -> float:
        """Advance one step of ``dt`` seconds; ``age_s`` is how old the pitch sample is (None: no data)."""
        if pitch is None or not math.isfinite(pitch) or age_s > self.config.stale_s:
            self.output = 0.0
            return 0.0
        goal = self.target(pitch)
        tau = self.config.tau_s
        alpha = 1.0 if tau <= 0 else dt / (tau + dt)
        filtered = self.output + alpha * (goal - self.output)
        step = self.config.max_rate * dt
        self.output += min(max(filtered - self.output, -step), step)
        return self.output

    def pitch_for(self, value: float) -> float:
        """The pitch that asks for ``value`` (the inverse of ``target``), used by simulated pedals."""
        cfg = self.config
        u = max(-1.0, min(1.0, value / cfg.max_output))
        if cfg.invert:
            u = -u
        if u == 0.0:
            return self.neutral
        return self.neutral + math.copysign(self.deadband + abs(u) * (self.saturation - self.deadband), u)


def linear_pedal_config() -> PedalConfig:
    """Default for the left pedal: forward/backward speed, 0.5 m/s at saturation."""
    return PedalConfig(max_output=0.5, max_rate=1.0)


def turn_pedal_config() -> PedalConfig:
    """Default for the right pedal: turn rate, 1.0 rad/s at saturation."""
    return PedalConfig(max_output=1.0, max_rate=3.0)


@dataclass
class PedalMapping:
    """Both pedals: left pitch -> linear speed v, right pitch -> turn rate omega."""

    linear: PedalAxis
    angular: PedalAxis

    @classmethod
    def default(cls) -> PedalMapping:
        return cls(PedalAxis(linear_pedal_config()), PedalAxis(turn_pedal_config()))

    @classmethod
    def unfiltered(cls) -> PedalMapping:
        """Deadband and saturation only (no low-pass, no slew limit): for simulated pedals played by an
        expert, whose base commands are already smooth and would be delayed by the filter."""
        fast = {"tau_s": 0.0, "max_rate": 1e6}
        return cls(
            PedalAxis(linear_pedal_config().model_copy(update=fast)),
            PedalAxis(turn_pedal_config().model_copy(update=fast)),
        )

    def calibrate(self, left_pitch: float, right_pitch: float) -> None:
        self.linear.calibrate(left_pitch)
        self.angular.calibrate(right_pitch)

    def update(
        self, left_pitch: float | None, right_pitch: float | None, left_age_s: float, right_age_s: float, dt: float
    ) -> FloatArray:
        """(v, omega) for this step. If either pedal is stale both outputs are zeroed (safe stop)."""
        stale = (
            left_pitch is None
            or right_pitch is None
            or left_age_s > self.linear.config.stale_s
            or right_age_s > self.angular.config.stale_s
        )
        if stale:
            self.linear.output = 0.0
            self.angular.output = 0.0
            return np.zeros(2)
        return np.array(
            [self.linear.update(left_pitch, left_age_s, dt), self.angular.update(right_pitch, right_age_s, dt)]
        )

    def pitches_for(self, base_vel: FloatArray) -> tuple[float, float]:
        """The pedal pitches that ask for ``base_vel`` (v, omega): the inverse mapping."""
        return self.linear.pitch_for(float(base_vel[0])), self.angular.pitch_for(float(base_vel[1]))


def pitch_from_quat(q: FloatArray) -> float:
    """Pitch (rotation about y, radians) of a w-first quaternion, in the ZYX convention."""
    w, x, y, z = (float(v) for v in np.asarray(q, dtype=np.float64).reshape(4))
    s = 2.0 * (w * y - z * x)
    return math.asin(max(-1.0, min(1.0, s)))
