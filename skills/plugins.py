"""Skills from outside the repository: ``--plugin MODULE:CALLABLE`` and installed entry points.

A plugin is a callable that takes no arguments and returns a ``Skill``, an iterable of skills or
a ``SkillLibrary``. It is named either by ``MODULE:CALLABLE`` (an importable module; the current
directory is searched too, as ``python -m`` would) or by ``path/to/file.py:CALLABLE``. Installed
distributions offer theirs through the entry-point group ``robomatch.skills``:

    [project.entry-points."robomatch.skills"]
    my_skills = "my_package.skills:skills"

Two sources that define the same skill name are an error naming both: a plugin never silently
replaces a skill the robot already has.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import os
import sys
from collections.abc import Iterable, Sequence
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

from skills.base import Skill
from skills.library import SkillLibrary

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "robomatch.skills"


class PluginError(ValueError):
    """A plugin that cannot be loaded, returns no skills, or clashes with another source."""


def _import(module: str) -> Any:
    if module.endswith(".py") or os.sep in module:
        path = Path(module)
        if not path.is_file():
            raise PluginError(f"plugin file {path} does not exist")
        spec = importlib.util.spec_from_file_location(f"robomatch_plugin_{path.stem}", path)
        if spec is None or spec.loader is None:
            raise PluginError(f"cannot import plugin file {path}")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod  # pickling and dataclasses need the module registered
        spec.loader.exec_module(mod)
        return mod
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module.split(".")[0] or os.getcwd() in sys.path:
            raise
        sys.path.insert(0, os.getcwd())  # `robomatch ... --plugin mymod:skills` run next to mymod.py
        return importlib.import_module(module)


def _skills_of(result: Any, source: str) -> list[Skill]:
    if isinstance(result, Skill):
        return [result]
    if isinstance(result, SkillLibrary):
        return list(result)
    if isinstance(result, Iterable) and not isinstance(result, str | bytes | dict):
        items = list(result)
        bad = [type(x).__name__ for x in items if not isinstance(x, Skill)]
        if not bad:
            return items
        raise PluginError(
            f"plugin {source} returned {', '.join(sorted(set(bad)))} among its skills; return Skill objects"
        )
    raise PluginError(
        f"plugin {source} returned {type(result).__name__}; return a Skill, a list of skills or a SkillLibrary"
    )


def load_plugin(spec: str) -> list[Skill]:
    """The skills of one ``MODULE:CALLABLE`` (or ``file.py:CALLABLE``) plugin."""
    module, sep, name = spec.rpartition(":")
    if not sep or not module or not name:
        raise PluginError(f"--plugin must look like MODULE:CALLABLE (e.g. mymod:skills), got {spec!r}")
    try:
        mod = _import(module)
    except PluginError:
        raise
    except Exception as exc:
        raise PluginError(f"cannot import plugin module {module!r}: {type(exc).__name__}: {exc}") from exc
    factory = getattr(mod, name, None)
    if factory is None:
        raise PluginError(f"plugin module {module!r} has no {name!r}")
    try:
        result = factory() if callable(factory) else factory
    except Exception as exc:
        raise PluginError(f"plugin {spec} raised {type(exc).__name__}: {exc}") from exc
    skills = _skills_of(result, spec)
    if not skills:
        raise PluginError(f"plugin {spec} returned no skills")
    return skills


def installed_plugins() -> list[tuple[str, list[Skill]]]:
    """(source, skills) of every installed ``robomatch.skills`` entry point."""
    found = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        source = f"entry point {ep.name} ({ep.value})"
        try:
            result = ep.load()
            skills = _skills_of(result() if callable(result) else result, source)
        except PluginError:
            raise
        except Exception as exc:
            raise PluginError(f"{source} failed to load: {type(exc).__name__}: {exc}") from exc
        found.append((source, skills))
    return found


def add_plugins(
    library: SkillLibrary, plugins: Sequence[str] = (), *, entry_point_plugins: bool = True, base: str = "the library"
) -> SkillLibrary:
    """Add every installed plugin's skills and those of ``plugins`` to ``library`` (in place).

    A name defined twice raises ``PluginError`` naming both sources (``base`` names the
    library's own skills)."""
    sources = {s.name: base for s in library}
    groups = installed_plugins() if entry_point_plugins else []
    groups += [(f"plugin {spec}", load_plugin(spec)) for spec in plugins]
    for source, skills in groups:
        for skill in skills:
            if skill.name in sources:
                raise PluginError(
                    f"skill {skill.name!r} from {source} clashes with {skill.name!r} from {sources[skill.name]}; "
                    "rename one of them"
                )
            sources[skill.name] = source
            library.add(skill)
            log.info("skill %s from %s", skill.name, source)
    return library
