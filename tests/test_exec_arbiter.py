"""The arbiter alone: posted commands merge by declared arms around the last target, and the
single-skill rule (``skills.arms.restrict_to_arms``) is the same rule."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from hardware.interface import Action, ArmGroup, RobotSpec
from robomatch_bt.arbiter import Arbiter
from robomatch_bt.context import Command
from skills.arms import ARMS_VALUES, restrict_to_arms

HOLD = np.linspace(-0.5, 0.5, 14)


def offer(value: float, base: tuple[float, float] = (0.3, -0.2)) -> Action:
    return Action(qpos=np.full(14, value), base_vel=np.array(base))


class Started(Arbiter):
    """An arbiter reset at HOLD whose merges read as arrays (``merge`` itself gives plain floats)."""

    def merge(self, commands):  # type: ignore[no-untyped-def, override]
        out = super().merge(commands)
        assert type(out) is list and all(type(x) is float for x in out)
        return np.asarray(out)


def started() -> Arbiter:
    arbiter = Started()
    arbiter.reset(HOLD)
    return arbiter


def test_nothing_posted_holds_the_last_target_and_stops_the_base() -> None:
    out = started().merge([])
    np.testing.assert_array_equal(out[:14], HOLD)
    np.testing.assert_array_equal(out[14:], [0.0, 0.0])


@pytest.mark.parametrize(
    ("arms", "joints", "drives_base"),
    [
        ("left", range(0, 7), False),
        ("right", range(7, 14), False),
        ("both", range(14), False),
        ("base", range(0), False),
        ("all", range(14), True),
    ],
)
def test_a_skill_commands_only_what_its_arms_declare(arms: str, joints: range, drives_base: bool) -> None:
    out = started().merge([Command(arms, offer(9.0), "root/0")])
    mine = np.zeros(14, dtype=bool)
    mine[list(joints)] = True
    np.testing.assert_array_equal(out[:14][mine], 9.0)
    np.testing.assert_array_equal(out[:14][~mine], HOLD[~mine])
    expected_base = [0.3, -0.2] if drives_base or arms == "base" else [0.0, 0.0]
    np.testing.assert_allclose(out[14:], expected_base)


def test_two_arms_merge_and_the_base_comes_from_its_own_skill() -> None:
    out = started().merge(
        [
            Command("left", offer(1.0), "root/0"),
            Command("right", offer(2.0), "root/1"),
            Command("base", offer(3.0, (0.1, 0.4)), "root/2"),
        ]
    )
    np.testing.assert_array_equal(out[:7], 1.0)
    np.testing.assert_array_equal(out[7:14], 2.0)
    np.testing.assert_allclose(out[14:], [0.1, 0.4])


def test_idle_joints_hold_what_was_last_sent() -> None:
    arbiter = started()
    arbiter.merge([Command("both", offer(0.7), "root")])
    sent = np.full(14, 0.25)  # what the safety filter let through
    arbiter.sent(sent)
    out = arbiter.merge([Command("left", offer(-1.0), "root/1")])
    np.testing.assert_array_equal(out[:7], -1.0)
    np.testing.assert_array_equal(out[7:14], 0.25)


def test_overlap_later_wins_and_is_warned_once_per_pair(caplog: pytest.LogCaptureFixture) -> None:
    arbiter = started()
    cmds = [Command("both", offer(1.0), "root/0"), Command("left", offer(2.0), "root/1")]
    with caplog.at_level(logging.WARNING, logger="robomatch_bt.arbiter"):
        out = arbiter.merge(cmds)
        arbiter.merge(cmds)
        arbiter.merge(cmds[:1])
        arbiter.merge(cmds)  # the same pair again after the roster changed: no second warning
    np.testing.assert_array_equal(out[:7], 2.0)
    np.testing.assert_array_equal(out[7:14], 1.0)
    warnings = [r for r in caplog.records if "command the same joints" in r.getMessage()]
    assert len(warnings) == 1 and "root/0" in warnings[0].getMessage() and "root/1" in warnings[0].getMessage()


def test_merge_before_reset_is_refused() -> None:
    with pytest.raises(RuntimeError, match="reset"):
        Arbiter().merge([])


@pytest.mark.parametrize("arms", ARMS_VALUES)
def test_restrict_to_arms_is_the_arbiters_rule(arms: str) -> None:
    action = offer(4.0, (0.2, 0.5))
    hold = Action(qpos=HOLD.copy(), base_vel=np.array([0.9, 0.9]))
    alone = restrict_to_arms(action, arms, hold)
    merged = started().merge([Command(arms, action, "root")])
    np.testing.assert_array_equal(alone.qpos, merged[:14])
    np.testing.assert_array_equal(alone.base_vel, merged[14:])


def test_interleaved_arm_groups_merge_entry_by_entry() -> None:
    """An arm whose joints are not contiguous in the robot's layout (an index tuple, not a slice)."""
    spec = RobotSpec(
        joint_names=tuple(f"j{i}" for i in range(6)),
        arms=(ArmGroup("left", (0, 2, 4), gripper=4), ArmGroup("right", (1, 3, 5), gripper=5)),
        camera_names=(),
        lockstep=True,
    )
    arbiter = Arbiter(spec)
    arbiter.reset(np.zeros(6))
    offer6 = Action(qpos=np.arange(1.0, 7.0), base_vel=np.array([0.5, 0.5]), spec=spec)
    out = arbiter.merge([Command("left", offer6, "root/0")])
    assert out == [1.0, 0.0, 3.0, 0.0, 5.0, 0.0, 0.0, 0.0]
    arbiter.sent(np.asarray(out[:6]))
    out = arbiter.merge([Command("right", offer6, "root/1")])
    assert out == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.0, 0.0]
    alone = restrict_to_arms(offer6, "right", Action(qpos=np.zeros(6), base_vel=np.zeros(2), spec=spec), spec)
    np.testing.assert_array_equal(alone.qpos, [0.0, 2.0, 0.0, 4.0, 0.0, 6.0])
