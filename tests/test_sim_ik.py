"""Arm kinematics for experts: IK reaches reachable poses, in world or base frame, on a private model."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from hardware.sim import model as rm
from hardware.sim.ik import ArmKinematics, min_jerk, quat_angle, steps_for, top_down_quat


@pytest.fixture(scope="module")
def kin() -> ArmKinematics:
    return ArmKinematics()


@pytest.mark.parametrize("side", ["left", "right"])
def test_ik_recovers_random_reachable_poses(kin: ArmKinematics, side: str) -> None:
    rng = np.random.default_rng(0)
    lo, hi = kin.limits(side)
    start = np.array(rm.START_ARM_JOINTS)
    for _ in range(8):
        q_true = np.clip(start + rng.uniform(-0.5, 0.5, 6), lo, hi)
        pos, quat = kin.fk(side, q_true)
        res = kin.solve(side, pos, quat, q_init=start)
        assert res.ok, res
        got_pos, got_quat = kin.fk(side, res.q)
        assert np.linalg.norm(got_pos - pos) < 2e-3
        assert quat_angle(got_quat, quat) < 0.02
        assert np.all(res.q >= lo - 1e-12) and np.all(res.q <= hi + 1e-12)


def test_top_down_grasp_over_the_table_in_base_frame(kin: ArmKinematics) -> None:
    base_pose = (1.0, -2.0, 0.7)
    target_base = rm.aloha_to_base(0.1, 0.5, 0.03)
    res = kin.solve("right", target_base, top_down_quat(0.0), base_pose=base_pose, frame="base")
    assert res.ok, res
    pos, quat = kin.fk("right", res.q, base_pose=base_pose)
    np.testing.assert_allclose(pos, rm.base_to_world(base_pose, target_base), atol=2e-3)
    # the approach axis (gripper x) points straight down in the world
    w, x, y, z = quat
    x_axis = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
    assert x_axis[2] < -0.99


def test_unreachable_target_is_reported_not_ok(kin: ArmKinematics) -> None:
    res = kin.solve("left", (3.0, 0.0, 1.0))
    assert not res.ok and res.pos_err > 1.0


def test_bad_side_and_frame_are_refused(kin: ArmKinematics) -> None:
    with pytest.raises(ValueError, match="left' or 'right"):
        kin.solve("middle", (0.5, 0, 1))
    with pytest.raises(ValueError, match="world' or 'base"):
        kin.solve("left", (0.5, 0, 1), frame="tool")


def test_frame_conversions_round_trip() -> None:
    pose = (0.3, -0.4, 2.5)
    p = np.array([0.2, 0.7, 1.1])
    np.testing.assert_allclose(rm.world_to_base(pose, rm.base_to_world(pose, p)), p, atol=1e-12)
    assert rm.base_to_world((0, 0, math.pi / 2), (1, 0, 0))[1] == pytest.approx(1.0)


def test_min_jerk_trajectory_ends_exactly_and_is_monotone() -> None:
    traj = min_jerk([0.0, 1.0], [1.0, -1.0], 20)
    assert traj.shape == (20, 2)
    np.testing.assert_allclose(traj[-1], [1.0, -1.0])
    assert np.all(np.diff(traj[:, 0]) > 0) and np.all(np.diff(traj[:, 1]) < 0)
    n = steps_for([0.0], [1.0], max_speed=1.0)
    assert np.max(np.abs(np.diff(min_jerk([0.0], [1.0], n)[:, 0]))) / 0.02 <= 1.0 + 1e-9


def test_controllers_plan_on_their_own_copy_not_the_robots_data() -> None:
    from hardware.sim.robot import SimRobot

    robot = SimRobot("clean_trash", seed=4, render=False)
    obs = robot.observe()
    before = (robot.data.qpos.copy(), robot.data.qvel.copy(), robot.data.ctrl.copy())
    controllers = robot.task.controllers()
    for name in ("grasp_trash", "move_to_bin", "throw_trash", "return_to_start"):
        controllers[name].act(obs)  # each plans (IK) from the observation on first act
    np.testing.assert_array_equal(robot.data.qpos, before[0])
    np.testing.assert_array_equal(robot.data.qvel, before[1])
    np.testing.assert_array_equal(robot.data.ctrl, before[2])
