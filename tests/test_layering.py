"""The one-way layering of DESIGN.md: hardware <- skills <- planners <- robomatch_bt."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from import_graph import import_cycles, import_graph, repo_graph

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


@pytest.mark.parametrize("package", ["hardware", "skills", "planners", "robomatch_bt"])
def test_no_import_cycle_among_the_modules_of_a_package(package: str) -> None:
    """A module never (even lazily) imports its own client: ``SimRobot`` does not know the expert
    rollout that drives it, ``SkillLibrary`` does not know the experts that are one of its sources."""
    graph = import_graph(ROOT / package)
    assert len(graph) > 3
    cycles = import_cycles(graph)
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_the_cycle_finder_sees_lazy_and_type_checking_imports(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "robot.py").write_text("def rollout():\n    from pkg.rollout import run\n    return run\n")
    (pkg / "rollout.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import robot\n")
    (pkg / "sub" / "a.py").write_text("from . import b\n")
    (pkg / "sub" / "b.py").write_text("from ..sub.a import x\n")
    (pkg / "free.py").write_text("import pkg.sub.a\nimport numpy\n")
    graph = import_graph(pkg)
    assert graph["pkg.free"] == {"pkg.sub.a"}
    assert sorted(import_cycles(graph)) == [["pkg.robot", "pkg.rollout"], ["pkg.sub.a", "pkg.sub.b"]]


def test_the_whole_repository_has_no_import_cycle_and_its_drawing_says_so(tmp_path: Path) -> None:
    """Across packages too (``scripts/import_graph.py`` draws docs/imports.png from this graph)."""
    from import_graph import main

    graph = repo_graph()
    assert graph["robomatch_bt.executive"] >= {"robomatch_bt.ticker", "robomatch_bt.supervisor"}
    assert not import_cycles(graph)
    out = tmp_path / "imports.png"
    assert main(["--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
