"""End to end: a sentence becomes a plan, a tree, a run on the simulated robot, logs and a recording."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hardware.interface import Action
from robomatch_bt.cli import main
from robomatch_bt.transitions import read_transitions
from robomatch_bt.viz import read_entities

ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def _run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict[str, object]]:
    code = main(["run", *argv, "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    return code, json.loads(out[-1])


def test_clean_trash_from_a_sentence_with_rerun_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rrd = tmp_path / "run.rrd"
    code, s = _run_json(
        capsys,
        "please clean up the trash",
        "--task",
        "clean_trash",
        "--seed",
        "3",
        "--rerun",
        str(rrd),
        "--log-dir",
        str(tmp_path / "logs"),
    )
    assert code == 0 and s["status"] == "SUCCESS", s
    for key in ("status", "instruction", "tree", "subtasks", "replans", "transitions_file", "rerun_file"):
        assert key in s
    assert [t["skill"] for t in s["subtasks"]] == ["grasp_trash", "move_to_bin", "throw_trash", "return_to_start"]  # type: ignore[index,union-attr]
    assert all(t["status"] == "SUCCESS" for t in s["subtasks"])  # type: ignore[index,union-attr]
    assert s["instruction"] == "please clean up the trash"
    events = read_transitions(Path(str(s["transitions_file"])))
    successes = [e.skill for e in events if e.skill and e.to_status == "SUCCESS"]
    assert successes == ["grasp_trash", "move_to_bin", "throw_trash", "return_to_start"]
    entities = read_entities(rrd)
    for expected in ("cameras/cam_high", "robot/qpos/left", "robot/ee_quat/left", "tree/subtasks", "tree/transitions"):
        assert expected in entities
    assert any(e.startswith("world/geoms/") for e in entities), "the simulated robot in 3-D is missing"
    assert any(e.startswith("tree/nodes/") for e in entities)


def test_transfer_cube_from_a_sentence(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, s = _run_json(capsys, "hand the cube over to the other arm", "--seed", "1", "--log-dir", str(tmp_path))
    assert code == 0 and s["status"] == "SUCCESS", s
    assert s["task"] == "transfer_cube"  # inferred from the sentence
    skills = [t["skill"] for t in s["subtasks"]]  # type: ignore[union-attr]
    assert "grasp_cube" in skills and "handover_cube" in skills
    assert skills.index("grasp_cube") < skills.index("handover_cube")
    assert s["ground_truth"] == {"task_success": True}  # beside the tree's verdict, the simulator's


def test_a_run_cut_short_says_the_simulator_saw_the_task_undone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, s = _run_json(
        capsys, "hand the cube over to the other arm", "--seed", "1", "--max-seconds", "0.4", "--log-dir", str(tmp_path)
    )
    assert code != 0 and s["status"] != "SUCCESS"
    assert s["ground_truth"] == {"task_success": False}


def test_an_instruction_nobody_can_do_fails_before_the_robot_moves(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["run", "bake a chocolate cake", "--task", "clean_trash", "--log-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 1
    assert "planning failed" in err and "clean" in err  # says what it can do instead


def test_ctrl_c_stops_the_robot_and_keeps_the_logs(tmp_path: Path) -> None:
    """In process: Ctrl-C arrives mid-run; the robot is stopped, the run is INTERRUPTED, logs complete."""
    from hardware.sim.robot import SimRobot
    from planners.offline import OfflinePlanner
    from robomatch_bt.command import run_command
    from skills.sim_experts import sim_expert_library

    class CtrlCAt(SimRobot):
        stops = 0

        def act(self, action: Action) -> None:
            if self.step_count == 120:
                raise KeyboardInterrupt
            super().act(action)

        def stop(self) -> None:
            CtrlCAt.stops += 1
            super().stop()

    robot = CtrlCAt("clean_trash", seed=0, render=True)
    with robot:
        result = run_command(
            "clean up the trash", robot, sim_expert_library(["clean_trash"]), OfflinePlanner(), log_dir=tmp_path
        )
        assert result.status == "INTERRUPTED"
        assert CtrlCAt.stops >= 1
        assert np.allclose(robot.observe().base_vel, 0.0)
    events = read_transitions(Path(str(result.run.transitions_file)))
    assert events and events[0].skill == "grasp_trash"
    seqs = [e.seq for e in events]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # nothing lost before the interrupt
    assert events[-1].to_status in ("INVALID", "FAILURE")  # the running skill was closed, not left RUNNING


def test_sigint_to_the_cli_process_leaves_complete_logs(tmp_path: Path) -> None:
    """A real SIGINT to `robomatch run`: it exits 130, every transition line parses, the .rrd reads back."""
    rrd = tmp_path / "run.rrd"
    logs = tmp_path / "logs"
    cmd = [sys.executable, "-m", "robomatch_bt", "run", "clean up the trash", "--task", "clean_trash"]
    cmd += ["--rerun", str(rrd), "--log-dir", str(logs), "--json"]
    # a background job (CI, nohup) starts with SIGINT ignored; a terminal gives the default
    restore = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=restore)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # wait until the run is under way
        files = list(logs.glob("*.jsonl"))
        if files and files[0].read_text().count("\n") >= 2:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["status"] == "INTERRUPTED"
    events = read_transitions(Path(summary["transitions_file"]))
    assert len(events) >= 2
    assert "robot/qpos/left" in read_entities(rrd)
