"""Tree files: building, and every kind of invalid file gives an error that names the problem."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import py_trees
import pytest
from pydantic import BaseModel, ConfigDict, Field

from planners.spec import MAX_DEPTH, TreeSpecError, tree_from_json, tree_to_json
from robomatch_bt.compose import build, condition, fallback, load_tree, parallel, retry, sequence, skill
from robomatch_bt.executive import Executive
from robomatch_bt.nodes import ConditionNode, SkillNode
from robomatch_bt.retry_decorator import Retry
from robomatch_bt.testing import FakeRobot, make_skill
from skills.library import SkillLibrary


class GraspArgs(BaseModel):
    model_config = ConfigDict(extra="forbid")
    arm: str = Field(pattern="^(left|right)$")
    force: float = Field(default=1.0, gt=0)


def library() -> SkillLibrary:
    return SkillLibrary(
        [
            make_skill("grasp_trash", args=GraspArgs),
            make_skill("move_to_bin"),
            make_skill("throw_trash"),
        ]
    )


def write(tmp_path: Path, tree: Any) -> Path:
    p = tmp_path / "tree.json"
    p.write_text(tree if isinstance(tree, str) else json.dumps(tree))
    return p


def errors_of(tmp_path: Path, tree: Any) -> str:
    with pytest.raises(TreeSpecError) as info:
        build(load_tree(write(tmp_path, tree)), library())
    return str(info.value)


def test_builders_round_trip_through_json_and_build_the_right_behaviours() -> None:
    tree = sequence(
        fallback(condition("grasp_trash", arm="right"), retry(skill("grasp_trash", arm="right"), attempts=3)),
        parallel(skill("move_to_bin", timeout_s=5), skill("throw_trash"), policy="one"),
        label="clean",
    )
    assert tree_from_json(tree_to_json(tree)) == tree
    root = build(tree, library())
    assert isinstance(root, py_trees.composites.Sequence) and root.name == "clean" and root.memory
    sel = root.children[0]
    assert isinstance(sel, py_trees.composites.Selector)
    assert isinstance(sel.children[0], ConditionNode)
    rt = sel.children[1]
    assert isinstance(rt, Retry) and rt.num_failures == 3
    leaf = rt.decorated
    assert isinstance(leaf, SkillNode) and leaf.args_dict == {"arm": "right", "force": 1.0} and leaf.arms == "right"
    par = root.children[1]
    assert isinstance(par, py_trees.composites.Parallel)
    assert isinstance(par.children[0], SkillNode) and par.children[0].timeout_s == 5


def test_unknown_skill_names_the_nearest_valid_names(tmp_path: Path) -> None:
    msg = errors_of(tmp_path, {"type": "sequence", "children": [{"type": "skill", "name": "grasp_trsh"}]})
    assert "at root/0: unknown skill 'grasp_trsh'" in msg and "did you mean grasp_trash" in msg


def test_bad_args_are_named(tmp_path: Path) -> None:
    msg = errors_of(tmp_path, {"type": "skill", "name": "grasp_trash", "args": {"arm": "middle", "force": -1}})
    assert "argument arm" in msg and "argument force" in msg and "its arguments: arm, force" in msg
    missing = errors_of(tmp_path, {"type": "skill", "name": "grasp_trash"})
    assert "argument arm: Field required" in missing
    extra = errors_of(tmp_path, {"type": "skill", "name": "move_to_bin", "args": {"speed": 2}})
    assert "argument speed: Extra inputs are not permitted" in extra


def test_extra_keys_and_bad_types_are_named(tmp_path: Path) -> None:
    msg = errors_of(tmp_path, {"type": "sequence", "children": [{"type": "skill", "name": "move_to_bin", "colour": 1}]})
    assert "colour" in msg and "Extra inputs are not permitted" in msg
    msg = errors_of(tmp_path, {"type": "loop", "children": []})
    assert "type must be one of: skill, sequence, fallback, parallel, retry, condition" in msg
    msg = errors_of(tmp_path, {"type": "retry", "child": {"type": "skill", "name": "move_to_bin"}, "attempts": "many"})
    assert "attempts" in msg
    msg = errors_of(tmp_path, {"type": "sequence", "children": []})
    assert "children" in msg
    assert "not valid JSON" in errors_of(tmp_path, '{"type": "skill", "name": ')


def test_too_deep_and_unknown_checker_are_refused(tmp_path: Path) -> None:
    node: dict[str, Any] = {"type": "skill", "name": "move_to_bin"}
    for _ in range(MAX_DEPTH + 1):
        node = {"type": "sequence", "children": [node]}
    msg = errors_of(tmp_path, node)
    assert f"at most {MAX_DEPTH} are allowed" in msg
    msg = errors_of(tmp_path, {"type": "condition", "checker": "trash_in_bim"})
    assert "unknown checker 'trash_in_bim'" in msg


def test_bad_condition_args_are_refused(tmp_path: Path) -> None:
    msg = errors_of(tmp_path, {"type": "condition", "checker": "grasp_trash", "args": {"arm": "up"}})
    assert "condition 'grasp_trash' argument arm" in msg


def test_missing_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(TreeSpecError, match="cannot read tree file"):
        load_tree(tmp_path / "nope.json")


def test_an_invalid_tree_never_moves_the_robot() -> None:
    robot = FakeRobot()
    with pytest.raises(TreeSpecError, match="unknown skill"):
        Executive(robot, library()).run(skill("fly"))
    assert robot.actions == []
