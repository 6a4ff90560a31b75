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
