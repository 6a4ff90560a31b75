"""Collection in simulation through the CLI: expert rollouts recorded, subtask marks, failures discarded."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from hardware.episodes import EpisodeReader, list_episodes
from hardware.teleop.collect import collect
from robomatch_bt.cli import main

os.environ.setdefault("MUJOCO_GL", "egl")


def test_collect_cli_writes_readable_episodes_with_subtask_marks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "eps"
    code = main(
        ["collect", "--task", "transfer_cube", "--episodes", "1", "--out", str(out), "--cameras", "cam_high",
         "--image-size", "48x64", "--compress", "jpeg", "--json"]
    )  # fmt: skip
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["kept"] == 1 and summary["failed"] == 0
    [path] = list_episodes(out)
    with EpisodeReader(path) as r:
        assert [m[0] for m in r.marks] == ["grasp_cube", "handover_cube"]
        assert r.marks[-1][1] == len(r) - 1 and len(r) > 100
        assert r.meta["task"] == "transfer_cube" and r.meta["instruction"]
        assert r.meta["compress"] == "jpeg" and r.images("cam_high").shape == (len(r), 48, 64, 3)
        assert r.meta["sim"] is True


def test_failed_rollouts_are_counted_and_leave_no_file(tmp_path: Path) -> None:
    summary = collect("transfer_cube", 1, tmp_path, seed=3, cameras=(), max_attempts=2, max_steps=20)
    assert summary.kept == [] and summary.failed_seeds == [3, 4]
    assert list(tmp_path.iterdir()) == []


def test_an_interrupted_collection_goes_on_where_it_stopped(tmp_path: Path) -> None:
    """SIGTERM to a real collection after its first episode, then ``--resume``: the episode kept
    is not recorded again, the half-written one is gone, and the folder ends with the seeds a run
    in one go gives (0, 1, 2), each once."""
    import signal
    import subprocess
    import sys
    import time

    import numpy as np

    from hardware.sim.robot import SimRobot
    from hardware.teleop.collect import JOURNAL

    out = tmp_path / "eps"
    argv = ["collect", "--task", "transfer_cube", "--episodes", "3", "--out", str(out), "--cameras", "none"]
    argv += ["--workers", "1"]
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "robomatch_bt", *argv], env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / JOURNAL).exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode != 0, err  # stopped before the third episode
    [first] = list_episodes(out)
    recorded = first.read_bytes()
    assert json.loads((out / JOURNAL).read_text())["attempts"][0]["seed"] == 0
    assert main([*argv, "--resume"]) == 0
    episodes = list_episodes(out)
    assert len(episodes) == 3 and episodes[0] == first and first.read_bytes() == recorded
    assert not (out / JOURNAL).exists() and not list(out.glob(".*.tmp"))
    with SimRobot("transfer_cube", seed=0, cameras=()) as robot:
        cubes = [robot.reset(seed).sim.object_poses["cube"][:3] for seed in range(3)]
    for path, cube in zip(episodes, cubes, strict=True):
        with EpisodeReader(path) as r:
            np.testing.assert_allclose(r.object_poses["cube"][0, :3], cube, atol=1e-3)  # seeds 0, 1, 2 in order


def test_collect_cli_refuses_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["collect", "--task", "no_such_task", "--episodes", "1", "--out", str(tmp_path)]) == 2
    assert "available" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["collect", "--task", "transfer_cube", "--episodes", "1", "--out", str(tmp_path), "--image-size", "900x9"])
    assert "at most 480x640" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["collect", "--task", "transfer_cube", "--episodes", "1", "--out", str(tmp_path), "--cameras", "cam_top"])
    assert "unknown camera" in capsys.readouterr().err


def test_teleop_cli_in_simulation(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["teleop", "--sim", "--task", "transfer_cube", "--out", str(tmp_path), "--cameras", "none", "--json"])
    assert code == 0
    [row] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert row["stopped_by"] == "finished" and [m[0] for m in row["marks"]] == ["grasp_cube", "handover_cube"]
    assert len(list_episodes(tmp_path)) == 1
