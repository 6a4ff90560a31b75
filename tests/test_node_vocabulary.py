"""The behaviour-tree node vocabulary is defined once (``planners.spec``) and every reader follows it:
the planner prompt, the reply extractor, the schema, tree walking, replanning, the executive's
builders and ``robomatch tree``."""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import py_trees
import pytest
from planners_support import sim_like_library

import planners.spec as spec
from planners.base import PlanContext
from planners.extract import extract_plan
from planners.prompts import system_prompt
from planners.replan import remaining_work
from planners.spec import (
    NODE_SPECS,
    NodeSpec,
    RetrySpec,
    SequenceSpec,
    SkillNodeSpec,
    iter_nodes,
    node_guide,
    tree_json_schema,
    tree_to_dict,
)
from robomatch_bt import compose
from robomatch_bt.cli import main
from robomatch_bt.cli.tree import dot, outline

LIB = sim_like_library()


class InvertSpec(NodeSpec):
    """A node type the repository does not have: what adding one to the spec reaches."""

    guide: ClassVar[str] = '- "invert": {"type": "invert", "child": {...}}: succeeds when its child fails.'
    arity = "one"
    dot_shape = "triangle"

    type: Literal["invert"] = "invert"
    child: SkillNodeSpec

    def summary(self) -> str:
        return "invert (success <-> failure)"


def test_every_node_type_has_one_builder_and_one_compose_function() -> None:
    assert set(compose.BUILDERS) == set(NODE_SPECS)
    for name in NODE_SPECS:
        assert callable(getattr(compose, name)), f"robomatch_bt.compose has no {name}(...) builder"


def test_every_node_type_is_explained_in_the_prompt_the_schema_and_the_tree_cli(
    capsys: pytest.CaptureFixture[str],
) -> None:
    prompt = system_prompt(LIB)
    assert main(["tree", "types"]) == 0
    listed = capsys.readouterr().out
    mapping = tree_json_schema()["discriminator"]["mapping"]
    assert set(mapping) == set(NODE_SPECS)
    for name, cls in NODE_SPECS.items():
        assert cls.type_name() == name
        assert cls.guide in node_guide() and cls.guide in prompt and cls.guide in listed


def test_a_node_type_added_to_the_spec_reaches_every_reader(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(spec.NODE_SPECS, "invert", InvertSpec)
    # explained: the planner prompt and `robomatch tree types` read the spec at call time
    assert InvertSpec.guide in node_guide()
    assert InvertSpec.guide in system_prompt(LIB)
    assert main(["tree", "types"]) == 0
    assert InvertSpec.guide in capsys.readouterr().out
    # recognised in a model's reply as a tree
    reply = extract_plan('Reasoning first.\n{"type": "invert", "child": {"type": "skill", "name": "grasp_trash"}}')
    assert reply.tree == {"type": "invert", "child": {"type": "skill", "name": "grasp_trash"}}

    tree = SequenceSpec.model_construct(
        type="sequence",
        label=None,
        children=[InvertSpec(child=SkillNodeSpec(name="grasp_trash")), SkillNodeSpec(name="move_to_bin")],
    )
    # walked, outlined and drawn through the node's own declarations
    assert [p for p, _, _ in iter_nodes(tree)] == ["root", "root/0", "root/0/child", "root/1"]
    text = outline(tree)
    assert "  invert (success <-> failure)  [root/0]" in text and "skill grasp_trash  [root/0/child]" in text
    drawing = dot(tree)
    assert 'n1 [label="invert", shape=triangle];' in drawing and "n1 -> n2;" in drawing
    # rebuilt by replanning like any one-child node
    failed = remaining_work(tree, PlanContext(failed_skill="grasp_trash", failed_path="root/0/child"))
    assert failed is not None
    inverted = failed.children[0]  # type: ignore[union-attr]
    assert isinstance(inverted, InvertSpec) and isinstance(inverted.child, RetrySpec)
    done = remaining_work(tree, PlanContext(completed=["grasp_trash"], failed_skill="move_to_bin"))
    assert done is not None and [tree_to_dict(c)["type"] for c in done.children] == ["retry"]  # type: ignore[union-attr]
    # built by the executive once it has a builder for it, and refused clearly before
    with pytest.raises(TypeError, match="InvertSpec"):
        compose.build(tree, LIB)

    def invert(node: Any, kids: list[py_trees.behaviour.Behaviour], owners: Any, path: str) -> Any:
        return py_trees.decorators.Inverter(name=node.label or "invert", child=kids[0])

    monkeypatch.setitem(compose.BUILDERS, "invert", invert)
    root = compose.build(tree, LIB)
    first = root.children[0]
    assert isinstance(first, py_trees.decorators.Inverter) and first.decorated.name == "grasp_trash"
