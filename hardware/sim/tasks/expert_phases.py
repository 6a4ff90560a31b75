"""Scripted-expert building blocks for the tabletop and mobile tasks: a kinematic copy, phases.

A scripted controller here is a list of phases planned from the first observation it gets.
Each phase reads the observation it is given (privileged object poses, base pose, joints) when it
begins, so a script started from any state plans from that state. Arm motions are solved by
damped least squares on the controller's own kinematic copy of the robot (never the robot's
model) and played as smooth joint ramps, or as straight Cartesian lines when contact matters.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from hardware.interface import LEFT_GRIPPER, RIGHT_GRIPPER, START_ARM_QPOS, Action, FloatArray, Observation
from hardware.sim.tasks.base import SubtaskController

if TYPE_CHECKING:
    import mujoco

SIDES = ("left", "right")
DT = 0.02
MAX_JOINT_STEP = 0.04
"""Largest change of one arm joint's command in one control step along a Cartesian line (rad)."""

DOWN = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
"""Gripper frame with its approach (x) axis pointing straight down, fingers closing along world y."""


def yaw_matrix(yaw: float) -> FloatArray:
    """Rotation about world z by ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def down_grasp(yaw: float) -> FloatArray:
    """Top-down gripper orientation turned by ``yaw``: it pinches a box of heading ``yaw`` across its local y.

    The approach (x) axis points down and the finger axis (y) is (-sin yaw, cos yaw, 0), the same
    frame as ``hardware.sim.ik.top_down_quat(yaw)``.
    """
    return yaw_matrix(yaw) @ DOWN


def quat_yaw(quat: FloatArray) -> float:
    """Heading (rotation about z) of a w-first quaternion."""
    w, x, y, z = (float(v) for v in quat)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_to_mat(quat: FloatArray) -> FloatArray:
    """3x3 rotation matrix of a w-first quaternion."""
    w, x, y, z = (float(v) for v in quat / np.linalg.norm(quat))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def wrap_angle(a: float) -> float:
    """An angle folded into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@cache
def _robot_model() -> mujoco.MjModel:
    """The bare robot (no task scene), compiled once per process; each Kinematics has its own MjData."""
    from hardware.sim.model import build_model

    return build_model(None)


class Kinematics:
    """A private kinematic copy of the robot (``hardware.sim.ik.ArmKinematics``) posed from observations.

    It remembers the base pose and all 14 arm entries last set, so either gripper's pose can be
    read and either arm solved for with the rest of the robot where the observation put it.
    """

    def __init__(self) -> None:
        from hardware.sim.ik import ArmKinematics

        self._arm = ArmKinematics(_robot_model())
        self._base = np.zeros(3)
        self._q = np.zeros(14)

    def set_state(self, base_pose: FloatArray, qpos14: FloatArray) -> None:
        """Pose the copy: base (x, y, theta) and the 14 arm entries (grippers ignored)."""
        self._base = np.asarray(base_pose, dtype=np.float64).copy()
        self._q = np.asarray(qpos14, dtype=np.float64).copy()

    def site_pose(self, side: str) -> tuple[FloatArray, FloatArray]:
        """World position and rotation matrix of a gripper's pinch point, as last posed."""
        i = SIDES.index(side)
        pos, quat = self._arm.fk(side, self._q[7 * i : 7 * i + 6], self._base)
        return pos, quat_to_mat(quat)

    def solve(
        self, side: str, pos: FloatArray, rot: FloatArray | None, seed: FloatArray, iters: int = 200
    ) -> tuple[FloatArray, float]:
        """Six joints putting the pinch point at ``pos`` (and ``rot`` if given), from ``seed``.

        Returns the joints and the remaining position error (m).
        """
        from hardware.sim.ik import mat_to_quat

        quat = None if rot is None else mat_to_quat(rot)
        res = self._arm.solve(
            side, pos, quat, q_init=seed, base_pose=self._base, pos_tol=2e-4, rot_tol=2e-3, max_iter=iters
        )
        return res.q, res.pos_err


def smooth(u: float) -> float:
    """Smoothstep on [0, 1]: zero velocity at both ends."""
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


def gripper_index(side: str) -> int:
    return LEFT_GRIPPER if side == "left" else RIGHT_GRIPPER


def holding(obs: Observation, side: str) -> str | None:
    """The free object both fingers of ``side`` touch in ``obs.sim``, if any."""
    if obs.sim is None:
        return None
    for name in obs.sim.object_poses:
        if all(obs.sim.touching(f"{side}_{f}", name) for f in ("left_finger_link", "right_finger_link")):
            return name
    return None


class Ctx:
    """What the phases of one script share: the command being built, the kinematics, the observation."""

    def __init__(self, kin: Kinematics, obs: Observation) -> None:
        self.kin = kin
        self.obs = obs
        self.cmd = obs.qpos.astype(np.float64).copy()
        for side in SIDES:
            # A gripper pinching an object keeps squeezing; an empty one opens unless it is shut.
            g = gripper_index(side)
            self.cmd[g] = 0.0 if holding(obs, side) else (1.0 if obs.qpos[g] > 0.3 else 0.0)
        self.base_vel = np.zeros(2)

    def arm(self, side: str) -> FloatArray:
        i = SIDES.index(side)
        return self.cmd[7 * i : 7 * i + 6].copy()

    def set_arm(self, side: str, q: FloatArray) -> None:
        i = SIDES.index(side)
        self.cmd[7 * i : 7 * i + 6] = q

    def set_grip(self, side: str, g: float) -> None:
        self.cmd[gripper_index(side)] = g

    def measured_site(self, side: str) -> tuple[FloatArray, FloatArray]:
        """The gripper's pinch point pose from the measured joints (not the command)."""
        self.kin.set_state(self.obs.base_pose, self.obs.qpos)
        return self.kin.site_pose(side)

    def commanded_site(self, side: str) -> tuple[FloatArray, FloatArray]:
        """The pinch point pose the current command asks for."""
        self.kin.set_state(self.obs.base_pose, self.cmd)
        return self.kin.site_pose(side)

    def ik(self, side: str, pos: FloatArray, rot: FloatArray | None, seed: FloatArray | None = None) -> FloatArray:
        self.kin.set_state(self.obs.base_pose, self.cmd)
        q, _ = self.kin.solve(side, pos, rot, self.arm(side) if seed is None else seed)
        return q


Target = Callable[[Ctx], tuple[FloatArray, "FloatArray | None"]]


class Phase:
    """One step of a script: ``begin`` once, then ``step`` each control step until it returns True."""

    def begin(self, ctx: Ctx) -> None:
        """Plan this phase from the current observation."""

    def step(self, ctx: Ctx) -> bool:
        """Write this step's command into ``ctx``; True when the phase is over."""
        return True


class ArmTo(Phase):
    """Move one gripper to a Cartesian target solved once at ``begin``, along a smooth joint ramp."""

    def __init__(self, side: str, target: Target, speed: float = 0.25, min_steps: int = 10) -> None:
        self.side, self.target, self.speed, self.min_steps = side, target, speed, min_steps

    def begin(self, ctx: Ctx) -> None:
        pos, rot = self.target(ctx)
        self.q0 = ctx.arm(self.side)
        p0, _ = ctx.commanded_site(self.side)
        self.q1 = ctx.ik(self.side, pos, rot)
        dist = float(np.linalg.norm(pos - p0))
        joint = float(np.max(np.abs(self.q1 - self.q0)))
        self.n = max(self.min_steps, math.ceil(dist / (self.speed * DT)), math.ceil(joint / 0.03))
        self.k = 0

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        ctx.set_arm(self.side, self.q0 + smooth(self.k / self.n) * (self.q1 - self.q0))
        return self.k >= self.n


class ArmLine(Phase):
    """Move one gripper along a straight Cartesian line at constant orientation (IK every step)."""

    def __init__(self, side: str, target: Target, speed: float = 0.08) -> None:
        self.side, self.target, self.speed = side, target, speed

    def begin(self, ctx: Ctx) -> None:
        self.p1, rot = self.target(ctx)
        self.p0, r0 = ctx.commanded_site(self.side)
        self.rot = r0 if rot is None else rot
        dist = float(np.linalg.norm(self.p1 - self.p0))
        self.n = max(2, math.ceil(dist / (self.speed * DT)))
        self.k = 0

    def correction(self, ctx: Ctx) -> FloatArray:
        """An offset added to this step's point (closed-loop adjustments in subclasses); zero here."""
        return np.zeros(3)

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        u = smooth(self.k / self.n) if self.n > 20 else self.k / self.n
        p = self.p0 + u * (self.p1 - self.p0) + self.correction(ctx)
        ctx.kin.set_state(ctx.obs.base_pose, ctx.cmd)
        prev = ctx.arm(self.side)
        q, _ = ctx.kin.solve(self.side, p, self.rot, prev, iters=20)
        # Never jump: a target at the edge of reach must not fling the arm (2 rad/s at most).
        ctx.set_arm(self.side, prev + np.clip(q - prev, -MAX_JOINT_STEP, MAX_JOINT_STEP))
        return self.k >= self.n


class ArmJoints(Phase):
    """Move one arm to fixed joint angles (the start pose by default) along a smooth ramp."""

    def __init__(self, side: str, joints: FloatArray | None = None, speed: float = 1.0) -> None:
        self.side = side
        self.joints = START_ARM_QPOS[:6].copy() if joints is None else np.asarray(joints, dtype=np.float64)
        self.speed = speed

    def begin(self, ctx: Ctx) -> None:
        self.q0 = ctx.arm(self.side)
        self.n = max(10, math.ceil(float(np.max(np.abs(self.joints - self.q0))) / (self.speed * DT)))
        self.k = 0

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        ctx.set_arm(self.side, self.q0 + smooth(self.k / self.n) * (self.joints - self.q0))
        return self.k >= self.n


class Grip(Phase):
    """Ramp a gripper to ``value`` (0 closed, 1 open), then hold it for the rest of ``steps``."""

    def __init__(self, side: str, value: float, steps: int = 20) -> None:
        self.side, self.value, self.steps = side, value, steps

    def begin(self, ctx: Ctx) -> None:
        self.k = 0
        self.g0 = float(ctx.cmd[gripper_index(self.side)])

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        ctx.set_grip(self.side, self.g0 + smooth(self.k / max(1.0, 0.6 * self.steps)) * (self.value - self.g0))
        return self.k >= self.steps


class Wait(Phase):
    """Hold the command for ``steps`` control steps (let contacts settle)."""

    def __init__(self, steps: int) -> None:
        self.steps = steps

    def begin(self, ctx: Ctx) -> None:
        self.k = 0

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        return self.k >= self.steps


class Drive(Phase):
    """Drive the base to a planar goal (x, y, theta) with ``hardware.sim.motion.BaseGoTo``.

    Closed loop on ``obs.base_pose``; the goal is read at ``begin`` (it may come from the
    observation). Over once the base is within twice the tolerances and has stopped.
    """

    def __init__(
        self,
        goal: Callable[[Ctx], FloatArray],
        pos_tol: float = 0.01,
        yaw_tol: float = 0.01,
        allow_reverse: bool = False,
        max_v: float = 0.5,
        max_w: float = 1.0,
        accel_w: float = 1.5,
    ) -> None:
        self.goal_fn, self.pos_tol, self.yaw_tol = goal, pos_tol, yaw_tol
        self.allow_reverse, self.max_v, self.max_w, self.accel_w = allow_reverse, max_v, max_w, accel_w

    def begin(self, ctx: Ctx) -> None:
        from hardware.sim.motion import BaseGoTo

        self.drive = BaseGoTo(
            np.asarray(self.goal_fn(ctx), dtype=np.float64),
            max_v=self.max_v,
            max_w=self.max_w,
            accel_w=self.accel_w,
            pos_tol=self.pos_tol,
            yaw_tol=self.yaw_tol,
            allow_reverse=self.allow_reverse,
        )

    def step(self, ctx: Ctx) -> bool:
        cmd = self.drive.step(ctx.obs.base_pose)
        if self.drive.done(ctx.obs.base_pose) and float(np.max(np.abs(ctx.obs.base_vel))) < 0.02:
            ctx.base_vel = np.zeros(2)
            return True
        ctx.base_vel = cmd
        return False


class Call(Phase):
    """Run a function once (record something the later phases read)."""

    def __init__(self, fn: Callable[[Ctx], None]) -> None:
        self.fn = fn

    def step(self, ctx: Ctx) -> bool:
        self.fn(ctx)
        return True


class Together(Phase):
    """Several phases played at once (different arms, or an arm and the base); over when all are."""

    def __init__(self, *phases: Phase) -> None:
        self.phases = phases

    def begin(self, ctx: Ctx) -> None:
        for p in self.phases:
            p.begin(ctx)
        self.done = [False] * len(self.phases)

    def step(self, ctx: Ctx) -> bool:
        base = np.zeros(2)
        for i, p in enumerate(self.phases):
            if not self.done[i]:
                ctx.base_vel = np.zeros(2)
                self.done[i] = p.step(ctx)
                base = base + ctx.base_vel
        ctx.base_vel = base
        return all(self.done)


class ScriptedController(SubtaskController):
    """A controller that plans a list of phases from its first observation, then plays them.

    A script that runs out is planned afresh from the state then (``retry``): the controller is
    only still being asked for actions when its subtask is not done yet.
    """

    def __init__(self) -> None:
        self._kin: Kinematics | None = None
        self.reset()

    retry = True
    """Plan again from the current state when the script has run out (the subtask is still not done)."""

    def reset(self) -> None:
        self.replans = 0
        self._ctx: Ctx | None = None
        self._phases: list[Phase] = []
        self._i = 0
        self._begun = False

    @abc.abstractmethod
    def plan(self, ctx: Ctx) -> list[Phase]:
        """The phases for this subtask from the state in ``ctx.obs``."""

    @property
    def finished(self) -> bool:
        """True once every phase has run."""
        return self._ctx is not None and self._i >= len(self._phases)

    def act(self, obs: Observation) -> Action:
        if obs.sim is None:
            raise ValueError(f"{type(self).__name__} is a simulated expert: it needs obs.sim (privileged state)")
        if self._kin is None:
            self._kin = Kinematics()
        if self._ctx is not None and self._i >= len(self._phases) and self.retry:
            # The script ran out and whoever runs it has not switched away, so its subtask is not
            # done (a slipped grasp, a piece that bounced out): plan again from this state.
            self.replans += 1
            self._ctx, self._i, self._begun = None, 0, False
        if self._ctx is None:
            self._ctx = Ctx(self._kin, obs)
            self._phases = self.plan(self._ctx)
        ctx = self._ctx
        ctx.obs = obs
        ctx.base_vel = np.zeros(2)
        if self._i < len(self._phases):
            phase = self._phases[self._i]
            if not self._begun:
                phase.begin(ctx)
                self._begun = True
            if phase.step(ctx):
                self._i += 1
                self._begun = False
        return Action(qpos=ctx.cmd.copy(), base_vel=ctx.base_vel.copy())
