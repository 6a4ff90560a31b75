"""Replanning: a failure context in, a tree for the remaining work out (offline planner and helper)."""

from __future__ import annotations

import pytest
from planners_support import TASK_SKILLS, sim_like_library

from planners import OfflinePlanner, PlanContext, PlanError, remaining_work
from planners.spec import RetrySpec, iter_nodes, problems, skill_names, tree_from_dict

LIB = sim_like_library()
CLEAN = TASK_SKILLS["clean_trash"]


def test_completed_subtasks_are_skipped_and_the_failed_one_retried() -> None:
    first = OfflinePlanner().plan("clean up the trash", None, LIB)
    ctx = PlanContext(
        reason="throw_trash timed out after 8 s",
        failed_skill="throw_trash",
        failed_path="root/2",
        completed=["grasp_trash", "move_to_bin"],
        original=first.tree,
    )
    plan = OfflinePlanner().plan("clean up the trash", None, LIB, context=ctx)
    assert skill_names(plan.tree) == ["throw_trash", "return_to_start"]
    retries = [n for _, n, _ in iter_nodes(plan.tree) if isinstance(n, RetrySpec)]
    assert len(retries) == 1 and retries[0].attempts == 2
    assert retries[0].child.name == "throw_trash"  # type: ignore[union-attr]
    assert "grasp_trash, move_to_bin" in plan.reasoning and "timed out" in plan.reasoning
    assert problems(plan.tree, LIB) == []


def test_without_the_original_tree_the_instruction_is_planned_again() -> None:
    ctx = PlanContext(reason="dropped the cube", failed_skill="handover_cube", completed=["grasp_cube"])
    plan = OfflinePlanner().plan("hand the cube over, then clean up the trash", None, LIB, context=ctx)
    assert skill_names(plan.tree) == ["handover_cube", *CLEAN]
    assert "I understood" in plan.reasoning and "Replanning" in plan.reasoning


def test_a_composition_keeps_its_later_tasks() -> None:
    first = OfflinePlanner().plan("insert the peg, then wipe the table", None, LIB).tree
    ctx = PlanContext(
        reason="peg slipped",
        failed_skill="insert_peg",
        failed_path="root/0/1",
        completed=["grasp_peg_and_socket"],
        original=first,
    )
    rest = remaining_work(first, ctx)
    assert rest is not None
    assert skill_names(rest) == ["insert_peg", *TASK_SKILLS["wipe_table"]]
    paths = {p: n for p, n, _ in iter_nodes(rest)}
    assert isinstance(paths["root/0/0"], RetrySpec)


def test_completed_names_match_in_order_so_repeated_skills_are_counted_once() -> None:
    tree = tree_from_dict(
        {
            "type": "sequence",
            "children": [
                {"type": "skill", "name": "home_arms"},
                {"type": "skill", "name": "grasp_cube"},
                {"type": "skill", "name": "home_arms"},
            ],
        }
    )
    rest = remaining_work(tree, PlanContext(completed=["home_arms"], failed_skill="grasp_cube"))
    assert rest is not None and skill_names(rest) == ["grasp_cube", "home_arms"]


def test_an_existing_retry_is_widened_not_nested() -> None:
    tree = tree_from_dict(
        {
            "type": "sequence",
            "children": [
                {"type": "skill", "name": "grasp_cube"},
                {"type": "retry", "attempts": 1, "child": {"type": "skill", "name": "handover_cube"}},
            ],
        }
    )
    rest = remaining_work(
        tree, PlanContext(completed=["grasp_cube"], failed_skill="handover_cube", failed_path="root/1"), 3
    )
    assert rest is not None
    kinds = [n.type for _, n, _ in iter_nodes(rest)]
    assert kinds == ["sequence", "retry", "skill"]
    assert rest.children[0].attempts == 3  # type: ignore[union-attr]


def test_nothing_left_is_a_plan_error() -> None:
    first = OfflinePlanner().plan("hand the cube over", None, LIB).tree
    ctx = PlanContext(completed=["grasp_cube", "handover_cube"], original=first, reason="checker flapped")
    with pytest.raises(PlanError, match="nothing remains"):
        OfflinePlanner().plan("hand the cube over", None, LIB, context=ctx)


def test_context_describes_itself() -> None:
    ctx = PlanContext(reason="timeout", failed_skill="wipe_patch", failed_path="root/1", completed=["grasp_sponge"])
    assert (
        ctx.describe() == "The skill wipe_patch at root/1 failed: timeout. Already completed, in order: grasp_sponge."
    )
