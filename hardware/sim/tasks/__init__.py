"""The task registry: task name -> ``"module:Class"``, imported only when the task is asked for.

Adding a task is one line in ``TASKS`` (or one ``register_task`` call). Listing names imports
nothing heavy, and an entry whose module is not written yet stays listed but unavailable:
``available_task_names()`` leaves it out and ``get_task`` says why it cannot load it.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hardware.sim.tasks.base import Task

log = logging.getLogger(__name__)

TASKS: dict[str, str] = {
    "clean_trash": "hardware.sim.tasks.clean_trash:CleanTrash",
    "transfer_cube": "hardware.sim.tasks.transfer_cube:TransferCube",
    "insertion": "hardware.sim.tasks.insertion:Insertion",
    "wipe_table": "hardware.sim.tasks.wipe_table:WipeTable",
    "sort_workpiece": "hardware.sim.tasks.sort_workpiece:SortWorkpiece",
    "deliver_tool": "hardware.sim.tasks.deliver_tool:DeliverTool",
}
"""Registered tasks. Add yours here: ``"name": "package.module:ClassName"``."""


class UnknownTaskError(KeyError):
    """A task name that is not registered (the message lists the valid names)."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0]) if self.args else ""


class TaskUnavailableError(ImportError):
    """A registered task whose module or class cannot be loaded."""


def register_task(name: str, target: str) -> None:
    """Register ``name`` -> ``"module:Class"`` (replacing an earlier entry of that name)."""
    if ":" not in target:
        raise ValueError(f"task target must look like 'package.module:ClassName', got {target!r}")
    TASKS[name] = target


def task_names() -> list[str]:
    """All registered task names (cheap: imports no task module)."""
    return sorted(TASKS)


def _load(name: str) -> type[Task]:
    module_name, _, class_name = TASKS[name].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name is not None and module_name.startswith(exc.name):
            raise TaskUnavailableError(
                f"task {name!r} is registered as {TASKS[name]!r} but module {module_name!r} does not exist yet; "
                f"available tasks: {', '.join(available_task_names()) or 'none'}"
            ) from exc
        raise
    cls = getattr(module, class_name, None)
    if cls is None:
        raise TaskUnavailableError(f"task {name!r}: module {module_name!r} has no class {class_name!r}")
    return cls  # type: ignore[no-any-return]


def available_task_names() -> list[str]:
    """Registered names whose module exists (finds modules without importing them)."""
    out = []
    for name in task_names():
        module_name = TASKS[name].partition(":")[0]
        if importlib.util.find_spec(module_name) is not None:
            out.append(name)
    return out


def select_tasks(name: str) -> list[str]:
    """``"all"`` -> every available task, a registered name -> just it; anything else is an
    ``UnknownTaskError`` listing the valid names (what the benchmarks' ``--task`` accepts)."""
    if name == "all":
        return available_task_names()
    if name in TASKS:
        return [name]
    raise UnknownTaskError(f"unknown task {name!r}; valid: {', '.join(task_names())} or 'all'")


def get_task(name: str) -> Task:
    """A fresh instance of the task registered as ``name``."""
    if name not in TASKS:
        raise UnknownTaskError(f"unknown task {name!r}; valid task names: {', '.join(task_names())}")
    return _load(name)()


__all__ = [
    "TASKS",
    "TaskUnavailableError",
    "UnknownTaskError",
    "available_task_names",
    "get_task",
    "register_task",
    "task_names",
]
