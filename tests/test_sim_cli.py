"""``robomatch sim``: JSON report, stage table, videos, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from robomatch_bt.cli import main


def test_json_reports_one_object_with_stages_in_order(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sim", "--task", "clean_trash", "--seed", "5", "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1
    report = json.loads(out[0])
    assert code == 0 and report["success"] is True
    assert report["task"] == "clean_trash" and report["seed"] == 5
    assert [s["name"] for s in report["stages"]] == ["Grasp", "Move", "Throw", "Back"]
    steps = [s["step"] for s in report["stages"]]
    assert steps == sorted(steps) and report["steps"] >= steps[-1]


def test_table_and_png_strip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import cv2

    strip = tmp_path / "strip.png"
    code = main(["sim", "--seed", "1", "--max-steps", "40", "--video", str(strip), "--size", "48x64", "--frames", "3"])
    out = capsys.readouterr().out
    assert code == 1  # 40 steps are not enough: reported as a failure
    assert "Grasp" in out and "success: no" in out
    img = cv2.imread(str(strip))
    assert img is not None and img.shape == (48, 3 * 64, 3) and float(np.std(img)) > 1.0


def test_mp4_video(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import cv2

    video = tmp_path / "run.mp4"
    main(["sim", "--seed", "1", "--max-steps", "20", "--video", str(video), "--size", "48x64", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert report["video"] == str(video)
    cap = cv2.VideoCapture(str(video))
    frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert frames == 11  # every second step of 20 at 25 fps, plus the last


def test_unknown_task_lists_valid_names(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sim", "--task", "clean_tarsh"])
    err = capsys.readouterr().err
    assert code != 0 and "clean_tarsh" in err and "clean_trash" in err and "transfer_cube" in err


def test_bad_video_suffix_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--video", "out.gif"]) == 2
    assert ".mp4" in capsys.readouterr().err


def test_help_describes_the_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["sim", "--help"])
    out = capsys.readouterr().out
    for flag in ("--task", "--seed", "--video", "--json", "--max-steps"):
        assert flag in out
