"""Every tree element owns its policy and checker: two nodes of one skill never share state."""

from __future__ import annotations

import numpy as np

from hardware.interface import GRIPPER_INDICES, START_ARM_QPOS
from robomatch_bt.compose import build, condition, parallel, sequence, skill
from robomatch_bt.executive import Executive
from robomatch_bt.nodes import ConditionNode, SkillNode
from robomatch_bt.testing import FakeRobot
from skills.classical import classical_skills
from skills.library import SkillLibrary


def test_parallel_open_gripper_on_both_arms_opens_both() -> None:
    # A shared checker reset by the right arm's node once said "right gripper at 0.91" for the
    # left node too, while the left gripper stayed closed: a false success.
    qpos = np.tile(START_ARM_QPOS, 2)
    qpos[list(GRIPPER_INDICES)] = 0.0
    robot = FakeRobot(qpos=qpos, joint_speed=1.0)
    lib = SkillLibrary(classical_skills())
    tree = parallel(skill("open_gripper", arm="left"), skill("open_gripper", arm="right"), policy="all")
    res = Executive(robot, lib).run(tree, max_seconds=3.0)
    assert res.status == "SUCCESS", res.reason
    assert robot.qpos[GRIPPER_INDICES[0]] >= 0.9 and robot.qpos[GRIPPER_INDICES[1]] >= 0.9
    reasons = sorted(s.reason for s in res.subtasks if s.skill == "open_gripper")
    assert len(reasons) == 2 and "left" in reasons[0] + reasons[1] and "right" in reasons[0] + reasons[1]


def test_build_gives_the_first_use_the_library_instance_and_later_uses_fresh_ones() -> None:
    lib = SkillLibrary(classical_skills())
    og = lib.get("open_gripper")
    root = build(
        sequence(
            skill("open_gripper", arm="left"), skill("open_gripper", arm="right"), condition("open_gripper", arm="left")
        ),
        lib,
    )
    first, second, cond = root.children
    assert isinstance(first, SkillNode) and isinstance(second, SkillNode) and isinstance(cond, ConditionNode)
    assert first.skill.policy is og.policy and first.skill.checker is og.checker
    assert second.skill.policy is not og.policy and second.skill.checker is not og.checker
    assert cond.checker is not og.checker and cond.checker is not second.skill.checker
    assert type(second.skill.policy) is type(og.policy)
