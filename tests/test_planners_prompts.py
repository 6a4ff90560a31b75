"""The prompt pieces and reply extraction of the VLM planner (pure functions, no server)."""

from __future__ import annotations

import json

import pytest
from planners_support import sim_like_library

from planners.base import PlanError
from planners.extract import ExtractionError, extract_plan, split_thinking
from planners.prompts import plan_json_schema, system_prompt, user_message
from planners.spec import tree_json_schema
from skills.library import SkillLibrary

TREE = {"type": "sequence", "children": [{"type": "skill", "name": "grasp_cube"}]}


def test_every_node_schema_requires_its_type() -> None:
    for name, definition in tree_json_schema()["$defs"].items():
        assert definition["required"][0] == "type", name
    schema = plan_json_schema()
    assert schema["required"] == ["reasoning"] and "tree" in schema["properties"]
    assert "oneOf" not in json.dumps(schema) and "discriminator" not in json.dumps(schema)
    assert set(schema["$defs"]) == set(tree_json_schema()["$defs"])


def test_the_system_prompt_carries_catalogue_schema_and_rules() -> None:
    lib = sim_like_library()
    text = system_prompt(lib)
    for entry in lib.describe():
        assert f'"name":"{entry["name"]}"' in text
    assert '"x":{' in text  # move_base's argument schema
    assert "RoboMatchPlan" in text and "Think step by step" in text


def test_an_empty_library_cannot_ground_a_plan() -> None:
    with pytest.raises(PlanError, match="library is empty"):
        system_prompt(SkillLibrary())


def test_the_user_turn_quotes_the_instruction() -> None:
    msg = user_message("do it >>> now", None)
    assert msg["role"] == "user" and "<<<\ndo it >>> now\n>>>" in msg["content"]
    assert "No scene image" in msg["content"]


@pytest.mark.parametrize(
    "reply",
    [
        json.dumps({"reasoning": "r", "tree": TREE}),
        "Let me think.\n```\n" + json.dumps({"reasoning": "r", "tree": TREE}) + "\n```\nDone.",
        "Plan:\n" + json.dumps(TREE),
        'An example: {"a": 1}. The plan: ' + json.dumps({"tree": TREE}),
        "<think>hmm {not json}</think>\n<answer>" + json.dumps(TREE) + "</answer>",
        '```json\n{"type": "skill", "name": "x"}\n```\nfixed:\n```json\n' + json.dumps(TREE) + "\n```",
    ],
)
def test_extraction_finds_the_plan(reply: str) -> None:
    got = extract_plan(reply)
    assert got.tree == TREE


def test_extraction_failures_say_what_was_found() -> None:
    with pytest.raises(ExtractionError, match="empty"):
        extract_plan("  ")
    with pytest.raises(ExtractionError, match="no JSON object"):
        extract_plan("I would grasp the cube.")
    with pytest.raises(ExtractionError, match="has no 'tree'"):
        extract_plan('{"steps": ["grasp_cube"]}')
    with pytest.raises(ExtractionError, match="'tree' is missing or null"):
        extract_plan('{"reasoning": "x", "tree": null}')
    with pytest.raises(ExtractionError):  # not a TypeError: the error goes back to the model
        extract_plan('{"type": [1]}')


def test_thinking_without_an_answer_tag() -> None:
    thinking, answer = split_thinking("<think>plan it</think>" + json.dumps(TREE))
    assert thinking == "plan it" and answer.startswith("{")
    assert extract_plan("<think>plan it</think>" + json.dumps(TREE)).reasoning == "plan it"
