"""`robomatch train` and `robomatch eval` end to end on small inputs (tiny preset, a few steps)."""

from __future__ import annotations

import json
import logging
import os
import re
from pathlib import Path

import pytest
import torch
from pvedp_support import write_demo

from robomatch_bt.cli import main
from skills.learned_checker import LearnedChecker
from skills.library import SkillLibrary
from skills.pvedp.policy import PVEDPPolicy

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering for the evaluation's cameras
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("cli")
    for seed in range(3):
        write_demo(d / "eps", steps=40, seed=seed)
    out = d / "skills" / "reach"
    rc = main(
        [
            "train",
            "--data",
            str(d / "eps"),
            "--subtask",
            "reach",
            "--config",
            "tiny",
            "--out",
            str(out),
            "--steps",
            "4",
            "--checker",
            "--checker-steps",
            "5",
            "--no-progress",
        ]
    )
    assert rc == 0
    return out


def test_train_writes_a_loadable_skill_with_a_learned_checker(
    trained: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    meta = json.loads((trained / "skill.json").read_text())
    assert meta["kind"] == "pvedp" and meta["subtask"] == "reach" and meta["checker"] == "learned"
    skill = SkillLibrary.from_directory(trained.parent).get("reach")
    assert isinstance(skill.policy, PVEDPPolicy) and isinstance(skill.checker, LearnedChecker)
    assert json.loads((trained / "checkpoint.json").read_text())["extra"]["step"] == 4
    rc = main(
        [
            "train",
            "--data",
            str(trained.parent.parent / "eps"),
            "--subtask",
            "grasp",
            "--config",
            "tiny",
            "--out",
            str(trained.parent / "x"),
        ]
    )
    assert rc == 2
    assert "marked subtasks: ['reach', 'lift']" in capsys.readouterr().err


def test_eval_runs_the_expert_prefix_then_the_policy(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    skill = tmp_path / "handover"
    shutil.copytree(trained, skill)
    meta = json.loads((skill / "skill.json").read_text())
    meta.update({"name": "handover_cube", "subtask": "handover_cube", "task": "transfer_cube"})
    (skill / "skill.json").write_text(json.dumps(meta))
    rc = main(
        ["eval", "--skill", str(skill), "--task", "transfer_cube", "--seeds", "3", "--timeout", "0.2", "--json"]
        + ["--stop-on", "truth"]
    )
    assert rc == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["seeds"] == [3] and result["prefix_failures"] == []  # the expert grasped the cube first
    assert result["evaluated"] == 1 and result["successes"] == 0  # 10 steps of an untrained policy do not hand over
    assert result["outcomes"][0]["steps"] == 10
    assert result["chunk_ms_median"] > 0
    rc = main(["eval", "--skill", str(skill), "--task", "transfer_cube", "--seeds", "9-3"])
    assert rc == 2


def test_eval_of_one_skill_on_two_workers_repeats_the_serial_attempts(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    skill = tmp_path / "handover"
    shutil.copytree(trained, skill)
    meta = json.loads((skill / "skill.json").read_text())
    meta.update({"name": "handover_cube", "subtask": "handover_cube", "task": "transfer_cube"})
    (skill / "skill.json").write_text(json.dumps(meta))
    runs = []
    for workers in ("1", "2"):
        rc = main(
            ["eval", "--skill", str(skill), "--task", "transfer_cube", "--seeds", "3-4", "--timeout", "0.3"]
            + ["--stop-on", "truth", "--json", "--workers", workers, "--report", str(tmp_path / f"r{workers}.json")]
        )
        assert rc == 0
        runs.append(json.loads(capsys.readouterr().out.strip().splitlines()[-1]))
    keys = ("seed", "success", "steps", "prefix_ok", "checker_step", "truth_step", "error")
    serial, parallel = ([{k: o[k] for k in keys} for o in r["outcomes"]] for r in runs)
    assert serial == parallel and [o["seed"] for o in parallel] == [3, 4]
    assert runs[1]["chunk_ms_median"] > 0  # latencies come back from the workers
    assert json.loads((tmp_path / "r2.json").read_text())["evaluated"] == 2


def test_train_writes_the_noise_scale_the_skill_is_run_with(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--noise-scale 0`` (deterministic DDIM) lands in skill.json and in the loaded policy; an
    out-of-range value is refused before any training."""
    data = str(trained.parent.parent / "eps")
    base = ["train", "--data", data, "--subtask", "reach", "--config", "tiny", "--steps", "2", "--no-progress"]
    out = tmp_path / "reach0"
    assert main([*base, "--out", str(out), "--noise-scale", "0"]) == 0
    assert json.loads((out / "skill.json").read_text())["noise_scale"] == 0.0
    skill = SkillLibrary.from_directory(out).get("reach")
    assert isinstance(skill.policy, PVEDPPolicy) and skill.policy.noise_scale == 0.0
    assert main([*base, "--out", str(tmp_path / "bad"), "--noise-scale", "2"]) == 2
    assert "--noise-scale must be in [0, 1]" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_bf16_training_on_a_cpu_without_bf16_units_is_refused_before_any_work(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without AMX-BF16 / AVX512-BF16 every bf16 convolution falls back to a slow loop (12x slower
    than fp32 measured on an AVX2 CPU): ``--precision bf16`` says so and what to do, and writes
    nothing; where the units exist it trains."""
    from skills.pvedp import engine

    data = str(trained.parent.parent / "eps")
    base = ["train", "--data", data, "--subtask", "reach", "--config", "tiny", "--steps", "1", "--no-progress"]
    base += ["--device", "cpu", "--precision", "bf16"]
    monkeypatch.setattr(engine, "cpu_has_bf16", lambda: False)
    assert main([*base, "--out", str(tmp_path / "refused")]) == 2
    err = capsys.readouterr().err
    assert "bf16 matrix units" in err and "leave --precision out" in err
    assert not (tmp_path / "refused").exists()
    monkeypatch.setattr(engine, "cpu_has_bf16", lambda: True)
    assert main([*base, "--out", str(tmp_path / "bf16")]) == 0
    assert (tmp_path / "bf16" / "skill.json").is_file()


@pytest.mark.parametrize("policy", ["pvedp", "act"])
def test_a_training_without_a_progress_bar_logs_its_checkpoints(
    policy: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """--no-progress (a log file, an experiment): each checkpoint says its step, loss and pace."""
    write_demo(tmp_path / "eps", steps=20, seed=0)
    base = ["train", "--policy", policy, "--data", str(tmp_path / "eps"), "--subtask", "reach", "--config", "tiny"]
    base += ["--steps", "3", "--out", str(tmp_path / "reach")]
    with caplog.at_level(logging.DEBUG):
        assert main([*base, "--no-progress"]) == 0
    lines = [r.getMessage() for r in caplog.records if r.name == "skills.progress"]
    assert len(lines) == 1 and re.fullmatch(r"[^ ]*/reach: step 3 of 3, loss \d+\.\d{4}, \d+\.\d\d s a step", lines[0])
    caplog.clear()
    logging.getLogger().setLevel(logging.WARNING)  # as the CLI leaves it without -v
    assert main([*base, "--steps", "4", "--resume"]) == 0  # with the bar: no lines
    assert not [r for r in caplog.records if r.name == "skills.progress"]
