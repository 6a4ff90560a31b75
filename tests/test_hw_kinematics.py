"""End-effector poses (``Observation.ee_pose``) from the numpy forward kinematics shared by the
simulated and the real robot: they match MuJoCo's grip sites in the base frame."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from hardware.interface import Action
from hardware.kinematics import arm_fk, arm_fk_many, ee_poses, quat_rotate
from hardware.sim import model as rm
from hardware.sim.robot import SimRobot


def _site_in_base(robot: SimRobot, side: str) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo's grip site pose expressed in the robot's base frame (position, rotation matrix)."""
    sid = robot.model.site(f"{side}_grip").id
    x, y, theta = robot.observe().base_pose
    c, s = math.cos(theta), math.sin(theta)
    world_from_base = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    pos = world_from_base.T @ (robot.data.site_xpos[sid] - np.array([x, y, 0.0]))
    mat = world_from_base.T @ robot.data.site_xmat[sid].reshape(3, 3)
    return pos, mat


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    return np.column_stack([quat_rotate(q, e) for e in np.eye(3)])


def _rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0)))


def test_ee_pose_matches_mujoco_grip_sites_within_a_millimetre_and_a_hundredth_radian() -> None:
    robot = SimRobot("transfer_cube", seed=0, render=False)
    rng = np.random.default_rng(7)
    lo = np.array([link.range[0] for link in rm.ARM_CHAIN])
    hi = np.array([link.range[1] for link in rm.ARM_CHAIN])
    worst_pos, worst_rot = 0.0, 0.0
    for trial in range(12):
        robot.reset(trial)
        # drive the base somewhere and the arms to random targets, so poses are not the start pose
        q = robot.observe().qpos.copy()
        for i in (0, 7):
            q[i : i + 6] = rng.uniform(0.6 * lo, 0.6 * hi)
        for _ in range(40):
            robot.act(Action(qpos=q, base_vel=np.array([0.3, 0.5])))
        obs = robot.observe()
        for side in ("left", "right"):
            want_pos, want_mat = _site_in_base(robot, side)
            got = obs.ee_pose[side]
            assert got.pos.shape == (3,) and got.quat.shape == (4,)
            assert got.quat[0] >= 0 and abs(np.linalg.norm(got.quat) - 1.0) < 1e-9
            worst_pos = max(worst_pos, float(np.linalg.norm(got.pos - want_pos)))
            worst_rot = max(worst_rot, _rotation_angle(_quat_matrix(got.quat), want_mat))
    assert worst_pos < 1e-3, worst_pos
    assert worst_rot < 1e-2, worst_rot


def test_the_start_pose_puts_both_grippers_ahead_of_their_mounts_mirrored() -> None:
    start = SimRobot("transfer_cube", seed=0, render=False).observe()
    left, right = start.ee_pose["left"], start.ee_pose["right"]
    assert left.pos[0] > rm.ARM_MOUNT_X and right.pos[0] > rm.ARM_MOUNT_X
    assert left.pos[1] == pytest.approx(-right.pos[1]) and left.pos[1] > 0
    np.testing.assert_allclose(left.quat, right.quat, atol=1e-12)


def test_bad_joint_vectors_get_clear_errors() -> None:
    with pytest.raises(ValueError, match="6 joint angles"):
        arm_fk("left", np.zeros(7))
    with pytest.raises(ValueError, match="'left' or 'right'"):
        arm_fk("middle", np.zeros(6))
    with pytest.raises(ValueError, match="14 joint entries"):
        ee_poses(np.zeros(12))


def test_many_poses_at_once_are_the_single_pose_results_exactly() -> None:
    rng = np.random.default_rng(3)
    joints = rng.uniform(-3.0, 3.0, size=(64, 6))
    for side in ("left", "right"):
        pos, quat = arm_fk_many(side, joints)
        assert pos.shape == (64, 3) and quat.shape == (64, 4)
        for k in range(len(joints)):
            one = arm_fk(side, joints[k])
            np.testing.assert_array_equal(pos[k], one.pos)
            np.testing.assert_array_equal(quat[k], one.quat)
        assert np.all(quat[:, 0] >= 0) and np.allclose(np.linalg.norm(quat, axis=1), 1.0)
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
        arm_fk_many("left", np.zeros(6))
    with pytest.raises(ValueError, match="side must be"):
        arm_fk_many("middle", np.zeros((2, 6)))
