"""The examples run as users would run them (examples/test_my_skill.py runs as part of the suite)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


@pytest.mark.parametrize(
    ("script", "args", "expect"),
    [
        ("compose_new_task.py", ["--seed", "2"], "SUCCESS"),
        ("run_command.py", ["please clean up the trash", "--seed", "3"], "SUCCESS"),
        ("visualise.py", ["--out", "{tmp}/run.rrd"], "SUCCESS"),
    ],
)
def test_example_runs(script: str, args: list[str], expect: str, tmp_path: Path) -> None:
    argv = [a.replace("{tmp}", str(tmp_path)) for a in args]
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / script), *argv],
        cwd=tmp_path,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert expect in out.stdout
    if script == "visualise.py":
        assert (tmp_path / "run.rrd").stat().st_size > 10_000
