"""Orientations the experts aim grippers with: w-first unit quaternions, as in ``hardware.sim.ik``.

A gripper's frame has its approach direction along x and its fingers closing along y. These
helpers build the grasps the tasks use (top-down pinches across a box's faces) and read the
headings of the objects they grasp.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from hardware.interface import FloatArray
from hardware.sim.ik import quat_from_axes, quat_mul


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


def quat_yaw(quat: FloatArray) -> float:
    """Heading (rotation about world z) of a w-first quaternion."""
    w, x, y, z = (float(v) for v in quat)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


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
