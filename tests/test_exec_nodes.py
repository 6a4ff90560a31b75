"""Skill and condition nodes under the executive: lifecycle, preemption, fallback, retry, timeouts,
policy exceptions, non-finite actions, parallel arm merging."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict

from hardware.interface import Action, Observation
from robomatch_bt.compose import condition, fallback, parallel, retry, sequence, skill
from robomatch_bt.executive import Executive
from robomatch_bt.testing import FakeRobot, FunctionPolicy, after_steps, assert_subtask_order, hold, make_skill
from skills.base import Check
from skills.library import SkillLibrary


class SpeedArgs(BaseModel):
    model_config = ConfigDict(extra="forbid")
    speed: float = 1.0


def test_initialise_resets_with_validated_args_and_checks_before_acting() -> None:
    s = make_skill("s", done=after_steps(3), args=SpeedArgs)
    already = make_skill("already", done=lambda obs: True)
    lib = SkillLibrary([s, already])
    res = Executive(FakeRobot(), lib).run(sequence(skill("already"), skill("s", speed=2.5)))
    assert res.status == "SUCCESS"
    pol = s.policy
    assert isinstance(pol, FunctionPolicy)
    assert pol.resets == 1 and isinstance(pol.args, SpeedArgs) and pol.args.speed == 2.5
    assert pol.calls == 3  # acted on ticks 0, 1, 2; tick 3 the checker said done before acting
    ap = already.policy
    assert isinstance(ap, FunctionPolicy) and ap.calls == 0
    assert_subtask_order(res, ["already", "s"])
    assert [(r.start_tick, r.end_tick) for r in res.subtasks] == [(0, 0), (0, 3)]


def test_preempted_skill_is_recorded_and_its_arm_holds() -> None:
    def reach_right(obs: Observation) -> Action:
        q = obs.qpos.copy()
        q[7] += 0.05
        return Action(qpos=q)

    def wiggle_left(obs: Observation) -> Action:
        q = obs.qpos.copy()
        q[0] += 0.05
        return Action(qpos=q)

    lib = SkillLibrary(
        [
            make_skill("quick", done=after_steps(5), arms="left"),
            make_skill("slow_right", act=reach_right, arms="right"),
            make_skill("after", act=wiggle_left, done=after_steps(12), arms="left"),
            make_skill("park_base", arms="base"),
        ]
    )
    robot = FakeRobot()
    tree = sequence(
        parallel(skill("quick"), skill("slow_right"), policy="one"),
        parallel(skill("after"), skill("park_base"), policy="one"),
    )
    res = Executive(robot, lib).run(tree)
    assert res.status == "SUCCESS"
    by_skill = {r.skill: r for r in res.subtasks}
    assert by_skill["slow_right"].status == "INTERRUPTED" and by_skill["slow_right"].reason == "preempted"
    ev = [e for e in res.transitions if e.skill == "slow_right" and e.to_status == "INVALID"]
    assert len(ev) == 1 and ev[0].from_status == "RUNNING"
    right_after = {tuple(np.round(a.qpos[7:14], 9)) for a in robot.actions[5:]}
    assert len(right_after) == 1, "the preempted right arm, which nobody commands now, must hold its last target"
    assert robot.actions[-1].qpos[0] > robot.actions[5].qpos[0]  # the left arm kept moving under 'after'


def test_fallback_runs_the_skill_when_the_condition_fails_and_skips_it_when_done() -> None:
    robot = FakeRobot()
    lib = SkillLibrary([make_skill("reach", done=after_steps(4))])
    res = Executive(robot, lib).run(fallback(condition("reach"), skill("reach")))
    assert res.status == "SUCCESS"
    cond = [e for e in res.transitions if e.node_type == "ConditionNode"]
    assert cond[0].to_status == "FAILURE" and cond[0].check is not None and not cond[0].check.done
    assert_subtask_order(res, ["reach"])
    # a second run on the same robot: the condition now holds, the skill never starts
    res2 = Executive(robot, lib).run(fallback(condition("reach"), skill("reach")))
    assert res2.status == "SUCCESS" and res2.subtasks == []


def test_fallback_moves_on_after_a_failed_skill() -> None:
    lib = SkillLibrary([make_skill("flaky", timeout_s=0.1), make_skill("backup", done=after_steps(8))])
    res = Executive(FakeRobot(), lib).run(fallback(skill("flaky"), skill("backup")))
    assert res.status == "SUCCESS"
    assert [(r.skill, r.status) for r in res.subtasks] == [("flaky", "FAILURE"), ("backup", "SUCCESS")]
    assert "timed out" in res.subtasks[0].reason


def test_retry_reruns_a_skill_whose_checker_keeps_failing() -> None:
    s = make_skill("slippery", timeout_s=0.1)
    pol = s.policy
    assert isinstance(pol, FunctionPolicy)
    # done on the third attempt, decided by the checker looking at how often the policy was reset
    s.checker._check = lambda obs: pol.resets >= 3  # type: ignore[attr-defined]
    lib = SkillLibrary([s])
    res = Executive(FakeRobot(), lib).run(retry(skill("slippery"), attempts=3))
    assert res.status == "SUCCESS"
    assert [r.status for r in res.subtasks] == ["FAILURE", "FAILURE", "SUCCESS"]
    res2 = Executive(FakeRobot(), SkillLibrary([make_skill("never", timeout_s=0.06)])).run(
        retry(skill("never"), attempts=2)
    )
    assert res2.status == "FAILURE" and [r.status for r in res2.subtasks] == ["FAILURE", "FAILURE"]


def test_timeout_uses_sim_time_and_spec_override() -> None:
    lib = SkillLibrary([make_skill("slow", timeout_s=10.0)])
    res = Executive(FakeRobot(), lib).run(skill("slow", timeout_s=0.2))
    assert res.status == "FAILURE"
    rec = res.subtasks[0]
    assert rec.status == "FAILURE" and rec.end_tick == 10 and "timed out after 0.20 s (timeout 0.2 s)" in rec.reason
    assert res.failed_node == "root" and res.reason == rec.reason


def test_policy_exception_fails_the_skill_and_stops_the_robot() -> None:
    def boom(obs: Observation) -> Action:
        if obs.t > 0.05:
            raise RuntimeError("gripper camera unplugged")
        return hold(obs)

    robot = FakeRobot()
    res = Executive(robot, SkillLibrary([make_skill("boom", act=boom)])).run(skill("boom"))
    assert res.status == "FAILURE"
    assert "RuntimeError: gripper camera unplugged" in res.reason
    assert robot.stop_calls >= 1


@pytest.mark.parametrize("as_array", [False, True])
def test_nan_action_is_blocked_fails_and_stops(as_array: bool) -> None:
    def bad(obs: Observation) -> Action:
        if obs.t < 0.05:
            return hold(obs)
        q = np.full(16, np.nan)
        if as_array:
            return q  # type: ignore[return-value]
        return Action.from_vector(q)

    robot = FakeRobot()
    res = Executive(robot, SkillLibrary([make_skill("bad", act=bad)])).run(skill("bad"))
    assert res.status == "FAILURE"
    assert "non-finite" in res.reason
    assert robot.stop_calls >= 1
    assert robot.actions, "the good actions before the NaN did reach the robot"
    assert all(np.isfinite(a.vector()).all() for a in robot.actions)


def test_under_a_parallel_a_skill_keeps_to_its_arms_after_its_sibling_finished() -> None:
    def right_and_meddle(obs: Observation) -> Action:
        q = np.zeros(14)
        q[7:14] = -0.2
        return Action(qpos=q, base_vel=np.array([0.3, 0.0]))  # the left arm and base are not its business

    def left(obs: Observation) -> Action:
        q = np.zeros(14)
        q[0:6] = 0.4
        return Action(qpos=q)

    lib = SkillLibrary(
        [
            make_skill("l", act=left, arms="left", done=after_steps(10)),
            make_skill("r", act=right_and_meddle, arms="right", done=after_steps(30)),
        ]
    )
    robot = FakeRobot(qpos=np.zeros(14))
    res = Executive(robot, lib).run(parallel(skill("l"), skill("r")))
    assert res.status == "SUCCESS"
    assert [(s.skill, s.end_tick) for s in res.subtasks] == [("l", 10), ("r", 30)]
    last = robot.actions[-1]  # ticks 10..29: only 'r' runs, still only on the right arm
    np.testing.assert_allclose(last.qpos[0:6], robot.actions[9].qpos[0:6])
    np.testing.assert_allclose(last.qpos[0:6], 0.4)
    np.testing.assert_allclose(last.base_vel, 0.0)
    np.testing.assert_allclose(last.qpos[7:13], -0.2)


def test_a_lone_all_skill_commands_the_whole_robot() -> None:
    def everything(obs: Observation) -> Action:
        return Action(qpos=np.full(14, 0.5), base_vel=np.array([0.1, 0.2]))

    robot = FakeRobot(qpos=np.full(14, 0.5))
    res = Executive(robot, SkillLibrary([make_skill("e", act=everything, arms="all", done=after_steps(3))])).run(
        skill("e")
    )
    assert res.status == "SUCCESS"
    np.testing.assert_allclose(robot.actions[-1].qpos, 0.5)
    np.testing.assert_allclose(robot.actions[-1].base_vel, [0.1, 0.2])


def test_parallel_merges_actions_by_arms() -> None:
    def left(obs: Observation) -> Action:
        q = np.zeros(14)
        q[0:7] = 0.2
        q[7:] = -9.0  # must be ignored: this skill only owns the left arm
        return Action(qpos=q, base_vel=np.array([5.0, 5.0]))

    def right(obs: Observation) -> Action:
        q = np.full(14, -9.0)
        q[7:14] = -0.3
        return Action(qpos=q)

    def base(obs: Observation) -> Action:
        return Action(qpos=np.full(14, 9.0), base_vel=np.array([0.2, -0.1]))

    lib = SkillLibrary(
        [
            make_skill("l", act=left, arms="left", done=after_steps(40)),
            make_skill("r", act=right, arms="right"),
            make_skill("b", act=base, arms="base"),
        ]
    )
    robot = FakeRobot(qpos=np.zeros(14))
    res = Executive(robot, lib).run(parallel(skill("l"), skill("r"), skill("b"), policy="one"))
    assert res.status == "SUCCESS"
    last = robot.actions[-1]
    np.testing.assert_allclose(last.qpos[0:6], 0.2)
    np.testing.assert_allclose(last.qpos[6], 0.2)  # gripper
    np.testing.assert_allclose(last.qpos[7:14], [-0.3] * 6 + [0.0])  # gripper clamped to [0, 1]
    np.testing.assert_allclose(last.base_vel, [0.2, -0.1])


def test_checker_score_and_reason_reach_the_log() -> None:
    lib = SkillLibrary([make_skill("s", done=lambda obs: Check(obs.t >= 0.1, 0.7, "cube lifted"))])
    res = Executive(FakeRobot(), lib).run(skill("s"))
    end = [e for e in res.transitions if e.to_status == "SUCCESS"][0]
    assert end.check is not None and end.check.score == 0.7 and end.reason == "cube lifted"
    assert end.state is not None and len(end.state.qpos) == 14 and len(end.state.ee_quat) == 2
    assert end.action is not None and len(end.action.qpos) == 14
