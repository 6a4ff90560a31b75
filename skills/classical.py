"""Classical skills every robot has, no learning needed: ``move_base``, ``home_arms``, ``open_gripper``.

They read only proprioception and odometry, so they run on the simulated and the real robot.
Each has a pydantic argument model and a geometric success checker.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hardware.interface import DT, ROBOMATCH, START_ARM_QPOS, Action, FloatArray, Observation
from skills.base import Policy, Skill, SkillSpec
from skills.checkers import BasePoseChecker, GripperApertureChecker, JointPoseChecker, wrap_angle

HOME_QPOS: FloatArray = np.tile(START_ARM_QPOS, ROBOMATCH.n_arms)
"""Both RoboMatch arms in the start pose, grippers open."""


class MoveBaseArgs(BaseModel):
    """Where to drive, in the odometry frame."""

    model_config = ConfigDict(extra="forbid")
    x: float = Field(description="Target x in the odometry frame (m).")
    y: float = Field(description="Target y in the odometry frame (m).")
    theta: float | None = Field(default=None, description="Final heading (rad); omit to keep any heading.")
    pos_tol: float = Field(default=0.05, gt=0, le=1.0, description="Position tolerance (m).")
    ang_tol: float = Field(default=0.05, gt=0, le=math.pi, description="Heading tolerance (rad).")
    max_v: float = Field(default=0.3, gt=0, le=1.8, description="Speed limit (m/s).")
    max_w: float = Field(default=0.8, gt=0, le=3.0, description="Turn-rate limit (rad/s).")


class HomeArmsArgs(BaseModel):
    model_config = ConfigDict(extra="forbid")
    speed: float = Field(default=1.0, gt=0, le=3.0, description="Joint speed towards home (rad/s).")
    tol: float = Field(default=0.03, gt=0, le=0.5, description="Joint tolerance (rad).")


class OpenGripperArgs(BaseModel):
    model_config = ConfigDict(extra="forbid")
    arm: Literal["left", "right"] = Field(description="Which gripper to open.")


class MoveBasePolicy(Policy):
    """Go to a pose with a differential-drive controller: turn to face the goal, drive, then turn
    to the final heading. Arms hold where they were when the skill started."""

    def __init__(self, k_v: float = 1.0, k_w: float = 2.0, face_tol: float = 0.3) -> None:
        self.k_v, self.k_w, self.face_tol = k_v, k_w, face_tol
        self.args = MoveBaseArgs(x=0.0, y=0.0)
        self._hold: FloatArray | None = None
        self._arrived = False

    def reset(self, args: BaseModel) -> None:
        self.args = MoveBaseArgs.model_validate(args.model_dump())
        self._hold = None
        self._arrived = False

    def act(self, obs: Observation) -> Action:
        if self._hold is None:
            self._hold = obs.qpos.copy()
        a = self.args
        px, py, th = (float(v) for v in obs.base_pose)
        dx, dy = a.x - px, a.y - py
        dist = math.hypot(dx, dy)
        if dist > 0.6 * a.pos_tol and not self._arrived:
            err = wrap_angle(math.atan2(dy, dx) - th)
            w = self.k_w * err
            v = 0.0 if abs(err) > self.face_tol else self.k_v * dist * math.cos(err)
        else:
            self._arrived = dist <= a.pos_tol
            v = 0.0
            w = 0.0 if a.theta is None else self.k_w * wrap_angle(a.theta - th)
        v = max(-a.max_v, min(a.max_v, v))
        w = max(-a.max_w, min(a.max_w, w))
        return Action(qpos=self._hold, base_vel=np.array([v, w]))


class HomeArmsPolicy(Policy):
    """Move both arms to the start pose along a straight joint-space line at a bounded speed."""

    def __init__(self, home: FloatArray = HOME_QPOS, dt: float = DT) -> None:
        self.home = np.asarray(home, dtype=np.float64)
        self.dt = dt
        self.speed = 1.0
        self._cmd: FloatArray | None = None

    def reset(self, args: BaseModel) -> None:
        self.speed = float(HomeArmsArgs.model_validate(args.model_dump()).speed)
        self._cmd = None

    def act(self, obs: Observation) -> Action:
        if self._cmd is None:
            self._cmd = obs.qpos.astype(np.float64, copy=True)
        step = self.speed * self.dt
        self._cmd = self._cmd + np.clip(self.home - self._cmd, -step, step)
        return Action(qpos=self._cmd.copy())


class OpenGripperPolicy(Policy):
    """Open one gripper; every other joint holds where it was when the skill started."""

    def __init__(self) -> None:
        self.arm = "left"
        self._hold: FloatArray | None = None

    def reset(self, args: BaseModel) -> None:
        self.arm = OpenGripperArgs.model_validate(args.model_dump()).arm
        self._hold = None

    def act(self, obs: Observation) -> Action:
        if self._hold is None:
            self._hold = obs.qpos.astype(np.float64, copy=True)
            self._hold[ROBOMATCH.gripper_of(self.arm)] = 1.0
        return Action(qpos=self._hold.copy())


class _HomeChecker(JointPoseChecker):
    """Arms at home within the tolerance given in the skill arguments."""

    def __init__(self) -> None:
        super().__init__(HOME_QPOS.tolist(), tol=0.03)

    def reset(self, args: BaseModel) -> None:
        self.tol = float(getattr(args, "tol", 0.03))


def move_base_skill() -> Skill:
    spec = SkillSpec(
        name="move_base",
        description="Drive the mobile base to pose (x, y[, theta]) in the odometry frame (metres, radians).",
        args=MoveBaseArgs,
        arms="base",
        timeout_s=60.0,
    )
    return Skill(spec=spec, policy=MoveBasePolicy(), checker=BasePoseChecker())


def home_arms_skill() -> Skill:
    spec = SkillSpec(
        name="home_arms",
        description="Move both arms back to their start pose with the grippers open.",
        args=HomeArmsArgs,
        arms="both",
        timeout_s=15.0,
    )
    return Skill(spec=spec, policy=HomeArmsPolicy(), checker=_HomeChecker())


def open_gripper_skill() -> Skill:
    spec = SkillSpec(
        name="open_gripper",
        description="Open the left or right gripper (releases whatever it holds).",
        args=OpenGripperArgs,
        arms="both",
        timeout_s=5.0,
    )
    return Skill(spec=spec, policy=OpenGripperPolicy(), checker=GripperApertureChecker(at_least=0.9))


def classical_skills() -> list[Skill]:
    """Fresh instances of every classical skill."""
    return [move_base_skill(), home_arms_skill(), open_gripper_skill()]
