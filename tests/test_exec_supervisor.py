"""The supervisor alone: watchdogs, the safety filter on every command, and robot.stop() on every
way out of a run."""

from __future__ import annotations

import time
from collections import deque

import numpy as np
import pytest

from hardware.interface import Action, Observation
from hardware.safety import SafetyFilter
from robomatch_bt.context import TickContext
from robomatch_bt.nodes import SkillNode
from robomatch_bt.supervisor import Supervisor, WatchdogTrip
from robomatch_bt.testing import FAKE_SPEC, FakeRobot, make_skill


def test_a_session_stops_the_robot_once_on_a_normal_exit_and_on_an_error() -> None:
    robot = FakeRobot()
    sup = Supervisor(robot)
    with sup.session():
        assert robot.stop_calls == 0
    assert robot.stop_calls == 1
    with pytest.raises(ZeroDivisionError), sup.session():
        _ = 1 / 0
    assert robot.stop_calls == 2


def test_a_stop_that_raises_does_not_hide_the_run() -> None:
    class BadStop(FakeRobot):
        def stop(self) -> None:
            raise OSError("bus gone")

    with Supervisor(BadStop()).session():
        pass  # no exception escapes


def test_a_frozen_observation_clock_trips_after_the_watchdog() -> None:
    robot = FakeRobot(freeze_clock_at=3)
    sup = Supervisor(robot, watchdog_s=0.1)
    with pytest.raises(WatchdogTrip, match="timestamp stuck"), sup.session():
        for step in range(100):
            sup.observed(robot.observe(), step * 0.02, 0.0)
            robot.act(Action(qpos=robot.qpos.copy()))
    # frozen at t=0.04 from step 2 on: stuck for more than 0.1 s about five steps later
    assert 7 <= robot.step_count <= 8


def test_an_advancing_clock_or_no_watchdog_never_trips() -> None:
    for robot, wd in ((FakeRobot(), 0.1), (FakeRobot(freeze_clock_at=1), None)):
        sup = Supervisor(robot, watchdog_s=wd)
        with sup.session():
            for step in range(50):
                sup.observed(robot.observe(), step * 0.02, 0.0)
                robot.act(Action(qpos=robot.qpos.copy()))


def test_a_slow_observe_trips_in_real_time_only() -> None:
    obs = FakeRobot().observe()
    Supervisor(FakeRobot(), watchdog_s=0.05, lockstep=True).observed(obs, 0.0, 0.2)
    with pytest.raises(WatchdogTrip, match=r"observe\(\) took 0.200 s"):
        Supervisor(FakeRobot(), watchdog_s=0.05, lockstep=False).observed(obs, 0.0, 0.2)


def test_the_first_observation_starts_the_safety_filter_from_the_measured_joints() -> None:
    robot = FakeRobot()
    sup = Supervisor(robot, SafetyFilter(FAKE_SPEC, max_joint_step=0.1))
    with sup.session():
        obs = robot.observe()
        sup.observed(obs, 0.0, 0.0)
        cmd = np.concatenate([obs.qpos + 1.0, [0.0, 0.0]])
        action = sup.filter(cmd)
    np.testing.assert_allclose(action.qpos[:6], obs.qpos[:6] + 0.1)  # one step from where the arm is
    assert sup.clamped_steps == 1


def silent_skill_node(ctx: TickContext, obs: Observation) -> SkillNode:
    node = SkillNode(make_skill("quiet", act=lambda o: None))
    node.bind(ctx)
    ctx.obs = obs
    deque(node.tick(), maxlen=0)
    return node


def test_a_skill_whose_policy_stays_silent_trips() -> None:
    ctx = TickContext(dt=0.02, lockstep=True)
    node = silent_skill_node(ctx, FakeRobot().observe())
    sup = Supervisor(FakeRobot(), watchdog_s=0.5)
    ctx.tick = 20
    sup.check_skills([node], ctx.now())  # 0.4 s of silence: still within the watchdog
    ctx.tick = 30
    with pytest.raises(WatchdogTrip, match="policy of 'quiet' gave no action for 0.60 s"):
        sup.check_skills([node], ctx.now())
    Supervisor(FakeRobot(), watchdog_s=None).check_skills([node], ctx.now())  # no watchdog, no trip


def test_a_slow_policy_trips_in_real_time_only() -> None:
    def slow(obs: Observation) -> Action:
        time.sleep(0.03)
        return Action(qpos=obs.qpos.copy())

    ctx = TickContext(dt=0.02, lockstep=False)
    node = SkillNode(make_skill("slow", act=slow))
    node.bind(ctx)
    ctx.obs = FakeRobot().observe()
    deque(node.tick(), maxlen=0)
    assert node.last_act_s >= 0.03
    Supervisor(FakeRobot(), watchdog_s=0.02, lockstep=True).check_skills([node], node.last_output_at)
    with pytest.raises(WatchdogTrip, match="policy of 'slow' took"):
        Supervisor(FakeRobot(), watchdog_s=0.02, lockstep=False).check_skills([node], node.last_output_at)


def wait_for(cond: object, timeout: float = 5.0) -> None:
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout:  # type: ignore[operator]
        time.sleep(0.01)


def test_in_real_time_a_stalled_loop_is_stopped_and_never_commanded_again() -> None:
    robot = FakeRobot()
    sup = Supervisor(robot, watchdog_s=0.05, lockstep=False)
    with pytest.raises(WatchdogTrip, match="stalled"), sup.session():
        sup.arm()
        obs = robot.observe()
        sup.observed(obs, 0.0, 0.0)
        wait_for(lambda: robot.stop_calls > 0)  # no kick: the guard thread stops the robot
        assert robot.stop_calls == 1
        sup.filter(np.concatenate([obs.qpos, [0.0, 0.0]]))
    assert robot.actions == []


def test_holding_stops_the_robot_in_real_time_and_the_guard_waits() -> None:
    robot = FakeRobot()
    sup = Supervisor(robot, watchdog_s=0.3, lockstep=False)
    with sup.session():
        sup.arm()
        with sup.holding():
            assert robot.stop_calls == 1
            time.sleep(0.6)  # two watchdog periods without a kick: paused, no trip
        sup.kick()
        obs = robot.observe()
        sup.observed(obs, 0.0, 0.0)
        sup.filter(np.concatenate([obs.qpos, [0.0, 0.0]]))  # not tripped
    lockstep_robot = FakeRobot()
    lockstep_sup = Supervisor(lockstep_robot)
    with lockstep_sup.session(), lockstep_sup.holding():
        assert lockstep_robot.stop_calls == 0  # lockstep: nothing moves while planning anyway
    assert lockstep_robot.stop_calls == 1
