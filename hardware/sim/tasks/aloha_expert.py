"""Scripted bimanual motions for the two ALOHA tasks (``transfer_cube``, ``insertion``).

A controller is a list of phases planned from the first observation it gets. A phase moves
either or both grippers at once: to a pose solved once and played as a smooth joint ramp
(``Move``, for free-space travel), along a straight Cartesian line with IK at every step
(``Line``, near contact), or towards a goal re-read from the privileged state at every step
(``Servo``, for the final alignment of an insertion). Goals are functions of the observation,
evaluated when their phase begins, so a controller started from any state plans from that
state. Kinematics come from the controller's own copy of the robot (``hardware.sim.ik``).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from hardware.interface import DT, GRIPPER_INDICES, Action, FloatArray, Observation
from hardware.sim import model as rm
from hardware.sim.ik import ArmKinematics, quat_angle, quat_from_axes, quat_mul
from hardware.sim.tasks.base import SubtaskController

SIDES = rm.SIDES
OPEN = 1.0
CLOSED = 0.0


def slerp(q0: FloatArray, q1: FloatArray, u: float) -> FloatArray:
    """Spherical interpolation between unit quaternions (w-first), the short way round."""
    a = np.asarray(q0, dtype=np.float64)
    b = np.asarray(q1, dtype=np.float64)
    dot = float(a @ b)
    if dot < 0.0:
        b, dot = -b, -dot
    if dot > 0.9995:
        out = a + u * (b - a)
        return out / np.linalg.norm(out)
    theta = math.acos(min(1.0, dot))
    s = math.sin(theta)
    return (math.sin((1.0 - u) * theta) * a + math.sin(u * theta) * b) / s


def quat_to_mat(quat: FloatArray) -> FloatArray:
    """3x3 rotation matrix of a w-first quaternion."""
    w, x, y, z = (float(v) for v in np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def smooth(u: float) -> float:
    """Minimum-jerk blend on [0, 1] (zero velocity and acceleration at both ends)."""
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)


def flipped(quat: FloatArray) -> FloatArray:
    """The same two-finger grasp with the fingers swapped: turned half a turn about the approach (x) axis."""
    return quat_mul(quat, np.array([0.0, 1.0, 0.0, 0.0]))


def down_quat(finger_axis: Sequence[float] | FloatArray) -> FloatArray:
    """Gripper pointing straight down with its fingers closing along the horizontal ``finger_axis``."""
    return quat_from_axes((0.0, 0.0, -1.0), finger_axis)


def box_finger_axis(
    quat: FloatArray, prefer: Sequence[float] | FloatArray = (1.0, 0.0, 0.0), axes: Sequence[int] = (0, 1)
) -> FloatArray:
    """A horizontal direction to close fingers along for a box lying with orientation ``quat``.

    Of the box's local ``axes`` (face normals), the one nearest to ``prefer`` (in either sign),
    flattened onto the table plane: a top-down pinch across two opposite faces.
    """
    rot = quat_to_mat(quat)
    want = np.asarray(prefer, dtype=np.float64)
    best = max(axes, key=lambda k: abs(float(rot[:2, k] @ want[:2])) / max(1e-9, float(np.linalg.norm(rot[:2, k]))))
    axis = np.array([rot[0, best], rot[1, best], 0.0])
    if float(axis @ want) < 0.0:
        axis = -axis
    return axis / np.linalg.norm(axis)


class Ctx:
    """What the phases of one controller share: the command being built, the kinematics, the observation."""

    def __init__(self, kin: ArmKinematics, obs: Observation) -> None:
        self.kin = kin
        self.obs = obs
        self.cmd = np.asarray(obs.qpos, dtype=np.float64).copy()
        for g in GRIPPER_INDICES:
            # A gripper that is not wide open is holding something (or meant to): keep squeezing.
            self.cmd[g] = OPEN if obs.qpos[g] > 0.9 else CLOSED

    @property
    def base_pose(self) -> FloatArray:
        return np.asarray(self.obs.base_pose, dtype=np.float64)

    def arm(self, side: str) -> FloatArray:
        i = SIDES.index(side)
        return self.cmd[7 * i : 7 * i + 6].copy()

    def set_arm(self, side: str, q: FloatArray) -> None:
        i = SIDES.index(side)
        self.cmd[7 * i : 7 * i + 6] = q

    def grip(self, side: str) -> float:
        return float(self.cmd[7 * SIDES.index(side) + 6])

    def set_grip(self, side: str, g: float) -> None:
        self.cmd[7 * SIDES.index(side) + 6] = g

    def commanded_pose(self, side: str) -> tuple[FloatArray, FloatArray]:
        """Grip-site position and orientation that the current joint command asks for."""
        return self.kin.fk(side, self.arm(side), self.base_pose)

    def measured_pose(self, side: str) -> tuple[FloatArray, FloatArray]:
        """Grip-site position and orientation of the measured joints."""
        i = SIDES.index(side)
        return self.kin.fk(side, self.obs.qpos[7 * i : 7 * i + 6], self.base_pose)

    def object(self, name: str) -> FloatArray:
        """Privileged pose (position, w-first quaternion) of a free object."""
        assert self.obs.sim is not None
        return np.asarray(self.obs.sim.object_poses[name], dtype=np.float64)

    def solve(
        self, side: str, pos: FloatArray, quat: FloatArray, symmetric: bool = True
    ) -> tuple[FloatArray, FloatArray]:
        """Six joints for a grip-site pose, and the orientation they reach.

        Several IK seeds are tried (and, if ``symmetric``, both finger orderings of the grasp);
        an accurate solution with the least joint travel from the current command wins.
        """
        now = self.arm(side)
        best: tuple[float, FloatArray, FloatArray] | None = None
        for target in (quat, flipped(quat)) if symmetric else (quat,):
            for seed in self.seeds(side, pos):
                res = self.kin.solve(
                    side, pos, target, q_init=seed, base_pose=self.base_pose, pos_tol=3e-4, rot_tol=3e-3
                )
                score = res.pos_err * 100.0 + res.rot_err * 10.0 + 0.02 * float(np.abs(res.q - now).sum())
                if best is None or score < best[0]:
                    best = (score, res.q, target)
        assert best is not None
        return best[1], best[2]

    def seeds(self, side: str, pos: FloatArray) -> list[FloatArray]:
        """IK starting points: the current command, and a posture pointing the arm at the target."""
        mount = rm.base_to_world(self.base_pose, rm.arm_mount(side))
        heading = math.atan2(float(pos[1] - mount[1]), float(pos[0] - mount[0])) - float(self.base_pose[2])
        out = [self.arm(side)]
        for roll in (0.0, math.pi / 2, -math.pi / 2, math.pi):
            out.append(np.array([heading, 0.0, 0.2, 0.0, 1.2, roll]))
        return out


Goal = Callable[[Ctx], tuple[FloatArray, FloatArray]]
"""A gripper goal read from the context when its phase begins: world position and quaternion."""


class Phase(abc.ABC):
    """One step of a script: ``begin`` once, then ``step`` every control step until it returns True."""

    def begin(self, ctx: Ctx) -> None:  # noqa: B027 - optional hook
        """Plan this phase from the current observation."""

    @abc.abstractmethod
    def step(self, ctx: Ctx) -> bool:
        """Write this step's command into ``ctx``; True when the phase is over."""


@dataclass
class _Ramp:
    side: str
    q0: FloatArray
    q1: FloatArray


class Move(Phase):
    """Carry one or both grippers to their goals along smooth joint ramps (free-space travel).

    ``speed`` bounds the mean Cartesian speed (m/s) and ``joint_speed`` the mean joint speed
    (rad/s); grippers named in ``grips`` ramp to their value over the same time.
    """

    def __init__(
        self,
        goals: dict[str, Goal],
        grips: dict[str, float] | None = None,
        speed: float = 0.3,
        joint_speed: float = 1.2,
        min_steps: int = 10,
    ) -> None:
        self.goals, self.grips = goals, grips or {}
        self.speed, self.joint_speed, self.min_steps = speed, joint_speed, min_steps

    def begin(self, ctx: Ctx) -> None:
        self.ramps: list[_Ramp] = []
        n = self.min_steps
        for side, goal in self.goals.items():
            pos, quat = goal(ctx)
            q1, _ = ctx.solve(side, pos, quat)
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
        u = smooth(self.k / self.n)
        for r in self.ramps:
            ctx.set_arm(r.side, r.q0 + u * (r.q1 - r.q0))
        for side, g in self.grips.items():
            ctx.set_grip(side, self.g0[side] + min(1.0, self.k / self.n) * (g - self.g0[side]))
        return self.k >= self.n


class Line(Phase):
    """Move one or both grippers along straight Cartesian lines, orientation slerped, IK every step.

    ``speed`` is the mean speed (m/s) of the longer line; both arms arrive together. With
    ``symmetric`` a two-finger grasp orientation may be reached with the fingers swapped,
    whichever is the shorter turn.
    """

    def __init__(self, goals: dict[str, Goal], speed: float = 0.06, min_steps: int = 5, symmetric: bool = True) -> None:
        self.goals, self.speed, self.min_steps, self.symmetric = goals, speed, min_steps, symmetric

    def begin(self, ctx: Ctx) -> None:
        self.lines: list[tuple[str, FloatArray, FloatArray, FloatArray, FloatArray]] = []
        n = self.min_steps
        for side, goal in self.goals.items():
            p1, r1 = goal(ctx)
            p0, r0 = ctx.commanded_pose(side)
            if self.symmetric and quat_angle(r0, flipped(r1)) < quat_angle(r0, r1):
                r1 = flipped(r1)
            n = max(
                n,
                math.ceil(float(np.linalg.norm(p1 - p0)) / (self.speed * DT)),
                math.ceil(quat_angle(r0, r1) / (1.0 * DT)),
            )
            self.lines.append((side, p0, r0, p1, r1))
        self.n, self.k = n, 0

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        u = smooth(self.k / self.n)
        for side, p0, r0, p1, r1 in self.lines:
            res = ctx.kin.solve(
                side,
                p0 + u * (p1 - p0),
                slerp(r0, r1, u),
                q_init=ctx.arm(side),
                base_pose=ctx.base_pose,
                max_iter=30,
                pos_tol=1e-4,
                rot_tol=1e-3,
            )
            ctx.set_arm(side, res.q)
        return self.k >= self.n


class Grip(Phase):
    """Ramp grippers to their values (0 closed, 1 open) over ``ramp`` steps, then hold for ``hold`` steps."""

    def __init__(self, grips: dict[str, float], ramp: int = 15, hold: int = 10) -> None:
        self.grips, self.ramp, self.hold = grips, ramp, hold

    def begin(self, ctx: Ctx) -> None:
        self.g0 = {side: ctx.grip(side) for side in self.grips}
        self.k = 0

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        u = min(1.0, self.k / max(1, self.ramp))
        for side, g in self.grips.items():
            ctx.set_grip(side, self.g0[side] + u * (g - self.g0[side]))
        return self.k >= self.ramp + self.hold


class Servo(Phase):
    """Drive one gripper so that an error read from the privileged state goes to zero.

    ``error(ctx)`` returns the world-frame displacement (m) the gripper should still make; each
    step the commanded grip site moves by at most ``speed * DT`` along it (orientation held).
    The phase ends when the error is under ``tol`` or after ``max_steps``.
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
        self.side, self.error, self.speed, self.tol, self.gain, self.max_steps = (
            side,
            error,
            speed,
            tol,
            gain,
            max_steps,
        )

    def begin(self, ctx: Ctx) -> None:
        self.k = 0
        self.quat = ctx.commanded_pose(self.side)[1]

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        err = np.asarray(self.error(ctx), dtype=np.float64)
        dist = float(np.linalg.norm(err))
        if dist < self.tol:
            return True
        delta = self.gain * err
        cap = self.speed * DT
        if float(np.linalg.norm(delta)) > cap:
            delta *= cap / float(np.linalg.norm(delta))
        p, _ = ctx.commanded_pose(self.side)
        res = ctx.kin.solve(
            self.side,
            p + delta,
            self.quat,
            q_init=ctx.arm(self.side),
            base_pose=ctx.base_pose,
            max_iter=30,
            pos_tol=1e-4,
            rot_tol=1e-3,
        )
        ctx.set_arm(self.side, res.q)
        return self.k >= self.max_steps


class Wait(Phase):
    """Hold the command for ``steps`` control steps (let contacts settle)."""

    def __init__(self, steps: int) -> None:
        self.steps = steps

    def begin(self, ctx: Ctx) -> None:
        self.k = 0

    def step(self, ctx: Ctx) -> bool:
        self.k += 1
        return self.k >= self.steps


class PhaseController(SubtaskController):
    """A controller that plans phases from its first observation and plays them.

    Called again after its last phase (its subtask is evidently not done yet: a grasp missed,
    a peg stuck at the mouth), it plans afresh from the state it now finds, keeping its
    command, up to ``attempts`` plans in all; after that it holds the last command.
    """

    attempts: int = 3

    def __init__(self) -> None:
        self._kin: ArmKinematics | None = None
        self.reset()

    def reset(self) -> None:
        self._ctx: Ctx | None = None
        self._phases: list[Phase] = []
        self._i = 0
        self._begun = False
        self.plans = 0

    @abc.abstractmethod
    def plan(self, ctx: Ctx) -> list[Phase]:
        """The phases of this subtask, from the state in ``ctx.obs``."""

    @property
    def finished(self) -> bool:
        """True once every phase of the last allowed plan has run."""
        return self._ctx is not None and self._i >= len(self._phases) and self.plans >= self.attempts

    @property
    def settled(self) -> bool:
        """Not started, or every phase of the current plan has run."""
        return self._ctx is None or self._i >= len(self._phases)

    def _replan(self, ctx: Ctx) -> None:
        self._phases = self.plan(ctx)
        self._i = 0
        self._begun = False
        self.plans += 1

    def act(self, obs: Observation) -> Action:
        if obs.sim is None:
            raise ValueError(f"{type(self).__name__} is a simulated expert: it needs obs.sim (privileged state)")
        if self._kin is None:
            self._kin = ArmKinematics()
        if self._ctx is None:
            self._ctx = Ctx(self._kin, obs)
            self._replan(self._ctx)
        ctx = self._ctx
        ctx.obs = obs
        if self._i >= len(self._phases) and self.plans < self.attempts:
            self._replan(ctx)
        if self._i < len(self._phases):
            phase = self._phases[self._i]
            if not self._begun:
                phase.begin(ctx)
                self._begun = True
            if phase.step(ctx):
                self._i += 1
                self._begun = False
        return Action(qpos=ctx.cmd.copy(), base_vel=np.zeros(2))
