"""Whole-task evaluation through the tree: per-stage success, intervals, table and plot, and which
policy and checker ran each subtask."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from robomatch_bt.cli import main
from robomatch_bt.factories import load_library
from robomatch_bt.task_eval import evaluate_task, markdown_table, summarise
from skills.evaluate import wilson_interval


def test_wilson_interval_matches_known_values() -> None:
    lo, hi = wilson_interval(45, 50)
    assert lo == pytest.approx(0.7864, abs=1e-3) and hi == pytest.approx(0.9565, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == 1.0
    assert all(v != v for v in wilson_interval(0, 0))  # nan for no trials
    for n in range(1, 60):  # every interval holds its own rate (a plot's error bars are never negative)
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            assert lo <= k / n <= hi


def test_eval_whole_task_reports_each_stage(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = tmp_path / "res" / "transfer_cube.json"
    rc = main(["eval", "--skills", "sim-experts", "--task", "transfer_cube", "--seeds", "0-1", "--report", str(report)])
    assert rc == 0
    summary = json.loads(report.read_text())
    assert [s["stage"] for s in summary["stages"]] == ["right_touch", "right_lift", "left_touch", "handover"]
    assert summary["successes"] == 2 and summary["n"] == 2
    assert summary["ran"] == [
        {"skill": "grasp_cube", "policy": "ExpertPolicy", "checker": "PredicateChecker"},
        {"skill": "handover_cube", "policy": "ExpertPolicy", "checker": "PredicateChecker"},
    ]
    assert report.with_suffix(".png").stat().st_size > 0
    assert "| **whole task** | | 2/2 | 100% |" in report.with_suffix(".md").read_text()
    assert "right_lift" in capsys.readouterr().out


def test_a_stage_after_a_missed_one_never_counts() -> None:
    from robomatch_bt.compose import sequence, skill

    library = load_library("sim-experts", "transfer_cube")
    # the handover alone, without the grasp first: nothing is held, so no stage is reached in order
    outcomes = evaluate_task(
        library, "transfer_cube", [0], render=False, tree=sequence(skill("handover_cube")), max_seconds=1.0
    )
    (o,) = outcomes
    assert not o.success and o.tree_status == "FAILURE"
    assert o.stages == {"right_touch": False, "right_lift": False, "left_touch": False, "handover": False}
    summary = summarise("transfer_cube", "sim-experts", outcomes)
    assert summary["stages"][0]["successes"] == 0 and summary["success_rate"] == 0.0
    assert "| handover | handover_cube | 0/1 | 0% |" in markdown_table(summary)


def test_a_subtask_is_evaluated_from_the_state_its_demonstrations_start_from() -> None:
    """The expert prefix of ``handover_cube`` ends where the demonstrations' handover segments
    begin: the grasp's predicate holds and its expert has finished the lift (cube well clear, arm
    at rest), the same hand-over point as ``rollout_expert``'s subtask marks."""
    import numpy as np

    from hardware.sim import model as rm
    from hardware.sim.robot import SimRobot
    from hardware.sim.rollout import rollout_expert
    from skills.evaluate import run_expert_prefix

    robot = SimRobot("transfer_cube", seed=4, render=False)
    marks = rollout_expert(robot).subtasks
    robot.reset(4)
    steps: list[int] = []
    obs, ok = run_expert_prefix(robot, robot.observe(), 1, on_step=lambda o, a: steps.append(1))
    assert ok and obs.sim is not None
    assert len(steps) == marks[0].end
    assert obs.sim.object_poses["cube"][2] > rm.TABLE_HEIGHT + 0.05
    assert float(np.max(np.abs(obs.qvel[np.r_[0:6, 7:13]]))) < 0.05


def test_sigterm_stops_a_whole_task_evaluation_not_just_its_current_run() -> None:
    """The executive turns SIGTERM into an INTERRUPTED run (robot held); the evaluation around it
    must then stop with exit status 143 instead of going on to the next seed."""
    import os
    import signal
    import subprocess
    import sys
    import time

    env = {**os.environ, "PYTHONUNBUFFERED": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    cmd = [sys.executable, "-m", "robomatch_bt", "-v", "eval", "--skills", "sim-experts", "--task", "transfer_cube"]
    cmd += ["--seeds", "0-19", "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    assert proc.stdout is not None
    lines: list[str] = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # wait until the first seed has finished and the second runs
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if "seed 0:" in line:
            time.sleep(0.5)
            proc.send_signal(signal.SIGTERM)
            break
    try:
        out, _ = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise AssertionError("the evaluation went on after SIGTERM") from None
    text = "".join(lines) + out
    assert any("seed 0:" in line for line in lines), text[-2000:]
    assert proc.returncode == 143, text[-2000:]
    assert "seed 19:" not in text and "interrupted by SIGTERM" in text
