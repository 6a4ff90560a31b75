"""Arm kinematics the scripted experts share: forward kinematics, damped-least-squares IK, trajectories.

``ArmKinematics`` holds its own compiled copy of the bare RoboMatch model and its own
``MjData``; it never touches a robot's simulation, so an expert controller can plan from an
observation alone. Targets are the ``<side>_grip`` site (the pinch point between the finger
pads), in world coordinates for a given base pose, or in the base frame (``frame="base"``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from hardware.interface import FloatArray
from hardware.kinematics import quat_mul
from hardware.sim import model as rm
from hardware.sim.model import Vec

if TYPE_CHECKING:
    import mujoco


@functools.cache
def _bare_model_xml() -> str:
    return rm.build_mjcf()


def top_down_quat(yaw: float = 0.0) -> FloatArray:
    """Gripper orientation pointing straight down, fingers closing along the horizontal direction ``yaw + pi/2``.

    The gripper's x axis (the approach direction) is world -z and its y axis (the finger slide
    direction) is (-sin yaw, cos yaw, 0). With ``yaw`` = the base heading, the fingers close
    sideways across the robot.
    """
    x_axis = np.array([0.0, 0.0, -1.0])
    y_axis = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    return quat_from_axes(x_axis, y_axis)


def quat_from_axes(x_axis: Vec, y_axis: Vec) -> FloatArray:
    """The w-first quaternion of the frame whose x and y axes are given (y is orthogonalised)."""
    x = np.asarray(x_axis, dtype=np.float64)
    x = x / np.linalg.norm(x)
    y = np.asarray(y_axis, dtype=np.float64)
    y = y - x * float(x @ y)
    y = y / np.linalg.norm(y)
    z = np.cross(x, y)
    mat = np.stack([x, y, z], axis=1)
    return mat_to_quat(mat)


def mat_to_quat(mat: FloatArray) -> FloatArray:
    """Rotation matrix -> unit quaternion, w-first, w >= 0."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(mat, dtype=np.float64).reshape(9))
    return -q if q[0] < 0 else q


def yaw_quat(yaw: float) -> FloatArray:
    """Rotation by ``yaw`` about world z (w-first)."""
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def quat_angle(a: Vec, b: Vec) -> float:
    """Angle (rad) of the rotation between two unit quaternions."""
    dot = abs(float(np.dot(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))))
    return 2.0 * math.acos(min(1.0, dot))


@dataclass(frozen=True)
class IKResult:
    """An IK solution: the six arm joints, whether it met the tolerances, the residual errors."""

    q: FloatArray
    ok: bool
    pos_err: float
    rot_err: float
    iterations: int


class ArmKinematics:
    """Forward and inverse kinematics of both arms on a private copy of the model."""

    def __init__(self, model: mujoco.MjModel | None = None) -> None:
        import mujoco

        self._mj = mujoco
        self.model = model if model is not None else mujoco.MjModel.from_xml_string(_bare_model_xml())
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qadr: dict[str, list[int]] = {}
        self._dadr: dict[str, list[int]] = {}
        self._lo: dict[str, FloatArray] = {}
        self._hi: dict[str, FloatArray] = {}
        self._site: dict[str, int] = {}
        for side in rm.SIDES:
            joints = [m.joint(f"{side}_{j}") for j in rm.ARM_JOINT_NAMES]
            self._qadr[side] = [int(j.qposadr[0]) for j in joints]
            self._dadr[side] = [int(j.dofadr[0]) for j in joints]
            self._lo[side] = np.array([m.jnt_range[j.id][0] for j in joints])
            self._hi[side] = np.array([m.jnt_range[j.id][1] for j in joints])
            self._site[side] = int(m.site(f"{side}_grip").id)
        self._base_qadr = [int(m.joint(n).qposadr[0]) for n in ("base_x", "base_y", "base_yaw")]
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))

    def limits(self, side: str) -> tuple[FloatArray, FloatArray]:
        """Lower and upper joint limits of one arm's six joints."""
        return self._lo[side].copy(), self._hi[side].copy()

    def _set(self, side: str, q: Vec, base_pose: Vec) -> None:
        d = self.data
        for adr, val in zip(self._base_qadr, base_pose):
            d.qpos[adr] = float(val)
        for adr, val in zip(self._qadr[side], q):
            d.qpos[adr] = float(val)
        self._mj.mj_kinematics(self.model, d)
        self._mj.mj_comPos(self.model, d)

    def fk(self, side: str, q: Vec, base_pose: Vec = (0.0, 0.0, 0.0)) -> tuple[FloatArray, FloatArray]:
        """World position and orientation (w-first) of the grip site for joints ``q``."""
        self._set(side, q, base_pose)
        sid = self._site[side]
        return self.data.site_xpos[sid].copy(), mat_to_quat(self.data.site_xmat[sid].reshape(3, 3))

    def solve(
        self,
        side: str,
        pos: Vec,
        quat: Vec | None = None,
        q_init: Vec | None = None,
        base_pose: Vec = (0.0, 0.0, 0.0),
        frame: str = "world",
        pos_tol: float = 1e-3,
        rot_tol: float = 1e-2,
        max_iter: int = 200,
        damping: float = 1e-2,
    ) -> IKResult:
        """Joints that put the grip site at ``pos`` (and orientation ``quat`` if given).

        ``frame="base"`` reads ``pos`` and ``quat`` in the base frame at ``base_pose``.
        Damped least squares on MuJoCo's site Jacobian, joint limits enforced at every step.
        A large change of orientation is approached through intermediate orientations (steps
        of at most 0.4 rad from the pose at ``q_init``), so the solution stays on the branch
        nearest ``q_init`` instead of flipping the forearm roll and wrist rotate by pi.
        """
        if side not in rm.SIDES:
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        if frame not in ("world", "base"):
            raise ValueError(f"frame must be 'world' or 'base', got {frame!r}")
        target = np.asarray(pos, dtype=np.float64)
        target_q = None if quat is None else np.asarray(quat, dtype=np.float64) / np.linalg.norm(quat)
        if frame == "base":
            target = rm.base_to_world(base_pose, target)
            if target_q is not None:
                target_q = quat_mul(yaw_quat(float(base_pose[2])), target_q)
        q_start = np.clip(
            np.array(rm.START_ARM_JOINTS if q_init is None else q_init, dtype=np.float64),
            self._lo[side],
            self._hi[side],
        )
        args = (base_pose, pos_tol, rot_tol, max_iter, damping)
        # Candidate branches: straight from q_init; through intermediate orientations; and from a
        # seed with the waist turned towards the target, the forearm roll / wrist rotate at zero and the
        # wrist level, pitched down or pitched up.
        seeds = [q_start]
        if target_q is not None:
            p0, quat0 = self.fk(side, q_start, base_pose)
            n = int(math.ceil(quat_angle(quat0, target_q) / 0.4))
            q = q_start.copy()
            for k in range(1, n):
                f = k / n
                q = self._dls(
                    side, p0 + f * (target - p0), slerp(quat0, target_q, f), q, base_pose, 1e-2, 5e-2, 50, damping
                )[0]
            seeds.append(q)
        mount = rm.base_to_world(base_pose, rm.arm_mount(side))
        seed = q_start.copy()
        seed[0] = math.atan2(target[1] - mount[1], target[0] - mount[0]) - float(base_pose[2])
        seed[3] = seed[5] = 0.0
        for wrist in (seed[4], 1.2, -1.2):
            seed[4] = wrist
            seeds.append(np.clip(seed, self._lo[side], self._hi[side]))
        best: IKResult | None = None
        for seed_q in seeds:
            q, pos_err, rot_err, it = self._dls(side, target, target_q, seed_q, *args)
            res = IKResult(
                q=q, ok=pos_err < pos_tol * 5 and rot_err < rot_tol * 5, pos_err=pos_err, rot_err=rot_err, iterations=it
            )
            if best is None or _better(res, best, q_start):
                best = res
        assert best is not None
        return best

    def _dls(
        self,
        side: str,
        target: FloatArray,
        target_q: FloatArray | None,
        q: FloatArray,
        base_pose: Vec,
        pos_tol: float,
        rot_tol: float,
        max_iter: int,
        damping: float,
    ) -> tuple[FloatArray, float, float, int]:
        lo, hi = self._lo[side], self._hi[side]
        dofs = self._dadr[side]
        sid = self._site[side]
        d = self.data
        err_q = np.zeros(3)
        neg = np.zeros(4)
        cur = np.zeros(4)
        dq_quat = np.zeros(4)
        pos_err = rot_err = float("inf")
        q = q.copy()
        it = 0
        while it < max_iter:
            it += 1
            self._set(side, q, base_pose)
            e_pos = target - d.site_xpos[sid]
            pos_err = float(np.linalg.norm(e_pos))
            rows = [e_pos]
            self._mj.mj_jacSite(self.model, d, self._jacp, self._jacr, sid)
            jac = [self._jacp[:, dofs]]
            if target_q is not None:
                self._mj.mju_mat2Quat(cur, d.site_xmat[sid])
                self._mj.mju_negQuat(neg, cur)
                self._mj.mju_mulQuat(dq_quat, target_q, neg)
                self._mj.mju_quat2Vel(err_q, dq_quat, 1.0)
                rot_err = float(np.linalg.norm(err_q))
                rows.append(0.3 * err_q)
                jac.append(0.3 * self._jacr[:, dofs])
            else:
                rot_err = 0.0
            if pos_err < pos_tol and rot_err < rot_tol:
                break
            e = np.concatenate(rows)
            j = np.vstack(jac)
            dq = j.T @ np.linalg.solve(j @ j.T + damping**2 * np.eye(j.shape[0]), e)
            step = float(np.max(np.abs(dq)))
            if step > 0.3:
                dq *= 0.3 / step
            q = np.clip(q + dq, lo, hi)
        return q, pos_err, rot_err, it


def _better(a: IKResult, b: IKResult, q_ref: FloatArray) -> bool:
    """Prefer a solution that meets the tolerances, then the one nearest ``q_ref``, then the smaller error."""
    if a.ok != b.ok:
        return a.ok
    if a.ok:
        return float(np.abs(a.q - q_ref).sum()) < float(np.abs(b.q - q_ref).sum())
    return a.pos_err + 0.1 * a.rot_err < b.pos_err + 0.1 * b.rot_err


def slerp(a: Vec, b: Vec, s: float) -> FloatArray:
    """Spherical interpolation between unit quaternions (shortest way), s in [0, 1]."""
    qa = np.asarray(a, dtype=np.float64)
    qb = np.asarray(b, dtype=np.float64)
    dot = float(qa @ qb)
    if dot < 0:
        qb, dot = -qb, -dot
    if dot > 0.9995:
        out = qa + s * (qb - qa)
        return out / np.linalg.norm(out)
    theta = math.acos(dot)
    return (math.sin((1 - s) * theta) * qa + math.sin(s * theta) * qb) / math.sin(theta)


def min_jerk(q0: Vec, q1: Vec, n: int) -> FloatArray:
    """``n`` waypoints from q0 (exclusive) to q1 (inclusive) on a minimum-jerk time profile, shape (n, dim)."""
    a = np.asarray(q0, dtype=np.float64)
    b = np.asarray(q1, dtype=np.float64)
    n = max(1, int(n))
    s = np.arange(1, n + 1) / n
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    return a[None, :] + blend[:, None] * (b - a)[None, :]


def linear(q0: Vec, q1: Vec, n: int) -> FloatArray:
    """``n`` evenly spaced waypoints from q0 (exclusive) to q1 (inclusive), shape (n, dim)."""
    a = np.asarray(q0, dtype=np.float64)
    b = np.asarray(q1, dtype=np.float64)
    n = max(1, int(n))
    s = np.arange(1, n + 1) / n
    return a[None, :] + s[:, None] * (b - a)[None, :]


def steps_for(q0: Vec, q1: Vec, max_speed: float = 1.0, dt: float = 0.02, minimum: int = 5) -> int:
    """Control steps for a min-jerk move whose peak joint speed stays under ``max_speed`` rad/s."""
    dist = float(np.max(np.abs(np.asarray(q1, dtype=np.float64) - np.asarray(q0, dtype=np.float64))))
    # A min-jerk profile peaks at 1.875 x the mean speed.
    return max(minimum, int(math.ceil(1.875 * dist / (max_speed * dt))))
