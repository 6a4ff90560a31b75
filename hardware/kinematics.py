"""Forward kinematics of the two ViperX-300 arms in numpy: end-effector poses from joint angles.

One module for the simulated and the real robot, so ``Observation.ee_pose`` means the same on
both: the grip point between the finger pads (the sim's ``*_grip`` site) and the gripper's
orientation, in the robot's base frame (x forward, y left, z up, origin on the floor under the
base's centre), position in metres and quaternion w-first. The geometry is the arm model's
(``hardware.sim.model`` holds it as plain data; importing it loads no MuJoCo).
"""

from __future__ import annotations

import math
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
    """Hamilton product a * b of w-first quaternions."""
    aw, ax, ay, az = (float(v) for v in a)
    bw, bx, by, bz = (float(v) for v in b)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_rotate(q: FloatArray, v: Any) -> FloatArray:
    """The vector ``v`` rotated by the unit quaternion ``q`` (w-first)."""
    w, u = q[0], q[1:]
    v = np.asarray(v, dtype=np.float64)
    t = 2.0 * np.cross(u, v)
    out: FloatArray = v + w * t + np.cross(u, t)
    return out


def axis_angle_quat(axis: Any, angle: float) -> FloatArray:
    """Rotation by ``angle`` (rad) about the unit ``axis`` (w-first)."""
    s = math.sin(angle / 2.0)
    return np.array([math.cos(angle / 2.0), *(s * np.asarray(axis, dtype=np.float64))])


def arm_fk(side: str, joints: Any) -> EEPose:
    """The grip point's pose in the base frame for one arm's six joint angles (rad)."""
    if side not in SIDES:
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    q = np.asarray(joints, dtype=np.float64).reshape(-1)
    if q.shape != (6,):
        raise ValueError(f"arm_fk needs the arm's 6 joint angles, got shape {q.shape}")
    pos = arm_model.arm_mount(side).astype(np.float64)
    rot = np.array([1.0, 0.0, 0.0, 0.0])
    for link, angle in zip(arm_model.ARM_CHAIN, q):
        pos = pos + quat_rotate(rot, link.pos)
        rot = quat_mul(rot, axis_angle_quat(link.axis, float(angle)))
    pos = pos + quat_rotate(rot, (arm_model.GRIP_SITE_X, 0.0, 0.0))
    rot = rot / np.linalg.norm(rot)
    return EEPose(pos=pos, quat=-rot if rot[0] < 0 else rot)


def ee_poses(qpos14: Any) -> dict[str, EEPose]:
    """Both grippers' poses from the 14-entry joint vector (left 6 + gripper, right 6 + gripper)."""
    q = np.asarray(qpos14, dtype=np.float64).reshape(-1)
    if q.shape != (14,):
        raise ValueError(f"ee_poses needs the 14 joint entries, got shape {q.shape}")
    return {side: arm_fk(side, q[7 * i : 7 * i + 6]) for i, side in enumerate(SIDES)}
