"""Checkers without learning: sim predicates, geometric checks fed by skill arguments, combinators."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hardware.interface import SimState
from robomatch_bt.testing import FakeRobot
from skills.checkers import (
    BasePoseChecker,
    GripperApertureChecker,
    JointPoseChecker,
    PredicateChecker,
    all_of,
    any_of,
    not_,
)
from skills.classical import MoveBaseArgs, OpenGripperArgs


def test_predicate_checker_reads_sim_state_and_explains_its_absence() -> None:
    c = PredicateChecker(lambda s: s.extras.get("lifted", False), "lifted")
    on_sim = FakeRobot(sim=SimState(extras={"lifted": True})).observe()
    assert c.check(on_sim).done
    real = c.check(FakeRobot().observe())
    assert not real.done and "obs.sim is None" in real.reason


def test_gripper_checker_takes_its_arm_from_the_arguments() -> None:
    q = np.zeros(14)
    q[13] = 0.95  # right gripper open, left closed
    obs = FakeRobot(qpos=q).observe()
    c = GripperApertureChecker(at_least=0.9)
    c.reset(OpenGripperArgs(arm="right"))
    assert c.check(obs).done
    c.reset(OpenGripperArgs(arm="left"))
    r = c.check(obs)
    assert not r.done and "left gripper at 0.00" in r.reason
    with pytest.raises(ValueError, match="at_least and/or at_most"):
        GripperApertureChecker()


def test_base_pose_checker_wraps_angles_and_uses_argument_tolerances() -> None:
    obs = FakeRobot(base_pose=(1.0, 2.0, math.pi - 0.01)).observe()
    c = BasePoseChecker()
    c.reset(MoveBaseArgs(x=1.02, y=2.0, theta=-math.pi + 0.01))  # 0.02 rad apart across the wrap
    assert c.check(obs).done
    c.reset(MoveBaseArgs(x=1.2, y=2.0, pos_tol=0.1))
    r = c.check(obs)
    assert not r.done and "0.200 m" in r.reason
    c.reset(MoveBaseArgs(x=1.2, y=2.0, pos_tol=0.3))
    assert c.check(obs).done  # theta omitted: any heading


def test_joint_pose_checker_and_combinators() -> None:
    obs = FakeRobot(qpos=np.full(14, 0.5)).observe()
    near = JointPoseChecker([0.51] * 3, tol=0.02, indices=[0, 1, 2])
    far = JointPoseChecker([0.7] * 3, tol=0.02, indices=[0, 1, 2])
    assert near.check(obs).done and not far.check(obs).done
    assert not all_of(near, far).check(obs).done
    assert all_of(near, not_(far)).check(obs).done
    assert any_of(far, near).check(obs).done
    assert not any_of(far, not_(near)).check(obs).done
    with pytest.raises(ValueError, match="joint indices"):
        JointPoseChecker([0.1, 0.2], indices=[0])


def test_a_checker_reset_with_the_first_observation_fixes_a_relative_goal_and_knows_dt() -> None:
    from pydantic import BaseModel

    from hardware.interface import Action, Observation
    from robomatch_bt.compose import sequence, skill
    from robomatch_bt.executive import Executive
    from robomatch_bt.testing import FakeRobot, FunctionPolicy
    from skills.base import Check, Skill, SkillSpec, SuccessChecker
    from skills.checkers import AllOf
    from skills.library import SkillLibrary

    class MovedForward(SuccessChecker):
        """Done 0.1 m ahead of where the attempt started (fixed in reset from the first observation)."""

        def reset(self, args: BaseModel, obs: Observation | None = None) -> None:
            assert obs is not None, "the executive passes the first observation"
            self.start = float(obs.base_pose[0])
            self.seen_dt = self.dt

        def check(self, obs: Observation) -> Check:
            return Check(done=obs.base_pose[0] >= self.start + 0.1)

    def forward(obs: Observation) -> Action:
        return Action(qpos=obs.qpos.copy(), base_vel=np.array([0.2, 0.0]))

    policy = FunctionPolicy(forward)
    checker = MovedForward()
    lib = SkillLibrary([Skill(SkillSpec("ahead", "drive 0.1 m", arms="base"), policy, AllOf(checker))])
    robot = FakeRobot(base_pose=(1.0, 0.0, 0.0))
    ex = Executive(robot, lib, dt=0.04)
    res = ex.run(sequence(skill("ahead"), skill("ahead")))
    assert res.status == "SUCCESS"
    # each attempt is relative to its own start: two attempts drive 0.2 m, not 0.1
    assert robot.base_pose[0] == pytest.approx(1.2, abs=0.02)
    first = ex.library.get("ahead").checker.checkers[0]  # the first node runs the library's own instance
    assert first.start == pytest.approx(1.0) and first.seen_dt == pytest.approx(0.04)
