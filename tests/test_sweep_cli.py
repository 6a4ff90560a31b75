"""``--workers`` and ``--ray`` on ``robomatch eval`` and ``robomatch collect``: the same per-seed
outcomes as a serial run, a resumable report, episodes from every worker in one directory."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from hardware.episodes import EpisodeReader, list_episodes
from robomatch_bt.cli import main


def _eval(capsys: pytest.CaptureFixture[str], *extra: str) -> dict:
    capsys.readouterr()
    rc = main(["eval", "--skills", "sim-experts", "--task", "clean_trash", "--json", *extra])
    assert rc == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _per_seed(summary: dict) -> list[tuple]:
    return [(o["seed"], o["success"], o["ticks"], o["stages"], o["tree_status"]) for o in summary["outcomes"]]


def test_two_workers_give_the_serial_per_seed_outcomes_and_a_per_stage_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    serial = _eval(capsys, "--seeds", "0-3", "--workers", "1")
    parallel = _eval(capsys, "--seeds", "0-3", "--workers", "2")
    # without --report the table and the plot land in runs/eval/
    assert (tmp_path / "runs/eval/clean_trash-sim-experts.png").stat().st_size > 0
    assert "| Back | return_to_start | 4/4 | 100% |" in (tmp_path / "runs/eval/clean_trash-sim-experts.md").read_text()
    assert _per_seed(parallel) == _per_seed(serial)
    assert [o["seed"] for o in parallel["outcomes"]] == [0, 1, 2, 3]
    assert [(s["stage"], s["subtask"]) for s in parallel["stages"]] == [
        ("Grasp", "grasp_trash"),
        ("Move", "move_to_bin"),
        ("Throw", "throw_trash"),
        ("Back", "return_to_start"),
    ]
    assert parallel["successes"] == 4 and all(len(s["ci95"]) == 2 for s in parallel["stages"])


def test_resume_skips_the_seeds_already_in_the_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = tmp_path / "ct.json"
    first = _eval(capsys, "--seeds", "0-1", "--workers", "1", "--report", str(report))
    assert [o["seed"] for o in first["outcomes"]] == [0, 1]
    # mark the saved outcomes: a resumed sweep must keep them, not run those seeds again
    saved = json.loads(report.read_text())
    for o in saved["outcomes"]:
        o["seconds"] = -1.0
    report.write_text(json.dumps(saved))
    resumed = _eval(capsys, "--seeds", "0-3", "--workers", "2", "--report", str(report), "--resume")
    assert [o["seed"] for o in resumed["outcomes"]] == [0, 1, 2, 3]
    assert [o["seconds"] for o in resumed["outcomes"][:2]] == [-1.0, -1.0]
    assert all(o["seconds"] > 0 for o in resumed["outcomes"][2:])
    assert json.loads(report.read_text())["n"] == 4
    assert report.with_suffix(".png").stat().st_size > 0 and "return_to_start" in report.with_suffix(".md").read_text()


def test_bad_sweep_flags_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "--skills", "sim-experts", "--task", "clean_trash", "--workers", "0"]) == 2
    assert "--workers must be a positive integer" in capsys.readouterr().err
    assert main(["eval", "--skills", "sim-experts", "--task", "clean_trash", "--resume"]) == 2
    assert "--resume needs --report" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["eval", "--skills", "sim-experts", "--task", "clean_trash", "--report", str(bad), "--resume"]) == 2
    assert "not a readable report" in capsys.readouterr().err


def test_collect_with_two_workers_writes_distinct_readable_episodes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cube"
    rc = main(
        ["collect", "--task", "transfer_cube", "--episodes", "3", "--out", str(out), "--cameras", "none"]
        + ["--workers", "2", "--json"]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["kept"] == 3
    paths = list_episodes(out)
    assert len(paths) == 3 and len({p.name for p in paths}) == 3
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary file left
    for p in paths:
        with EpisodeReader(p) as r:
            assert [m[0] for m in r.marks] == ["grasp_cube", "handover_cube"] and len(r) > 100


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (pip install ray)")
def test_a_local_ray_cluster_gives_the_same_outcomes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    serial = _eval(capsys, "--seeds", "0-1", "--workers", "1")
    on_ray = _eval(capsys, "--seeds", "0-1", "--workers", "2", "--ray", "local")
    assert _per_seed(on_ray) == _per_seed(serial)
