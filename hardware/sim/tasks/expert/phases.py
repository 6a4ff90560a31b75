"""The steps an expert's plan is made of.

A phase is planned from the observation when it begins (its goals are functions of the
context), then stepped once per control step until it says it is over. Arm motions: ``Move``
solves a goal once and plays a smooth joint ramp (free-space travel), ``Line`` follows a
straight Cartesian line with IK at every step (near contact), ``Servo`` chases an error read
from the privileged state at every step (final alignment), ``ArmJoints`` ramps to fixed joint
angles. ``Grip`` moves grippers, ``Drive`` the base, ``Wait`` holds, ``Call`` records something
for later phases, ``Together`` plays several phases at once. Time profiles (``min_jerk``,
``smoothstep``, ``linear``) map the fraction of a phase's steps done to the fraction of its
motion done.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hardware.interface import DT, START_ARM_QPOS, FloatArray
from hardware.sim.ik import quat_angle, slerp
from hardware.sim.tasks.expert.context import Ctx, Goal
from hardware.sim.tasks.expert.geometry import flipped

Profile = Callable[[float], float]
"""A time profile: fraction of the steps done (0..1) -> fraction of the motion done."""


def min_jerk(u: float) -> float:
    """Minimum-jerk blend on [0, 1] (zero velocity and acceleration at both ends)."""
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def smoothstep(u: float) -> float:
    """Smoothstep on [0, 1]: zero velocity at both ends."""
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


def linear(u: float) -> float:
    """Constant speed on [0, 1]."""
    return min(max(u, 0.0), 1.0)


class Phase:
    """One step of a plan: ``begin`` once, then ``step`` every control step until it returns True."""

    def begin(self, ctx: Ctx) -> None:
        """Plan this phase from the current observation."""

    def step(self, ctx: Ctx) -> bool:
        """Write this step's command into ``ctx``; True when the phase is over."""
        return True


@dataclass
class _Ramp:
    side: str
    q0: FloatArray
    q1: FloatArray


class Move(Phase):
    """Carry one or both grippers to their goals along smooth joint ramps (free-space travel).

    ``speed`` bounds the mean Cartesian speed (m/s) and ``joint_speed`` the mean joint speed
    (rad/s); grippers named in ``grips`` ramp linearly to their value over the same time. With
    ``search`` the goal is solved by ``Ctx.solve`` (several seeds, either finger order), else by
    ``Ctx.ik`` (the solution nearest the current command).
    """

    def __init__(
        self,
        goals: dict[str, Goal],
        grips: dict[str, float] | None = None,
        speed: float = 0.3,
        joint_speed: float = 1.2,
        min_steps: int = 10,
        profile: Profile = min_jerk,
        search: bool = True,
    ) -> None:
        self.goals, self.grips = goals, grips or {}
        self.speed, self.joint_speed, self.min_steps = speed, joint_speed, min_steps
        self.profile, self.search = profile, search

    def begin(self, ctx: Ctx) -> None:
        self.ramps: list[_Ramp] = []
        n = self.min_steps
        for side, goal in self.goals.items():
            pos, quat = goal(ctx)
            if self.search:
                assert quat is not None, "Move with search needs a goal orientation"
                q1, _ = ctx.solve(side, pos, quat)
            else:
                q1 = ctx.ik(side, pos, quat)
            q0 = ctx.arm(side)
            p0, _ = ctx.commanded_pose(side)
            dist = float(np.linalg.norm(pos - p0))
            n = max(
                n,
                math.ceil(dist / (self.speed * DT)),
                math.ceil(float(np.abs(q1 - q0).max()) / (self.joint_speed * DT)),
            )
            self.ramps.append(_Ramp(side, q0, q1))
        self.g0 = {side: ctx.grip(side) for side in self.grips}
        self.n, self.k = n, 0

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        u = self.profile(self.k / self.n)
        for r in self.ramps:
            ctx.set_arm(r.side, r.q0 + u * (r.q1 - r.q0))
        for side, g in self.grips.items():
            ctx.set_grip(side, self.g0[side] + min(1.0, self.k / self.n) * (g - self.g0[side]))
        return self.k >= self.n


class ArmTo(Move):
    """One gripper to a goal solved once, nearest the current command, along a smoothstep joint ramp."""

    def __init__(self, side: str, goal: Goal, speed: float = 0.25, min_steps: int = 10) -> None:
        super().__init__(
            {side: goal}, speed=speed, joint_speed=1.5, min_steps=min_steps, profile=smoothstep, search=False
        )


class Line(Phase):
    """Move one or both grippers along straight Cartesian lines with IK at every step.

    ``speed`` is the mean speed (m/s) of the longer line; both arms arrive together. The
    orientation turns from the commanded one to the goal's (slerped, at most 1 rad/s) when
    ``turn``, else the goal's is held from the first step. With ``symmetric`` a two-finger grasp
    orientation may be reached with the fingers swapped, whichever is the shorter turn. Each
    step's IK runs at most ``ik_iters`` iterations; ``max_joint_step`` (rad), if set, bounds how
    far a joint's command moves in one step. ``correction`` adds a closed-loop offset to every
    step's point (zero here).
    """

    turn = True
    ik_iters, pos_tol, rot_tol = 30, 1e-4, 1e-3
    max_joint_step: float | None = None

    def __init__(
        self,
        goals: dict[str, Goal],
        speed: float = 0.06,
        min_steps: int = 5,
        symmetric: bool = True,
        profile: Profile = min_jerk,
    ) -> None:
        self.goals, self.speed, self.min_steps, self.symmetric = goals, speed, min_steps, symmetric
        self.profile = profile

    def begin(self, ctx: Ctx) -> None:
        self.lines: list[tuple[str, FloatArray, FloatArray, FloatArray, FloatArray]] = []
        n = self.min_steps
        for side, goal in self.goals.items():
            p1, goal_quat = goal(ctx)
            p0, r0 = ctx.commanded_pose(side)
            r1 = r0 if goal_quat is None else goal_quat
            if self.symmetric and quat_angle(r0, flipped(r1)) < quat_angle(r0, r1):
                r1 = flipped(r1)
            n = max(n, math.ceil(float(np.linalg.norm(p1 - p0)) / (self.speed * DT)))
            if self.turn:
                n = max(n, math.ceil(quat_angle(r0, r1) / (1.0 * DT)))
            self.lines.append((side, p0, r0, p1, r1))
        self.n, self.k = n, 0

    def blend(self) -> float:
        """Fraction of the line done after ``self.k`` of ``self.n`` steps."""
        return self.profile(self.k / self.n)

    def correction(self, ctx: Ctx) -> FloatArray:
        """An offset (m) added to this step's point by closed-loop subclasses; zero here."""
        return np.zeros(3)

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        u = self.blend()
        offset = self.correction(ctx)
        for side, p0, r0, p1, r1 in self.lines:
            quat = slerp(r0, r1, u) if self.turn else r1
            prev = ctx.arm(side)
            q = ctx.ik(side, p0 + u * (p1 - p0) + offset, quat, self.ik_iters, self.pos_tol, self.rot_tol)
            if self.max_joint_step is not None:
                # Never jump: a target at the edge of reach must not fling the arm.
                q = prev + np.clip(q - prev, -self.max_joint_step, self.max_joint_step)
            ctx.set_arm(side, q)
        return self.k >= self.n


class ArmLine(Line):
    """One gripper along a straight line at the goal's constant orientation, joint steps bounded (2 rad/s).

    Short lines (20 steps or fewer) run at constant speed, longer ones on a smoothstep.
    """

    turn = False
    ik_iters, pos_tol, rot_tol = 20, 2e-4, 2e-3
    max_joint_step = 0.04

    def __init__(self, side: str, goal: Goal, speed: float = 0.08) -> None:
        super().__init__({side: goal}, speed=speed, min_steps=2, symmetric=False, profile=smoothstep)

    def blend(self) -> float:
        return self.profile(self.k / self.n) if self.n > 20 else self.k / self.n


class Servo(Phase):
    """Drive one gripper so that an error read from the privileged state goes to zero.

    ``error(ctx)`` returns the world-frame displacement (m) the gripper should still make; each
    step the commanded grip site moves by ``gain`` times it, at most ``speed * DT``, orientation
    held. The phase ends when the error is under ``tol`` or after ``max_steps``.
    """

    def __init__(
        self,
        side: str,
        error: Callable[[Ctx], FloatArray],
        speed: float = 0.04,
        tol: float = 0.002,
        gain: float = 0.5,
        max_steps: int = 150,
    ) -> None:
        self.side, self.error, self.speed, self.tol, self.gain = side, error, speed, tol, gain
        self.max_steps = max_steps

    def begin(self, ctx: Ctx) -> None:
        self.k = 0
        self.quat = ctx.commanded_pose(self.side)[1]

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        err = np.asarray(self.error(ctx), dtype=np.float64)
        if float(np.linalg.norm(err)) < self.tol:
            return True
        delta = self.gain * err
        cap = self.speed * DT
        if float(np.linalg.norm(delta)) > cap:
            delta *= cap / float(np.linalg.norm(delta))
        p, _ = ctx.commanded_pose(self.side)
        ctx.set_arm(self.side, ctx.ik(self.side, p + delta, self.quat, 30, 1e-4, 1e-3))
        return self.k >= self.max_steps


class ArmJoints(Phase):
    """Move one arm to fixed joint angles (the start pose by default) along a smooth ramp of at most ``speed`` rad/s."""

    def __init__(
        self, side: str, joints: FloatArray | None = None, speed: float = 1.0, profile: Profile = smoothstep
    ) -> None:
        self.side = side
        self.joints = START_ARM_QPOS[:6].copy() if joints is None else np.asarray(joints, dtype=np.float64)
        self.speed, self.profile = speed, profile

    def begin(self, ctx: Ctx) -> None:
        self.q0 = ctx.arm(self.side)
        self.n = max(10, math.ceil(float(np.max(np.abs(self.joints - self.q0))) / (self.speed * DT)))
        self.k = 0

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        ctx.set_arm(self.side, self.q0 + self.profile(self.k / self.n) * (self.joints - self.q0))
        return self.k >= self.n


class Grip(Phase):
    """Ramp grippers to their values (0 closed, 1 open) over ``ramp`` steps, then hold for ``hold`` steps."""

    def __init__(self, grips: dict[str, float], ramp: int = 15, hold: int = 10, profile: Profile = linear) -> None:
        self.grips, self.ramp, self.hold, self.profile = grips, ramp, hold, profile

    def begin(self, ctx: Ctx) -> None:
        self.g0 = {side: ctx.grip(side) for side in self.grips}
        self.k = 0

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        u = self.profile(min(1.0, self.k / max(1, self.ramp)))
        for side, g in self.grips.items():
            ctx.set_grip(side, self.g0[side] + u * (g - self.g0[side]))
        return self.k >= self.ramp + self.hold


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
