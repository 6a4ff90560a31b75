"""The task registry: lazy, tolerant of tasks not yet written, clear about unknown names."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hardware.sim import tasks

ROOT = Path(__file__).resolve().parents[1]


def test_all_planned_tasks_are_registered() -> None:
    names = tasks.task_names()
    for name in ("clean_trash", "transfer_cube", "insertion", "wipe_table", "sort_workpiece", "deliver_tool"):
        assert name in names
    assert "clean_trash" in tasks.available_task_names()


def test_unknown_name_lists_valid_names() -> None:
    with pytest.raises(tasks.UnknownTaskError) as info:
        tasks.get_task("clean_tarsh")
    msg = str(info.value)
    assert "clean_tarsh" in msg and "clean_trash" in msg and "transfer_cube" in msg


def test_registered_but_missing_module_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(tasks.TASKS, "ghost", "hardware.sim.tasks.ghost_task:Ghost")
    assert "ghost" in tasks.task_names() and "ghost" not in tasks.available_task_names()
    with pytest.raises(tasks.TaskUnavailableError, match="does not exist yet"):
        tasks.get_task("ghost")


def test_register_task_validates_target(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tasks, "TASKS", dict(tasks.TASKS))
    with pytest.raises(ValueError, match="module:ClassName"):
        tasks.register_task("x", "no_colon_here")
    tasks.register_task("trash_again", "hardware.sim.tasks.clean_trash:CleanTrash")
    assert tasks.get_task("trash_again").name == "clean_trash"


def test_listing_names_does_not_import_mujoco() -> None:
    code = "import sys; from hardware.sim import tasks; tasks.task_names(); print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "False"


def test_package_exports_load_on_first_use() -> None:
    code = (
        "import sys, hardware.sim as s; light = 'mujoco' not in sys.modules; "
        "from hardware.sim import SimRobot, rollout_expert, ArmKinematics, Scene; "
        "print(light, SimRobot.__name__, callable(rollout_expert), Scene.__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.split() == ["True", "SimRobot", "True", "Scene"]
    import hardware.sim

    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        hardware.sim.Nope  # noqa: B018


def test_select_tasks_takes_all_or_one_registered_name_and_names_the_valid_ones() -> None:
    from hardware.sim.tasks import UnknownTaskError, available_task_names, select_tasks

    assert select_tasks("all") == available_task_names() and "transfer_cube" in select_tasks("all")
    assert select_tasks("insertion") == ["insertion"]
    with pytest.raises(UnknownTaskError, match="valid: .*transfer_cube.* or 'all'"):
        select_tasks("transfer_cubes")
