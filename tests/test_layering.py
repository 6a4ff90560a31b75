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


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package_dir: Path) -> dict[str, set[str]]:
    """Module -> the modules of the same package it imports, by any import statement: at the top,
    inside a function (a lazy import is still a dependency) or under ``TYPE_CHECKING``."""
    root = package_dir.parent
    files = {module_name(p, root): p for p in package_dir.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in files}
    for mod, path in files.items():
        here = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(here[: len(here) - node.level + 1] + ([node.module] if node.module else []))
                # ``from pkg import sub`` imports the submodule ``pkg.sub`` when there is one
                names = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            else:
                continue
            for name in names:
                while name and name not in files:
                    name = name.rpartition(".")[0]
                if name and name != mod:
                    graph[mod].add(name)
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every set of modules that import each other, directly or round a loop (Tarjan's SCCs)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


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
