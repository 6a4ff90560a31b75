"""The executive on the real MuJoCo simulation: clean_trash from a JSON tree of the four
simulated-expert skills, the CLI, and skills that run on any robot."""

from __future__ import annotations

import json
import os
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robomatch_bt.cli import main
from robomatch_bt.compose import sequence, skill
from robomatch_bt.executive import Executive
from robomatch_bt.testing import FakeRobot, assert_subtask_order, run_tree_in_sim
from robomatch_bt.transitions import read_transitions
from skills.sim_experts import sim_expert_library

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: offscreen rendering for --video

ROOT = Path(__file__).resolve().parents[1]
TREE = ROOT / "examples" / "trees" / "clean_trash.json"
CLEAN_TRASH = ["grasp_trash", "move_to_bin", "throw_trash", "return_to_start"]


def test_clean_trash_json_tree_succeeds_with_its_four_subtasks_in_order(tmp_path: Path) -> None:
    result = run_tree_in_sim(TREE, "clean_trash", seed=0, log_dir=tmp_path)
    assert result.status == "SUCCESS", result.reason
    assert_subtask_order(result, CLEAN_TRASH)
    assert result.transitions_file is not None
    events = read_transitions(result.transitions_file)
    ends = [e for e in events if e.skill is not None and e.to_status == "SUCCESS"]
    assert [e.skill for e in ends] == CLEAN_TRASH
    assert [e.tick for e in ends] == sorted(e.tick for e in ends)
    for e in ends:  # step-wise saving: s_t and a_t at every subtask boundary
        assert e.state is not None and len(e.state.qpos) == 14 and len(e.state.base_pose) == 3
        assert e.action is not None and len(e.action.qpos) == 14 and len(e.action.base_vel) == 2
        q = np.asarray(e.state.ee_quat)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    assert result.ticks < 1.5 * 1500


def test_a_tree_with_conditions_fallbacks_and_retries_runs_clean_trash() -> None:
    result = run_tree_in_sim(ROOT / "examples" / "trees" / "clean_trash_robust.json", "clean_trash", seed=2)
    assert result.status == "SUCCESS", result.reason
    assert_subtask_order(result, CLEAN_TRASH)
    verdicts = [(e.node_name, e.to_status) for e in result.transitions if e.node_type == "ConditionNode"]
    assert verdicts[:2] == [("grasp_trash?", "FAILURE"), ("throw_trash?", "FAILURE")]
    assert verdicts[-1] == ("clean_trash_success?", "SUCCESS")


def test_run_tree_cli_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["run-tree", str(TREE), "--task", "clean_trash", "--seed", "1", "--log-dir", str(tmp_path), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["status"] == "SUCCESS" and out["seed"] == 1
    assert out["ticks"] > 0 and Path(out["transitions_file"]).exists()
    assert [s["skill"] for s in out["subtasks"]] == CLEAN_TRASH
    assert all({"skill", "status", "start_tick", "end_tick"} <= set(s) for s in out["subtasks"])
    starts = [s["start_tick"] for s in out["subtasks"]]
    assert starts == sorted(starts) and out["subtasks"][-1]["end_tick"] <= out["ticks"]


def test_run_tree_cli_refuses_a_bad_tree_and_an_unknown_task(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"type": "skill", "name": "grasp_trsh"}))
    assert main(["run-tree", str(bad), "--task", "clean_trash", "--log-dir", str(tmp_path)]) == 1
    assert "did you mean grasp_trash" in capsys.readouterr().err
    assert main(["run-tree", str(TREE), "--task", "clean_dishes", "--log-dir", str(tmp_path)]) == 1
    assert "valid task names" in capsys.readouterr().err


def test_sim_expert_skills_are_named_by_subtask_and_say_why_they_fail_off_sim() -> None:
    lib = sim_expert_library(["clean_trash"])
    for name in CLEAN_TRASH:
        s = lib.get(name)
        assert s.spec.task == "clean_trash" and s.spec.subtask == name
    assert {"move_base", "home_arms", "open_gripper"} <= set(lib.names())
    assert "clean_trash_success" in lib.checker_names()
    check = lib.get("grasp_trash").checker.check(FakeRobot().observe())
    assert not check.done and "obs.sim is None" in check.reason
    robot = FakeRobot()
    res = Executive(robot, lib).run(skill("grasp_trash"))
    assert res.status == "FAILURE" and "privileged state" in res.reason and robot.stop_calls == 1


def test_classical_skills_drive_the_simulated_robot() -> None:
    tree = sequence(
        skill("move_base", x=0.3, y=0.15, theta=0.5), skill("home_arms"), skill("open_gripper", arm="right")
    )
    result = run_tree_in_sim(tree, "clean_trash", seed=0, max_seconds=30)
    assert result.status == "SUCCESS", result.reason
    assert_subtask_order(result, ["move_base", "home_arms", "open_gripper"])
    end = [e for e in result.transitions if e.skill == "move_base" and e.to_status == "SUCCESS"][0]
    assert end.state is not None
    x, y, th = end.state.base_pose
    assert abs(x - 0.3) < 0.05 and abs(y - 0.15) < 0.05 and abs(th - 0.5) < 0.05


def test_cli_tree_show_and_skills_list(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["tree", "show", str(TREE)]) == 0
    out = capsys.readouterr().out
    assert "skill grasp_trash  [root/0]" in out and "skill return_to_start  [root/3]" in out
    assert main(["tree", "show", str(TREE), "--dot"]) == 0
    dot = capsys.readouterr().out
    assert dot.startswith("digraph") and dot.count("->") >= 4
    assert main(["skills", "list", "--json", "--task", "clean_trash"]) == 0
    names = [e["name"] for e in json.loads(capsys.readouterr().out)]
    assert names[:4] == CLEAN_TRASH and "move_base" in names
    assert main(["tree", "validate", str(TREE), "--task", "clean_trash"]) == 0


def test_run_tree_cli_records_a_video(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cv2 = pytest.importorskip("cv2")
    video = tmp_path / "run.mp4"
    args = ["run-tree", str(TREE), "--task", "clean_trash", "--log-dir", str(tmp_path), "--max-seconds", "0.5"]
    code = main([*args, "--video", str(video), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["status"] == "FAILURE" and "time limit" in out["reason"]
    cap = cv2.VideoCapture(str(video))
    frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert frames == out["ticks"] == 25


def test_skills_cost_prints_the_pvedp_cost_table(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    fake = types.ModuleType("skills.pvedp.cost")

    def cost_table(preset: str) -> list[dict[str, Any]]:
        if preset != "small":
            raise KeyError(f"unknown preset {preset!r}; presets: small")
        return [
            {"variant": "pvedp", "params": 1234567, "gflops": 2.5},
            {"variant": "dp", "params": 1000, "gflops": 1.0},
        ]

    fake.cost_table = cost_table  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "skills.pvedp.cost", fake)
    assert main(["skills", "cost", "--config", "small"]) == 0
    out = capsys.readouterr().out
    assert "pvedp" in out and "1,234,567" in out and "2.500" in out
    assert main(["skills", "cost", "--config", "huge"]) == 1
    assert "unknown preset" in capsys.readouterr().err
