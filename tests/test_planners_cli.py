"""``robomatch plan``: offline and VLM planning from the command line, JSON output, failures."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from planners_support import ChatServer, Reply

from planners.spec import skill_names, tree_from_dict, tree_from_json
from planners.vlm import ENV_API_KEY
from robomatch_bt.cli import main

CLEAN = ["grasp_trash", "move_to_bin", "throw_trash", "return_to_start"]


def test_offline_from_a_simulated_scene_as_json(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["plan", "clean up the trash on the table", "--task", "clean_trash", "--seed", "2", "--json"])
    out = capsys.readouterr()
    assert code == 0, out.err
    data = json.loads(out.out)
    assert set(data) == {"reasoning", "tree"}
    assert skill_names(tree_from_dict(data["tree"])) == CLEAN
    assert "green object" in data["reasoning"]


def test_offline_from_a_png_prints_reasoning_and_tree(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    img = np.full((240, 320, 3), 190, dtype=np.uint8)
    img[70:160, 60:260] = (115, 165, 222)  # BGR tan table
    img[100:110, 100:110] = (30, 30, 200)  # BGR red cube
    png = tmp_path / "scene.png"
    cv2.imwrite(str(png), img)
    out_file = tmp_path / "tree.json"
    code = main(["plan", "hand the cube over", "--image", str(png), "--out", str(out_file)])
    out = capsys.readouterr().out
    assert code == 0
    assert out.startswith("Reasoning:\nI understood: transfer_cube") and "\nTree:\n" in out
    assert skill_names(tree_from_json(out_file.read_text())) == ["grasp_cube", "handover_cube"]


def test_an_instruction_it_cannot_do_exits_non_zero(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["plan", "bake a cake"])
    out = capsys.readouterr()
    assert code == 1 and out.out == ""
    assert out.err.startswith("error: I cannot map 'bake a cake'") and "What I can do:" in out.err


def test_a_missing_image_file(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", "clean the trash", "--image", "/nonexistent/scene.png"]) == 2
    assert "cannot read the image" in capsys.readouterr().err


@pytest.fixture
def server() -> Iterator[ChatServer]:
    s = ChatServer().start()
    yield s
    s.close()


def test_vlm_from_the_command_line(
    server: ChatServer, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv(ENV_API_KEY, "cli-secret-key-42")
    tree = {"type": "sequence", "children": [{"type": "skill", "name": n} for n in CLEAN]}
    server.push(Reply("<think>trash on the table</think><answer>" + json.dumps(tree) + "</answer>"))
    code = main(["plan", "clean up", "--planner", "vlm", "--vlm-url", server.url, "--vlm-model", "glm-4.1v", "--json"])
    out = capsys.readouterr()
    assert code == 0, out.err
    data = json.loads(out.out)
    assert data["reasoning"] == "trash on the table"
    assert skill_names(tree_from_dict(data["tree"])) == CLEAN
    assert server.requests[0]["body"]["model"] == "glm-4.1v"
    assert server.requests[0]["headers"]["Authorization"] == "Bearer cli-secret-key-42"
    assert "cli-secret-key-42" not in out.out + out.err


def test_vlm_failure_exits_non_zero(
    server: ChatServer, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv(ENV_API_KEY, "cli-secret-key-42")
    server.push(Reply(status=401, body=b"bad key cli-secret-key-42"))
    code = main(["plan", "clean up", "--planner", "vlm", "--vlm-url", server.url, "--vlm-model", "m"])
    err = capsys.readouterr().err
    assert code == 1 and "HTTP 401" in err and "cli-secret-key-42" not in err


def test_a_plan_for_a_task_scene_fits_the_library_run_tree_uses(tmp_path: Path) -> None:
    from hardware.sim.tasks import available_task_names
    from planners.spec import problems
    from skills.sim_experts import sim_expert_library

    task = "deliver_tool" if "deliver_tool" in available_task_names() else "clean_trash"
    out = tmp_path / "tree.json"
    assert (
        main(
            [
                "plan",
                "bring the tools to the workbench" if task == "deliver_tool" else "clean up",
                "--task",
                task,
                "--out",
                str(out),
            ]
        )
        == 0
    )
    tree = tree_from_json(out.read_text())
    assert problems(tree, sim_expert_library([task])) == []
    assert skill_names(tree)[-1] == "return_to_start"
