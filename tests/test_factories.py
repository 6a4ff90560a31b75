"""One planner factory and one skill-library builder for every command (robomatch_bt.factories):
``plan`` and ``run`` given the same arguments see the same skills and the same planner."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from planners.base import PlanError
from planners.offline import OfflinePlanner
from planners.spec import problems, skill_names, tree_from_json
from planners.vlm import VLMPlanner
from robomatch_bt import factories
from robomatch_bt.cli import build_parser, main
from skills.sim_experts import sim_expert_library

TREE = {"type": "sequence", "children": [{"type": "skill", "name": "grasp_trash"}]}


class Seen(Exception):
    """Raised by the recording stand-ins: the command got as far as asking the factory."""


@pytest.fixture
def libraries(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Any, ...]]:
    calls: list[tuple[Any, ...]] = []

    def record(
        skills: str,
        task: str | None = None,
        sim_checkers: bool = False,
        backend: str | None = None,
        plugins: Any = (),
        realtime: bool = False,
    ) -> Any:
        calls.append((skills, task, tuple(plugins)))
        raise Seen

    monkeypatch.setattr(factories, "load_library", record)
    return calls


def _library_call(argv: list[str], calls: list[tuple[Any, ...]]) -> tuple[Any, ...]:
    calls.clear()
    with pytest.raises(Seen):
        main(argv)
    assert len(calls) == 1, calls
    return calls[0]


def test_plan_and_run_ask_for_the_same_library(libraries: list[tuple[Any, ...]], tmp_path: Path) -> None:
    plugin = ["--plugin", "my_skills:skills"]
    for words, task in [("deliver the tool", "deliver_tool"), ("please clean up the trash", "clean_trash")]:
        planned = _library_call(["plan", words, *plugin], libraries)
        ran = _library_call(["run", words, *plugin], libraries)
        assert planned == ran == ("sim-experts", task, ("my_skills:skills",))
    skills = str(tmp_path)
    planned = _library_call(["plan", "hand the cube over", "--task", "insertion", "--skills", skills], libraries)
    assert planned == _library_call(["run", "hand the cube over", "--task", "insertion", "--skills", skills], libraries)
    assert planned == (skills, "insertion", ())


def test_every_command_that_loads_skills_goes_through_the_one_builder(
    libraries: list[tuple[Any, ...]], tmp_path: Path
) -> None:
    tree = tmp_path / "tree.json"
    tree.write_text(json.dumps(TREE))
    flags = ["--task", "clean_trash", "--plugin", "a:b"]
    commands = [
        ["plan", "clean up the trash", *flags],
        ["run", "clean up the trash", *flags],
        ["run-tree", str(tree), *flags],
        ["eval", "--skills", "sim-experts", "--seeds", "1", *flags],
        ["skills", "list", *flags],
        ["tree", "validate", str(tree), *flags],
    ]
    seen = {argv[0]: _library_call(argv, libraries) for argv in commands}
    assert set(seen.values()) == {("sim-experts", "clean_trash", ("a:b",))}, seen


def test_plan_and_run_build_their_planner_in_the_one_factory(monkeypatch: pytest.MonkeyPatch) -> None:
    made: list[tuple[str, factories.PlannerOptions]] = []

    def recording(name: str) -> Any:
        def factory(options: factories.PlannerOptions) -> Any:
            made.append((name, options))
            raise Seen

        return factory

    for name in list(factories.PLANNERS):
        monkeypatch.setitem(factories.PLANNERS, name, recording(name))
    flags = ["--no-scene-check", "--vlm-timeout", "5", "--vlm-retries", "1", "--vlm-url", "http://127.0.0.1:9/v1"]
    for planner in ("offline", "vlm"):
        for command in ("plan", "run"):
            with pytest.raises(Seen):
                main([command, "clean up the trash", "--planner", planner, *flags])
        assert made[-1] == made[-2] and made[-1][0] == planner
        options = made[-1][1]
        assert (options.check_scene, options.vlm_timeout_s, options.vlm_retries) == (False, 5.0, 1)
        assert options.vlm_url == "http://127.0.0.1:9/v1"


def test_the_planner_choices_are_the_factorys_names() -> None:
    parser = build_parser()
    for command in ("plan", "run"):
        with pytest.raises(SystemExit):
            parser.parse_args([command, "x", "--planner", "nope"])
    assert isinstance(factories.make_planner("offline"), OfflinePlanner)
    assert not factories.make_planner("offline", check_scene=False).check_scene  # type: ignore[attr-defined]
    vlm = factories.make_planner("vlm", "http://127.0.0.1:9/v1", "m", vlm_timeout_s=7, vlm_retries=0)
    assert isinstance(vlm, VLMPlanner) and vlm.timeout_s == 7 and vlm.max_retries == 0
    with pytest.raises(PlanError, match="valid planners: offline, vlm"):
        factories.make_planner("nope")


def test_a_plan_without_a_task_fits_the_library_run_and_run_tree_use(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``deliver_tool``'s last subtask shares its name with ``clean_trash``'s: among every task's
    skills it is ``deliver_tool.return_to_start``, which the task's own library does not have."""
    out = tmp_path / "tree.json"
    assert main(["plan", "deliver the tool", "--out", str(out), "--json"]) == 0
    tree = tree_from_json(out.read_text())
    assert skill_names(tree)[-1] == "return_to_start"
    assert problems(tree, factories.load_library("sim-experts", factories.infer_task("deliver the tool"))) == []
    assert problems(tree, sim_expert_library(["deliver_tool"])) == []
    capsys.readouterr()
    assert main(["tree", "validate", str(out), "--task", "deliver_tool"]) == 0
    assert "valid" in capsys.readouterr().out


def test_tree_validate_sees_plugin_skills(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    example = Path(__file__).resolve().parents[1] / "examples" / "my_skills.py"
    tree = tmp_path / "tree.json"
    tree.write_text(json.dumps({"type": "skill", "name": "wave_right_wrist", "args": {"angle": 0.3}}))
    assert main(["tree", "validate", str(tree), "--task", "transfer_cube"]) == 1
    assert "unknown skill 'wave_right_wrist'" in capsys.readouterr().err
    assert main(["tree", "validate", str(tree), "--task", "transfer_cube", "--plugin", f"{example}:skills"]) == 0


def _copy_trained(src: str, dst: Path, **skill_json: Any) -> Path:
    """A trained skill's loadable files (``trained/<src>``) in ``dst``, its skill.json updated."""
    root = Path(__file__).resolve().parents[1] / "trained" / src
    dst.mkdir(parents=True)
    for name in ("model.safetensors", "checkpoint.json"):
        (dst / name).write_bytes((root / name).read_bytes())
    meta = json.loads((root / "skill.json").read_text()) | skill_json
    (dst / "skill.json").write_text(json.dumps(meta))
    return dst


def test_a_folder_missing_a_subtask_warns_which_subtasks_the_experts_run(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    _copy_trained("grasp_cube", tmp_path / "lib" / "grasp_cube", checker="sim")
    with caplog.at_level("INFO", logger="robomatch_bt.factories"):
        library = factories.load_library(str(tmp_path / "lib"), "transfer_cube")
    assert library.get("grasp_cube").meta["checker"] == "sim"
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1 and "handover_cube" in warnings[0] and "scripted expert runs it" in warnings[0]


def test_a_folder_of_a_whole_task_policy_does_not_warn_about_subtask_experts(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """An end-to-end policy runs as the tree's only leaf: the subtask experts it does not use are no warning."""
    _copy_trained(
        "grasp_cube", tmp_path / "e2e" / "transfer_cube_e2e", name="transfer_cube_e2e", subtask=None, checker="sim"
    )
    with caplog.at_level("INFO", logger="robomatch_bt.factories"):
        library = factories.load_library(str(tmp_path / "e2e"), "transfer_cube")
    assert library.get("transfer_cube_e2e").meta["checker"] == "sim"  # done when the whole task is
    assert not [r for r in caplog.records if r.levelname == "WARNING"]
    (info,) = [r.getMessage() for r in caplog.records if "whole-task skill" in r.getMessage()]
    assert "transfer_cube_e2e" in info
