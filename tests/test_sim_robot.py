"""SimRobot behaviour: IMU quaternions, exact base kinematics, seeded resets, errors, images, grasping."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from hardware.interface import START_ARM_QPOS, Action, ActionError, Robot  # noqa: E402
from hardware.sim import model as rm  # noqa: E402
from hardware.sim.frames import StaleFrameError  # noqa: E402
from hardware.sim.ik import ArmKinematics, min_jerk, top_down_quat  # noqa: E402
from hardware.sim.robot import SimRobot, unicycle_step  # noqa: E402
from hardware.sim.tasks import UnknownTaskError  # noqa: E402
from hardware.sim.tasks.base import Stage, Subtask, SubtaskController, Task  # noqa: E402


class CubeTask(Task):
    """A 4 cm, 50 g cube on a table in front of the right arm (ALOHA's transfer-cube object)."""

    name = "probe_cube"

    def stages(self) -> list[Stage]:
        return [Stage("lifted", lambda s: bool(s.object_poses["cube"][2] > rm.TABLE_HEIGHT + 0.07))]

    def subtasks(self) -> list[Subtask]:
        return [Subtask("lift", "lift the cube", self.stages()[0].predicate, "right")]

    def add_to_scene(self, spec: Any) -> None:
        spec.add_table("table", (0.7, 0.0), (0.3, 0.5))
        spec.add_free_box("cube", (0.6, -0.2, rm.TABLE_HEIGHT + 0.02), (0.02, 0.02, 0.02), 0.05)

    def reset(self, model: Any, data: Any, rng: np.random.Generator) -> None:
        adr = int(model.joint("cube_joint").qposadr[0])
        data.qpos[adr : adr + 3] = (rng.uniform(0.55, 0.65), rng.uniform(-0.25, -0.15), rm.TABLE_HEIGHT + 0.02)

    def controllers(self) -> dict[str, SubtaskController]:
        return {}


@pytest.fixture(scope="module")
def robot() -> SimRobot:
    return SimRobot(CubeTask(), seed=0, render=False)


def hold(obs: Any) -> Action:
    return Action(qpos=obs.qpos.copy(), base_vel=np.zeros(2))


def test_is_a_robot_with_spec_limits(robot: SimRobot) -> None:
    assert isinstance(robot, Robot)
    spec = robot.spec
    assert spec.n_joints == 14 and spec.dt == pytest.approx(0.02)
    assert spec.lower()[6] == 0.0 and spec.upper()[6] == 1.0 and spec.upper()[13] == 1.0
    assert spec.lower()[1] == pytest.approx(-1.85005) and spec.upper()[2] == pytest.approx(1.6057)
    assert spec.max_base_linear == pytest.approx(0.5) and spec.max_base_angular == pytest.approx(1.0)


def test_reset_starts_at_start_pose(robot: SimRobot) -> None:
    obs = robot.reset(3)
    np.testing.assert_allclose(obs.qpos[:7], START_ARM_QPOS, atol=1e-9)
    np.testing.assert_allclose(obs.qpos[7:], START_ARM_QPOS, atol=1e-9)
    np.testing.assert_allclose(obs.base_pose, 0.0)
    assert robot.step_count == 0 and obs.t == 0.0
    assert obs.sim is not None and obs.sim.stages == {"lifted": False, "lift": False}


def test_reset_is_deterministic_per_seed(robot: SimRobot) -> None:
    def run(seed: int) -> np.ndarray:
        obs = robot.reset(seed)
        target = obs.qpos.copy()
        target[0] += 0.3
        target[13] = 0.2
        for _ in range(20):
            robot.act(Action(qpos=target, base_vel=np.array([0.3, 0.4])))
        obs = robot.observe()
        return np.concatenate([obs.qpos, obs.qvel, obs.base_pose, obs.sim.object_poses["cube"]])

    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[-7:], c[-7:])


def test_imu_quaternion_is_the_site_orientation(robot: SimRobot) -> None:
    obs = robot.reset(0)
    target = obs.qpos.copy()
    target[[0, 1, 3, 4, 5]] = (0.6, -0.4, 1.2, 0.8, -2.5)
    target[[7, 10, 12]] = (-0.5, -1.0, 2.0)
    for _ in range(40):
        robot.act(Action(qpos=target, base_vel=np.array([0.2, 0.5])))
    obs = robot.observe()
    for k, side in enumerate(rm.SIDES):
        q = obs.ee_quat[k]
        assert np.linalg.norm(q) == pytest.approx(1.0) and q[0] >= 0
        expected = np.zeros(4)
        mujoco.mju_mat2Quat(expected, robot.data.site(f"{side}_imu").xmat)
        assert abs(float(np.dot(q, expected))) == pytest.approx(1.0, abs=1e-9)
        # the site is not rotated against gripper_link, so the body orientation matches too
        assert abs(float(np.dot(q, robot.data.body(f"{side}_gripper_link").xquat))) == pytest.approx(1.0, abs=1e-9)
    assert not np.allclose(obs.ee_quat[0], obs.ee_quat[1])


def test_accelerometer_reads_gravity_at_rest(robot: SimRobot) -> None:
    obs = robot.reset(0)
    for _ in range(25):
        robot.act(hold(obs))
    acc = robot.data.sensor("left_imu_acc").data
    assert np.linalg.norm(acc) == pytest.approx(9.81, abs=0.1)


@pytest.mark.parametrize("v,w", [(0.4, 0.0), (0.3, 0.7), (-0.2, -1.0), (0.0, 0.5)])
def test_base_follows_unicycle_exactly(robot: SimRobot, v: float, w: float) -> None:
    obs = robot.reset(0)
    pose = np.zeros(3)
    for k in range(60):
        vk, wk = v * (1 + 0.2 * math.sin(k / 7)), w  # stays within the 0.5 m/s limit
        robot.act(Action(qpos=obs.qpos, base_vel=np.array([vk, wk])))
        pose = unicycle_step(pose, vk, wk, 0.02)
    obs = robot.observe()
    # Closed form for the constant part: a circle of radius v / w (or a straight line).
    np.testing.assert_allclose(obs.base_pose[:2], pose[:2], atol=1e-9)
    assert math.remainder(obs.base_pose[2] - pose[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(robot.data.body("base").xpos[:2], pose[:2], atol=1e-9)
    assert obs.base_vel[1] == pytest.approx(w)


def test_constant_command_traces_the_analytic_circle(robot: SimRobot) -> None:
    obs = robot.reset(0)
    v, w, n = 0.5, 0.8, 100
    for _ in range(n):
        robot.act(Action(qpos=obs.qpos, base_vel=np.array([v, w])))
    th = w * n * 0.02
    expected = (v / w * math.sin(th), v / w * (1 - math.cos(th)))
    np.testing.assert_allclose(robot.observe().base_pose[:2], expected, atol=1e-9)


def test_base_velocity_is_clamped_to_spec(robot: SimRobot) -> None:
    obs = robot.reset(0)
    robot.act(Action(qpos=obs.qpos, base_vel=np.array([5.0, -9.0])))
    obs = robot.observe()
    np.testing.assert_allclose(obs.base_vel, (0.5, -1.0))


def test_bad_actions_are_refused_with_the_field_named(robot: SimRobot) -> None:
    robot.reset(0)
    with pytest.raises(ActionError, match="qpos"):
        Action(qpos=np.zeros(13))
    with pytest.raises(ActionError, match="base_vel"):
        Action(qpos=np.zeros(14), base_vel=np.array([np.nan, 0.0]))
    with pytest.raises(ActionError, match="Action"):
        robot.act(np.zeros(16))  # type: ignore[arg-type]
    assert robot.step_count == 0


def test_unknown_task_lists_valid_names() -> None:
    with pytest.raises(UnknownTaskError, match="valid task names: .*clean_trash"):
        SimRobot("no_such_task", render=False)


def test_unknown_camera_is_refused() -> None:
    with pytest.raises(ValueError, match="cam_high"):
        SimRobot(CubeTask(), cameras=("cam_top",), render=False)


def test_stop_holds_arms_and_zeroes_base(robot: SimRobot) -> None:
    obs = robot.reset(0)
    target = obs.qpos.copy()
    target[0] = 0.8
    for _ in range(5):
        robot.act(Action(qpos=target, base_vel=np.array([0.4, 0.4])))
    robot.stop()
    robot.stop()
    before = robot.observe()
    for _ in range(20):
        robot._physics(10)  # the robot left alone after stop()
    after = robot.observe()
    np.testing.assert_allclose(after.base_pose, before.base_pose, atol=1e-12)
    assert abs(after.qpos[0] - before.qpos[0]) < 0.02
    np.testing.assert_allclose(after.base_vel, 0.0)


def test_images_only_for_requested_cameras() -> None:
    with SimRobot(CubeTask(), cameras=("cam_high", "cam_right_wrist"), image_size=(48, 64)) as r:
        obs = r.observe()
        assert set(obs.images) == {"cam_high", "cam_right_wrist"}
        for img in obs.images.values():
            assert img.shape == (48, 64, 3) and img.dtype == np.uint8
            assert img.std() > 1.0  # something was drawn
        assert r._renderer is not None
        before = r._renderer.renders
        r.act(hold(obs))
        r.observe()
        assert r._renderer.renders - before == 2  # one render per requested camera per observation
    no_images = SimRobot(CubeTask(), render=False)
    assert no_images.observe().images == {}


def test_lazy_images_render_on_first_read_and_refuse_a_state_gone_by() -> None:
    cams = ("cam_high", "cam_right_wrist")
    with (
        SimRobot(CubeTask(), seed=3, cameras=cams, image_size=(48, 64)) as eager,
        SimRobot(CubeTask(), seed=3, cameras=cams, image_size=(48, 64), lazy_images=True) as lazy,
    ):
        assert lazy._renderer is not None
        for r in (eager, lazy):
            obs = r.observe()
            r.act(hold(obs))
        before = lazy._renderer.renders
        obs = lazy.observe()
        assert "cam_high" in obs.images and len(obs.images) == 2 and set(obs.images) == set(cams)
        assert lazy._renderer.renders == before  # asking what there is renders nothing
        frame = obs.images["cam_right_wrist"]
        assert obs.images["cam_right_wrist"] is frame and lazy._renderer.renders == before + 1  # once, then kept
        np.testing.assert_array_equal(frame, eager.observe().images["cam_right_wrist"])  # the same pixels
        with pytest.raises(KeyError):
            obs.images["cam_left_wrist"]
        lazy.act(hold(obs))
        with pytest.raises(StaleFrameError, match="read an observation's images before the next act"):
            obs.images["cam_high"]  # that state is gone: never a frame of a later one
        assert obs.images["cam_right_wrist"] is frame  # what was read stays readable
        unread = lazy.observe()
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(1) as pool, pytest.raises(RuntimeError, match="another thread"):
            pool.submit(unread.images.__getitem__, "cam_high").result()  # the GL context is this thread's
        lazy.reset(4)
        with pytest.raises(StaleFrameError):
            unread.images["cam_high"]


def test_fingers_grasp_and_lift_a_4cm_cube(robot: SimRobot) -> None:
    """IK to the cube, close the pads on it, lift: it comes along, held by both pads."""
    obs = robot.reset(1)
    kin = ArmKinematics()
    cube = obs.sim.object_poses["cube"][:3]
    quat = top_down_quat(0.0)
    q0 = obs.qpos[7:13]
    q_above = kin.solve("right", cube + (0, 0, 0.1), quat, q_init=q0).q
    q_at = kin.solve("right", cube, quat, q_init=q_above).q
    q_up = kin.solve("right", cube + (0, 0, 0.12), quat, q_init=q_at).q
    plan = [(q, 1.0) for q in min_jerk(q0, q_above, 40)] + [(q, 1.0) for q in min_jerk(q_above, q_at, 30)]
    plan += [(q_at, 0.0)] * 25 + [(q, 0.0) for q in min_jerk(q_at, q_up, 40)] + [(q_up, 0.0)] * 20
    for q, g in plan:
        target = obs.qpos.copy()
        target[7:13], target[13] = q, g
        robot.act(Action(qpos=target))
    state = robot.observe().sim
    assert state.object_poses["cube"][2] > rm.TABLE_HEIGHT + 0.08
    assert state.touching("right_left_finger_link", "cube") and state.touching("right_right_finger_link", "cube")
    assert state.stages["lifted"]
