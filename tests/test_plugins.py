"""Skills from outside the repository: --plugin MODULE:CALLABLE, file plugins, entry points, clashes."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from robomatch_bt.cli import main
from skills.plugins import PluginError, add_plugins, load_plugin
from skills.sim_experts import sim_expert_library

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "my_skills.py"
ENV = {**os.environ, "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}


def _robomatch(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "robomatch_bt", *args], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=300
    )


def test_a_plugin_next_to_the_user_is_listed_and_runs_in_a_tree(tmp_path: Path) -> None:
    shutil.copy(EXAMPLE, tmp_path / "my_skills.py")  # outside the repository, as a user's file
    listed = _robomatch(
        ["skills", "list", "--plugin", "my_skills:skills", "--task", "transfer_cube", "--json"], tmp_path
    )
    assert listed.returncode == 0, listed.stderr
    names = [e["name"] for e in json.loads(listed.stdout)]
    assert "wave_right_wrist" in names and "grasp_cube" in names
    tree = {
        "type": "sequence",
        "children": [
            {"type": "skill", "name": "grasp_cube"},
            {"type": "skill", "name": "handover_cube"},
            {"type": "skill", "name": "wave_right_wrist", "args": {"angle": 0.3}},
        ],
    }
    (tmp_path / "tree.json").write_text(json.dumps(tree))
    ran = _robomatch(
        ["run-tree", "tree.json", "--plugin", "my_skills:skills", "--task", "transfer_cube", "--json"], tmp_path
    )
    assert ran.returncode == 0, ran.stderr[-2000:]
    summary = json.loads(ran.stdout.strip().splitlines()[-1])
    assert summary["status"] == "SUCCESS"
    assert [s["skill"] for s in summary["subtasks"]] == ["grasp_cube", "handover_cube", "wave_right_wrist"]
    assert summary["subtasks"][-1]["policy"] == "TurnWrist"


def test_a_plugin_file_path_works_and_bad_plugins_say_what_is_wrong(tmp_path: Path) -> None:
    [wave] = load_plugin(f"{EXAMPLE}:skills")
    assert wave.name == "wave_right_wrist" and wave.spec.arms == "right"
    (tmp_path / "broken.py").write_text("def skills():\n    return 42\n\ndef nothing():\n    return []\n")
    cases = {
        "no-colon": "must look like MODULE:CALLABLE",
        f"{tmp_path / 'broken.py'}:skills": "returned int",
        f"{tmp_path / 'broken.py'}:nothing": "returned no skills",
        f"{tmp_path / 'broken.py'}:missing": "has no 'missing'",
        "no_such_module_xyz:skills": "cannot import plugin module",
        f"{tmp_path / 'absent.py'}:skills": "does not exist",
    }
    for spec, words in cases.items():
        with pytest.raises(PluginError, match=words):
            load_plugin(spec)


def test_a_name_clash_is_an_error_naming_both_sources(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "clash.py").write_text(
        "from skills.sim_experts import sim_expert_library\n"
        "def skills():\n    return [sim_expert_library(['transfer_cube']).get('grasp_cube')]\n"
    )
    with pytest.raises(
        PluginError, match=r"'grasp_cube' from plugin .*clash.py:skills clashes with 'grasp_cube' from the experts"
    ):
        add_plugins(sim_expert_library(["transfer_cube"]), [f"{tmp_path / 'clash.py'}:skills"], base="the experts")
    rc = main(["skills", "list", "--task", "transfer_cube", "--plugin", f"{tmp_path / 'clash.py'}:skills"])
    assert rc == 1 and "clashes with 'grasp_cube'" in capsys.readouterr().err


def test_an_installed_entry_point_adds_its_skills(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # a real installed distribution, as pip would leave it: a package and its dist-info
    pkg = tmp_path / "site" / "wave_pkg"
    pkg.mkdir(parents=True)
    shutil.copy(EXAMPLE, pkg / "my_skills.py")
    (pkg / "__init__.py").write_text("")
    info = tmp_path / "site" / "wave_pkg-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: wave-pkg\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[robomatch.skills]\nwave = wave_pkg.my_skills:skills\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    library = add_plugins(sim_expert_library(["transfer_cube"]))
    assert "wave_right_wrist" in library
