"""The one expert engine (``hardware.sim.tasks.expert``): planning from any state, replanning, settling.

Rollouts run on the real MuJoCo model with rendering off.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

pytest.importorskip("mujoco")

from hardware.interface import Action, Observation, SimState
from hardware.sim.robot import SimRobot
from hardware.sim.tasks.base import SubtaskController
from hardware.sim.tasks.expert import (
    CLOSED,
    OPEN,
    Ctx,
    ExpertController,
    Line,
    Phase,
    Wait,
    holding,
    min_jerk,
    smoothstep,
)
from hardware.sim.tasks.expert.context import initial_grip, kinematics

ODD_RIGHT_ARM = np.array([-0.6, -0.4, 0.5, 0.8, 0.9, -0.7])
"""A right-arm posture no expert plan passes through: turned outwards, wrist rolled and bent."""


def _play(robot: SimRobot, act: Callable[[Observation], Action], steps: int) -> Observation:
    """Step the robot with ``act`` (a policy, a controller) for ``steps`` steps; the last observation."""
    obs = robot.observe()
    for _ in range(steps):
        robot.act(act(obs))
        obs = robot.observe()
    return obs


def _drive_arm(robot: SimRobot, right_arm: np.ndarray, grip: float, steps: int) -> Observation:
    """Play a fixed joint target for the right arm (a stand-in for a policy) and return the last observation."""
    target = robot.observe().qpos.copy()
    target[7:13] = right_arm
    target[13] = grip
    return _play(robot, lambda _: Action(qpos=target, base_vel=np.zeros(2)), steps)


def _run_until(robot: SimRobot, controller: SubtaskController, done: str, limit: int) -> bool:
    """Step ``controller`` from the robot's state until stage/subtask ``done`` holds; False after ``limit`` steps."""
    for _ in range(limit):
        obs = robot.observe()
        if obs.sim is not None and obs.sim.stages[done]:
            return True
        robot.act(controller.act(obs))
    return False


@pytest.mark.parametrize(
    ("task", "subtask", "limit"),
    [("transfer_cube", "grasp_cube", 300), ("wipe_table", "grasp_sponge", 400)],
)
def test_a_controller_started_where_a_policy_left_the_arm_plans_from_there_and_finishes(
    task: str, subtask: str, limit: int
) -> None:
    robot = SimRobot(task, seed=6, render=False)
    obs = _drive_arm(robot, ODD_RIGHT_ARM, grip=0.5, steps=60)
    assert np.abs(obs.qpos[7:13] - ODD_RIGHT_ARM).max() < 0.2  # the arm really is somewhere odd
    controller = robot.task.controllers()[subtask]
    first = controller.act(obs)
    # The label for this state starts from it: the first command is a small step from the measured joints.
    assert np.abs(first.qpos[7:13] - obs.qpos[7:13]).max() < 0.1
    robot.act(first)
    assert _run_until(robot, controller, subtask, limit), f"{subtask} not done within {limit} steps from an odd start"


def test_a_controller_takes_over_midway_from_another_controller() -> None:
    """Insertion's grasp stopped after 40 steps (arms on their way): a fresh grasp controller finishes it."""
    robot = SimRobot("insertion", seed=4, render=False)
    obs = _play(robot, robot.task.controllers()["grasp_peg_and_socket"].act, 40)
    assert obs.sim is not None and not obs.sim.stages["grasp_peg_and_socket"]
    fresh = robot.task.controllers()["grasp_peg_and_socket"]
    assert _run_until(robot, fresh, "grasp_peg_and_socket", 300)


class _Scripted(ExpertController):
    """A test controller: ``make(ctx)`` gives each plan; every plan it was asked for is counted."""

    def __init__(self, make: Callable[[Ctx], list[Phase]], attempts: int = 3) -> None:
        self.make = make
        self.attempts = attempts
        self.asked = 0
        super().__init__()

    def plan(self, ctx: Ctx) -> list[Phase]:
        self.asked += 1
        return self.make(ctx)


def test_settled_and_finished_follow_the_plan() -> None:
    obs = SimRobot("transfer_cube", seed=0, render=False).observe()
    c = _Scripted(lambda ctx: [Wait(2), Wait(1)], attempts=2)
    assert c.settled and not c.finished and c.plans == 0  # not started: settled
    c.act(obs)
    assert not c.settled and c.plans == 1
    c.act(obs)
    assert not c.settled  # the second phase has not run yet
    c.act(obs)
    assert c.settled and not c.finished  # the plan ran out; one more plan is allowed
    c.act(obs)
    assert c.plans == 2 and not c.settled
    c.act(obs)
    c.act(obs)
    assert c.settled and c.finished
    held = c.act(obs)
    assert c.plans == 2 and c.asked == 2 and c.finished  # no plan beyond the limit
    c.reset()
    assert c.settled and not c.finished and c.plans == 0
    np.testing.assert_array_equal(held.base_vel, np.zeros(2))


def test_a_plan_that_runs_out_short_of_the_goal_replans_up_to_the_limit_then_holds() -> None:
    """Each plan lifts the right gripper 3 cm from where the command then is; the subtask never
    counts as done, so the controller plans three times in all (from the state each time) and then
    holds its last command: the arm comes to rest and nothing moves on its own."""
    robot = SimRobot("transfer_cube", seed=1, render=False)

    def lift(ctx: Ctx) -> list[Phase]:
        def goal(c: Ctx) -> tuple[np.ndarray, np.ndarray]:
            p, q = c.commanded_pose("right")
            return p + np.array([0.0, 0.0, 0.03]), q

        return [Line({"right": goal}, speed=0.1), Wait(5)]

    c = _Scripted(lift, attempts=3)
    obs = robot.observe()
    kin = kinematics()
    z_start = float(Ctx(kin, obs).measured_pose("right")[0][2])
    actions = []
    for _ in range(200):
        action = c.act(obs)
        actions.append(action.qpos.copy())
        robot.act(action)
        obs = robot.observe()
    assert c.plans == 3 and c.asked == 3 and c.finished
    tail = np.array(actions[-60:])
    np.testing.assert_array_equal(tail, np.repeat(tail[:1], len(tail), axis=0))  # a held command
    assert float(np.abs(obs.qvel[7:13]).max()) < 0.05  # and the arm at rest
    rise = float(Ctx(kin, obs).measured_pose("right")[0][2]) - z_start
    assert rise == pytest.approx(0.09, abs=0.01)  # three lifts, each planned from where the last one ended


def test_grippers_start_from_what_they_hold() -> None:
    obs = SimRobot("transfer_cube", seed=0, render=False).observe()
    pinched = SimState(
        object_poses={"cube": np.zeros(7)},
        contacts={("cube", "right_left_finger_link"), ("cube", "right_right_finger_link")},
    )

    def with_right_grip(g: float, sim: SimState) -> Observation:
        qpos = obs.qpos.copy()
        qpos[13] = g
        return dataclasses.replace(obs, qpos=qpos, sim=sim)

    one_finger = SimState(object_poses={"cube": np.zeros(7)}, contacts={("cube", "right_left_finger_link")})
    empty = SimState(object_poses={"cube": np.zeros(7)})
    assert holding(with_right_grip(0.4, pinched), "right") == "cube"
    assert initial_grip(with_right_grip(0.4, pinched), "right") == CLOSED  # keeps squeezing what it holds
    assert initial_grip(with_right_grip(0.6, one_finger), "right") == CLOSED  # has it by one finger
    assert initial_grip(with_right_grip(0.6, empty), "right") == OPEN  # half open on nothing: lets go
    assert initial_grip(with_right_grip(0.05, empty), "right") == CLOSED  # shut stays shut
    assert initial_grip(with_right_grip(1.0, empty), "left") == OPEN


def test_time_profiles_run_from_rest_to_rest() -> None:
    for profile in (min_jerk, smoothstep):
        assert profile(0.0) == 0.0 and profile(1.0) == 1.0 and profile(0.5) == pytest.approx(0.5)
        assert profile(-1.0) == 0.0 and profile(2.0) == 1.0
        eps = 1e-4
        assert profile(eps) / eps < 1e-3 and (1.0 - profile(1.0 - eps)) / eps < 1e-3  # zero speed at both ends
