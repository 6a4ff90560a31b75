"""The replanner alone: bounded replans, and one typed failure record from the node that failed
to the hook, the planners' ``PlanContext`` and the run result."""

from __future__ import annotations

import py_trees
import pytest

from planners.spec import AnyNode
from robomatch_bt.compose import sequence, skill
from robomatch_bt.context import SubtaskRecord
from robomatch_bt.executive import Executive
from robomatch_bt.replanner import Failure, FailureContext, Replanner
from robomatch_bt.testing import FakeRobot, after_steps, make_skill
from skills.library import SkillLibrary


def record(name: str, status: str, start: int) -> SubtaskRecord:
    return SubtaskRecord(skill=name, status=status, start_tick=start, end_tick=start + 5, duration_s=0.1)


FAIL = Failure("root/1", "grasp", "slipped")


def test_no_hook_no_replan() -> None:
    rp = Replanner(None)
    rp.start(skill("a"), None)
    assert not rp.can_replan and rp.replan(FAIL, [], None, 10) is None and rp.replans == 0


def test_replans_are_bounded_per_run() -> None:
    calls: list[FailureContext] = []

    def hook(fc: FailureContext) -> AnyNode:
        calls.append(fc)
        return skill("again")

    rp = Replanner(hook, max_replans=2)
    rp.start(skill("a"), "do it")
    assert rp.replan(FAIL, [], None, 10) == skill("again")
    assert rp.replan(FAIL, [], None, 20) == skill("again")
    assert not rp.can_replan and rp.replan(FAIL, [], None, 30) is None
    assert [c.attempt for c in calls] == [1, 2] and rp.replans == 2
    rp.start(skill("a"), "do it")  # a new run starts with none used
    assert rp.can_replan
    with pytest.raises(ValueError, match="max_replans"):
        Replanner(hook, max_replans=-1)


def test_the_failure_record_reaches_the_hook_and_the_plan_context_unchanged() -> None:
    seen: list[FailureContext] = []

    def hook(fc: FailureContext) -> AnyNode:
        seen.append(fc)
        return sequence(skill("b"))

    first = sequence(skill("a"), skill("grasp"))
    rp = Replanner(hook)
    rp.start(first, "pick it")
    done = [record("a", "SUCCESS", 0), record("grasp", "FAILURE", 5)]
    rp.replan(FAIL, done, None, 10)
    later = Failure("root/0", "b", "blocked")
    rp.replan(later, [*done, record("b", "SUCCESS", 10), record("c", "FAILURE", 15)], None, 20)
    one, two = seen
    assert one.failure is FAIL and (one.failed_node_path, one.skill, one.reason) == ("root/1", "grasp", "slipped")
    assert one.tree == first and one.current_tree == first and one.instruction == "pick it"
    assert two.failure is later and two.tree == first and two.current_tree == sequence(skill("b"))
    pc = two.to_plan_context()
    assert (pc.reason, pc.failed_skill, pc.failed_path) == ("blocked", "b", "root/0")
    assert pc.completed == ["b"], "only what the current tree completed (since the last replan)"
    assert pc.original == sequence(skill("b")) and pc.attempt == 2


def test_a_raw_behaviour_as_the_new_tree_has_no_spec() -> None:
    raw = py_trees.behaviours.Success("raw")
    rp = Replanner(lambda fc: raw)  # type: ignore[arg-type, return-value]
    rp.start(skill("a"), None)
    assert rp.replan(FAIL, [], None, 3) is raw
    seen: list[FailureContext] = []
    rp.hook = lambda fc: seen.append(fc)  # type: ignore[func-returns-value]
    rp.replan(FAIL, [], None, 9)
    assert seen[0].current_tree is None and seen[0].tree_start_tick == 3


def test_in_a_run_the_hook_sees_the_leaf_that_failed_and_the_result_names_it() -> None:
    lib = SkillLibrary([make_skill("a", done=after_steps(3)), make_skill("fails", timeout_s=0.1)])
    seen: list[FailureContext] = []

    def hook(fc: FailureContext) -> None:
        seen.append(fc)

    res = Executive(FakeRobot(), lib, replan=hook).run(sequence(skill("a"), skill("fails")))
    assert res.status == "FAILURE" and res.replans == 1 and res.failed_node == "root/1"
    (fc,) = seen
    assert fc.failure.node_path == "root/1" and fc.failure.skill == "fails" and "timed out" in fc.failure.reason
    assert res.reason == fc.failure.reason
    assert [s.skill for s in fc.completed_subtasks] == ["a"] and fc.observation is not None
