"""The one-way layering of DESIGN.md: hardware <- skills <- planners <- robomatch_bt."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "hardware": {"skills", "planners", "robomatch_bt"},
    "skills": {"planners", "robomatch_bt"},
    "planners": {"robomatch_bt"},
}


def imported_top_levels(path: Path) -> set[tuple[str, int]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[tuple[str, int]] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                found.add((alias.name.split(".")[0], node.lineno))
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add((node.module.split(".")[0], node.lineno))
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_point_down_only(package: str) -> None:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for top, line in imported_top_levels(path):
            if top in FORBIDDEN[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {top}")
    assert not bad, "layering violated:\n" + "\n".join(bad)


@pytest.mark.parametrize("module", ["planners", "robomatch_bt", "skills.library", "planners.spec"])
def test_light_imports_do_not_pull_torch_or_mujoco(module: str) -> None:
    code = (
        f"import sys, importlib; importlib.import_module({module!r}); "
        "heavy = [m for m in ('torch', 'mujoco', 'torchvision') if m in sys.modules]; "
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "", f"importing {module} imported {out.stdout.strip()}"


def test_the_checker_itself_catches_a_violation(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("from robomatch_bt import compose\nimport skills.base\n")
    tops = {t for t, _ in imported_top_levels(bad)}
    assert tops == {"robomatch_bt", "skills"}


def test_a_skill_author_needs_one_light_import() -> None:
    code = (
        "import sys; from robomatch_bt import Skill, SkillSpec, Policy, SuccessChecker, Check, SkillLibrary, "
        "Observation, Action, run_tree_in_sim; "
        "import skills.base as b, hardware.interface as h; "
        "assert Skill is b.Skill and Action is h.Action; "
        "print(','.join(m for m in ('torch', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == ""
