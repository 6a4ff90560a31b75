"""The command line's front door: every subcommand is listed and has help; bench lists benchmarks."""

from __future__ import annotations

import subprocess
import sys

import pytest

from robomatch_bt.cli import build_parser, main

SUBCOMMANDS = [
    "bench",
    "collect",
    "demo",
    "eval",
    "plan",
    "run",
    "run-tree",
    "sim",
    "skills",
    "teleop",
    "train",
    "tree",
]


def test_every_subcommand_is_registered() -> None:
    text = build_parser().format_help()
    for name in SUBCOMMANDS:
        assert name in text


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_each_subcommand_has_help(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    assert "usage: robomatch" in capsys.readouterr().out


def test_cli_imports_stay_light() -> None:
    code = "import sys; from robomatch_bt.cli import build_parser; build_parser(); print('torch' in sys.modules, 'mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False False"


def test_bench_lists_and_refuses_unknown_names(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench"]) == 0
    listing = capsys.readouterr().out
    for name in ("sim_throughput", "tick_overhead", "policy_latency"):
        assert name in listing
    assert main(["bench", "no_such_bench"]) == 2
    assert "valid:" in capsys.readouterr().err
