"""Declared arms are respected everywhere: in or out of a parallel node, a skill commands only the
joints its ``arms`` declare; the rest hold their last target and the base stops unless a ``base``
or ``all`` skill drives it."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from hardware.interface import Action, Observation
from robomatch_bt.compose import parallel, sequence, skill
from robomatch_bt.executive import Executive
from robomatch_bt.testing import FakeRobot, after_steps, make_skill
from skills.base import SkillSpec
from skills.library import SkillLibrary

HOME = np.array([0.1, -0.4, 0.5, 0.05, 0.3, -0.1, 0.8, -0.1, -0.4, 0.5, -0.05, 0.3, 0.1, 0.6])
"""A start pose with every joint away from zero and both grippers part open."""


def _zeros(obs: Observation) -> Action:
    return Action(qpos=np.zeros(14), base_vel=np.zeros(2))


def test_a_left_skill_outside_any_parallel_leaves_the_simulated_right_arm_where_it_was() -> None:
    """The Done-when of issue 15 item 4, on the MuJoCo robot, measured by forward kinematics.

    A zero-velocity ``base`` skill runs first, so the arms settle on the targets the run starts
    with (position servos sag a few mm under gravity when they first take a target); "where it
    was" is the right arm when the left skill starts."""
    from hardware.sim.robot import SimRobot

    start: list[Observation] = []
    seen: list[Observation] = []

    def keep_start(obs: Observation) -> Action:  # holds the run's first measured pose, the run's first target
        if not start:
            start.append(obs)
        return Action(qpos=start[0].qpos.copy(), base_vel=np.zeros(2))

    def left_zeros(obs: Observation) -> Action:
        if not seen:
            seen.append(obs)
        return Action(qpos=np.zeros(14), base_vel=np.zeros(2))  # zeros for the right arm too

    lib = SkillLibrary(
        [
            make_skill("settle", act=keep_start, arms="base", done=after_steps(50)),
            make_skill("left_zero", act=left_zeros, arms="left", done=after_steps(110)),
        ]
    )
    with SimRobot("transfer_cube", seed=0, render=False) as robot:
        res = Executive(robot, lib, dt=robot.spec.dt).run(sequence(skill("settle"), skill("left_zero")))
        after = robot.observe()
    assert res.status == "SUCCESS", res.reason
    before = seen[0]
    moved = float(np.linalg.norm(after.ee_pose["right"].pos - before.ee_pose["right"].pos))
    assert moved < 1e-3, f"the right gripper moved {moved * 1000:.2f} mm"
    np.testing.assert_allclose(after.qpos[7:13], before.qpos[7:13], atol=2e-3)
    np.testing.assert_allclose(after.qpos[13], before.qpos[13], atol=1e-3)  # right gripper unchanged
    assert after.qpos[13] > 0.5  # still open, not closed on the zero it was sent
    left_moved = float(np.linalg.norm(after.ee_pose["left"].pos - before.ee_pose["left"].pos))
    assert left_moved > 0.01  # the left arm did follow its skill
    np.testing.assert_allclose(after.base_pose, before.base_pose, atol=1e-4)


def test_a_left_skill_cannot_drive_the_simulated_base() -> None:
    from hardware.sim.robot import SimRobot

    def left_and_drive(obs: Observation) -> Action:
        q = obs.qpos.copy()
        q[0] += 0.01
        return Action(qpos=q, base_vel=np.array([0.3, 0.5]))

    lib = SkillLibrary([make_skill("left_drive", act=left_and_drive, arms="left", done=after_steps(40))])
    with SimRobot("clean_trash", seed=0, render=False) as robot:
        before = robot.observe()
        res = Executive(robot, lib, dt=robot.spec.dt).run(skill("left_drive"))
        after = robot.observe()
    assert res.status == "SUCCESS", res.reason
    np.testing.assert_allclose(after.base_pose, before.base_pose, atol=1e-4)
    np.testing.assert_allclose(after.base_vel, 0.0, atol=1e-6)


def test_a_left_skill_cannot_drive_the_base_and_its_arm_skills_hold_the_other_arm() -> None:
    def left(obs: Observation) -> Action:
        q = np.full(14, -0.3)
        return Action(qpos=q, base_vel=np.array([0.4, 0.2]))

    lib = SkillLibrary([make_skill("l", act=left, arms="left", done=after_steps(20))])
    robot = FakeRobot(qpos=HOME)
    res = Executive(robot, lib).run(skill("l"))
    assert res.status == "SUCCESS"
    for a in robot.actions:
        np.testing.assert_allclose(a.base_vel, 0.0)
        np.testing.assert_allclose(a.qpos[7:14], HOME[7:14])
    np.testing.assert_allclose(robot.actions[-1].qpos[0:6], -0.3)
    np.testing.assert_allclose(robot.actions[-1].qpos[6], 0.0)  # its own gripper: clamped to [0, 1]
    np.testing.assert_allclose(robot.base_pose, 0.0)


def test_a_base_skill_outside_any_parallel_moves_only_the_base() -> None:
    def drive(obs: Observation) -> Action:
        return Action(qpos=np.zeros(14), base_vel=np.array([0.2, 0.1]))

    lib = SkillLibrary([make_skill("b", act=drive, arms="base", done=after_steps(25))])
    robot = FakeRobot(qpos=HOME)
    res = Executive(robot, lib).run(skill("b"))
    assert res.status == "SUCCESS"
    for a in robot.actions:
        np.testing.assert_allclose(a.qpos, HOME)
    np.testing.assert_allclose(robot.qpos, HOME)
    np.testing.assert_allclose(robot.actions[-1].base_vel, [0.2, 0.1])
    assert robot.base_pose[0] > 0.05


def test_undeclared_joints_hold_the_last_target_across_a_sequence() -> None:
    """A right skill after a left one: the left arm keeps the target the left skill left it at."""

    def left(obs: Observation) -> Action:
        q = np.zeros(14)
        q[0:7] = [0.3, -0.2, 0.4, 0.0, 0.2, 0.0, 0.1]
        return Action(qpos=q)

    def right(obs: Observation) -> Action:
        q = np.zeros(14)  # zeros for the left arm: not its business
        q[7:14] = [-0.3, -0.2, 0.4, 0.0, 0.2, 0.0, 0.9]
        return Action(qpos=q)

    lib = SkillLibrary(
        [
            make_skill("l", act=left, arms="left", done=after_steps(40)),
            make_skill("r", act=right, arms="right", done=after_steps(80)),
        ]
    )
    robot = FakeRobot(qpos=HOME)
    res = Executive(robot, lib).run(sequence(skill("l"), skill("r")))
    assert res.status == "SUCCESS"
    held = robot.actions[39].qpos[0:7]
    np.testing.assert_allclose(held, [0.3, -0.2, 0.4, 0.0, 0.2, 0.0, 0.1])
    for a in robot.actions[40:]:
        np.testing.assert_allclose(a.qpos[0:7], held)
    np.testing.assert_allclose(robot.actions[-1].qpos[7:14], [-0.3, -0.2, 0.4, 0.0, 0.2, 0.0, 0.9])


def test_an_all_skill_commands_the_whole_robot_in_or_out_of_a_parallel() -> None:
    def everything(obs: Observation) -> Action:
        return Action(qpos=np.full(14, 0.5), base_vel=np.array([0.1, 0.2]))

    for tree in (skill("e"), parallel(skill("e"))):
        lib = SkillLibrary([make_skill("e", act=everything, arms="all", done=after_steps(30))])
        robot = FakeRobot(qpos=HOME)
        res = Executive(robot, lib).run(tree)
        assert res.status == "SUCCESS", res.reason
        np.testing.assert_allclose(robot.actions[-1].qpos, 0.5)
        np.testing.assert_allclose(robot.actions[-1].base_vel, [0.1, 0.2])


def test_both_moves_the_two_arms_but_not_the_base() -> None:
    def arms_and_base(obs: Observation) -> Action:
        return Action(qpos=np.full(14, 0.5), base_vel=np.array([0.3, 0.0]))

    lib = SkillLibrary([make_skill("two", act=arms_and_base, arms="both", done=after_steps(30))])
    robot = FakeRobot(qpos=HOME)
    res = Executive(robot, lib).run(skill("two"))
    assert res.status == "SUCCESS"
    np.testing.assert_allclose(robot.actions[-1].qpos, 0.5)
    for a in robot.actions:
        np.testing.assert_allclose(a.base_vel, 0.0)


def test_an_all_skill_beside_a_base_skill_is_warned_about(caplog: pytest.LogCaptureFixture) -> None:
    def everything(obs: Observation) -> Action:
        return Action(qpos=np.full(14, 0.5), base_vel=np.array([0.1, 0.0]))

    def drive(obs: Observation) -> Action:
        return Action(qpos=np.zeros(14), base_vel=np.array([-0.2, 0.0]))

    lib = SkillLibrary(
        [
            make_skill("e", act=everything, arms="all", done=after_steps(5)),
            make_skill("b", act=drive, arms="base", done=after_steps(5)),
        ]
    )
    robot = FakeRobot(qpos=HOME)
    with caplog.at_level(logging.WARNING, logger="robomatch_bt.executive"):
        res = Executive(robot, lib).run(parallel(skill("e"), skill("b")))
    assert res.status == "SUCCESS"
    assert any("command the same joints" in r.getMessage() for r in caplog.records)
    np.testing.assert_allclose(robot.actions[-1].base_vel, [-0.2, 0.0])  # the later one wins the base


def test_a_spec_with_an_unknown_arms_value_names_the_valid_ones() -> None:
    assert SkillSpec("whole_task", "the whole task", arms="all").arms == "all"
    with pytest.raises(ValueError, match="left, right, both, base, all"):
        SkillSpec("waver", "wave", arms="arm")  # type: ignore[arg-type]


def test_robomatch_eval_applies_the_same_rule_as_a_tree() -> None:
    """A right-arm skill evaluated alone (``robomatch eval``'s job) returning zeros for every joint:
    the left arm keeps its pose and the base does not move, as in a tree."""
    from skills.evaluate import SkillEvalJob

    seen: list[Observation] = []

    def zeros_and_drive(obs: Observation) -> Action:
        seen.append(obs)
        return Action(qpos=np.zeros(14), base_vel=np.array([0.3, 0.5]))

    job = SkillEvalJob(
        skill=make_skill("r", act=zeros_and_drive, arms="right"), task="transfer_cube", cameras=(), timeout_s=0.6
    )
    job.setup()
    try:
        job.run(0)
    finally:
        job.close()
    first, last = seen[0], seen[-1]
    assert len(seen) == 30
    assert np.linalg.norm(last.ee_pose["left"].pos - first.ee_pose["left"].pos) < 0.005
    assert abs(last.qpos[6] - first.qpos[6]) < 0.01  # left gripper unchanged
    assert np.linalg.norm(last.ee_pose["right"].pos - first.ee_pose["right"].pos) > 0.05  # the right arm obeys
    assert np.allclose(last.base_pose, first.base_pose, atol=1e-6)
