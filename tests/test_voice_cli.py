"""``robomatch run --voice`` and ``robomatch plan --voice``: spoken instructions through the real CLI.

The run test is the issue's "done when": a committed clean_trash recording, heard by pocketsphinx,
planned offline and run on the simulated robot with the scripted experts to SUCCESS, with the
transcript in the run's record beside the transition log.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from robomatch_bt.cli import main

ROOT = Path(__file__).resolve().parents[1]
VOICE = ROOT / "tests" / "data" / "voice"
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}

pytest.importorskip("pocketsphinx")


def test_run_voice_clean_trash_ends_success_and_logs_the_transcript(tmp_path: Path) -> None:
    wav = VOICE / "clean_trash_please_us.wav"
    cmd = [sys.executable, "-m", "robomatch_bt", "run", "--voice", str(wav), "--task", "clean_trash"]
    cmd += ["--seed", "3", "--log-dir", str(tmp_path / "runs"), "--json"]
    proc = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["status"] == "SUCCESS"
    assert summary["instruction"] == "please clean up the trash"
    speech = summary["speech"]
    assert speech["text"] == "please clean up the trash" and speech["backend"] == "pocketsphinx"
    assert 0.2 <= speech["confidence"] <= 1.0 and speech["duration_s"] == pytest.approx(1.556, abs=0.01)
    assert speech["source"] == str(wav)
    record = json.loads(Path(speech["file"]).read_text())
    assert record["run_id"] == Path(summary["transitions_file"]).name.split(".")[0]
    assert record["text"] == "please clean up the trash" and record["confidence"] == speech["confidence"]
    assert Path(summary["transitions_file"]).parent == Path(speech["file"]).parent
    assert "heard: 'please clean up the trash'" in proc.stderr


def test_plan_voice_prints_the_transcript_and_the_tree(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["plan", "--voice", str(VOICE / "step_home_arms_usm.wav"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert out["speech"]["text"] == "home the arms"
    assert out["tree"]["children"][0]["name"] == "home_arms"


def test_plan_voice_refuses_what_it_cannot_map_before_anything_moves(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["plan", "--voice", str(VOICE / "refuse_coffee_us.wav")])
    err = capsys.readouterr().err
    assert code == 1
    assert "not understood: I heard nothing I could make out as a command" in err
    assert "What I can do:" in err and "clean up the trash" in err


def test_voice_argument_errors(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("ROBOMATCH_WHISPER_DIR", raising=False)
    assert main(["plan", "--voice", str(tmp_path / "missing.wav")]) == 2
    assert "no audio file" in capsys.readouterr().err
    assert main(["plan", "wipe the table", "--voice", str(VOICE / "wipe_table_wipe_usm.wav")]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["plan"]) == 2
    assert "--voice FILE.wav or --listen" in capsys.readouterr().err
    assert main(["plan", "--voice", str(VOICE / "wipe_table_wipe_usm.wav"), "--speech-backend", "whisper"]) == 2
    assert "no whisper weights given" in capsys.readouterr().err


def test_listen_without_sounddevice_says_how_to_install_it(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "sounddevice", None)
    assert main(["plan", "--listen", "--speech-backend", "server", "--stt-url", "http://127.0.0.1:9/v1"]) == 2
    assert "pip install 'robomatch-bt[voice]'" in capsys.readouterr().err
