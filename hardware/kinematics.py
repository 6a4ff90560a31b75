"""Forward kinematics of the two ViperX-300 arms in numpy: end-effector poses from joint angles.

One module for the simulated and the real robot, so ``Observation.ee_pose`` means the same on
both: the grip point between the finger pads (the sim's ``*_grip`` site) and the gripper's
orientation, in the robot's base frame (x forward, y left, z up, origin on the floor under the
base's centre), position in metres and quaternion w-first. The geometry is the arm model's
(``hardware.sim.model`` holds it as plain data; importing it loads no MuJoCo).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hardware.sim import model as arm_model

FloatArray = NDArray[np.float64]

SIDES = ("left", "right")


@dataclass(frozen=True)
class EEPose:
    """A gripper's pose in the base frame: ``pos`` (3,) in m, ``quat`` (4,) w-first, unit, w >= 0."""

    pos: FloatArray
    quat: FloatArray


def quat_mul(a: Any, b: Any) -> FloatArray:
    """Hamilton product a * b of w-first quaternions (each (4,) or (N, 4), broadcast)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out: FloatArray = np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )
    return out


def _cross(u: FloatArray, v: FloatArray) -> FloatArray:
    """u x v over the last axis (3), broadcast; written out: ``np.cross`` costs ~10 us a call."""
    ux, uy, uz = u[..., 0], u[..., 1], u[..., 2]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    out: FloatArray = np.stack([uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx], axis=-1)
    return out


def quat_rotate(q: Any, v: Any) -> FloatArray:
    """The vector ``v`` rotated by the unit quaternion ``q`` (w-first); ``q`` (4,) or (N, 4), ``v``
    (3,) or (N, 3), broadcast."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * _cross(u, v)
    out: FloatArray = v + w * t + _cross(u, t)
    return out


def axis_angle_quat(axis: Any, angle: Any) -> FloatArray:
    """Rotation by ``angle`` (rad; a number, (4,) out, or (N,), (N, 4) out) about the unit ``axis`` (w-first)."""
    half = np.asarray(angle, dtype=np.float64) / 2.0
    s = np.sin(half)[..., None]
    out: FloatArray = np.concatenate([np.cos(half)[..., None], s * np.asarray(axis, dtype=np.float64)], axis=-1)
    return out


def arm_fk_many(side: str, joints: Any) -> tuple[FloatArray, FloatArray]:
    """``arm_fk`` for many joint vectors at once: (N, 6) angles -> positions (N, 3) and unit
    quaternions (N, 4, w-first, w >= 0) of the grip point in the base frame. What turning a
    recorded episode into gripper-frame targets needs, one numpy pass per link instead of one
    Python loop per step."""
    if side not in SIDES:
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    q = np.asarray(joints, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 6:
        raise ValueError(f"arm_fk_many needs (N, 6) joint angles, got shape {q.shape}")
    n = q.shape[0]
    pos = np.broadcast_to(arm_model.arm_mount(side).astype(np.float64), (n, 3))
    rot = np.broadcast_to(np.array([1.0, 0.0, 0.0, 0.0]), (n, 4))
    for k, link in enumerate(arm_model.ARM_CHAIN):
        pos = pos + quat_rotate(rot, link.pos)
        rot = quat_mul(rot, axis_angle_quat(link.axis, q[:, k]))
    pos = pos + quat_rotate(rot, (arm_model.GRIP_SITE_X, 0.0, 0.0))
    rot = rot / np.linalg.norm(rot, axis=1, keepdims=True)
    rot = np.where(rot[:, :1] < 0, -rot, rot)
    return pos, rot


def arm_fk(side: str, joints: Any) -> EEPose:
    """The grip point's pose in the base frame for one arm's six joint angles (rad)."""
    q = np.asarray(joints, dtype=np.float64).reshape(-1)
    if q.shape != (6,):
        raise ValueError(f"arm_fk needs the arm's 6 joint angles, got shape {q.shape}")
    pos, quat = arm_fk_many(side, q[None])
    return EEPose(pos=pos[0], quat=quat[0])


def ee_poses(qpos14: Any) -> dict[str, EEPose]:
    """Both grippers' poses from the 14-entry joint vector (left 6 + gripper, right 6 + gripper)."""
    q = np.asarray(qpos14, dtype=np.float64).reshape(-1)
    if q.shape != (14,):
        raise ValueError(f"ee_poses needs the 14 joint entries, got shape {q.shape}")
    return {side: arm_fk(side, q[7 * i : 7 * i + 6]) for i, side in enumerate(SIDES)}
