"""SkillLibrary: name -> Skill, the catalogue planners ground in.

Importing this module pulls in neither a simulator nor torch: planners import it. The
constructor that needs them (``from_directory``) imports lazily. The library knows none of its
sources: the scripted experts are ``skills.sim_experts.sim_expert_library()``, plugins are
``skills.plugins.add_plugins``.
"""

from __future__ import annotations

import difflib
import json
import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hardware.atomic_file import write_json_atomic
from skills.base import ARMS_VALUES, Policy, Skill, SkillSpec, SuccessChecker

log = logging.getLogger(__name__)

SKILL_FILE = "skill.json"
"""Every trained skill directory holds this file; its ``kind`` picks the loader."""

SKILL_FORMAT_VERSION = 1
CHECKER_DIR = "checker"
"""A trained skill's learned success checker lives in this sub-folder (``skills.learned_checker``)."""


def skill_files(root: str | Path) -> list[Path]:
    """Every ``skill.json`` below ``root``, sorted, following symlinked folders: a library is often
    assembled from links to training runs (``ln -s runs/ho_v3 lib/handover_cube``), and a link
    skipped silently would leave that subtask to a fallback. Each real folder is visited once, so
    a link cycle ends."""
    found: list[Path] = []
    visited: set[str] = set()
    for dirpath, dirnames, filenames in os.walk(root, followlinks=True):
        real = os.path.realpath(dirpath)
        if real in visited:
            dirnames[:] = []
            continue
        visited.add(real)
        if SKILL_FILE in filenames:
            found.append(Path(dirpath) / SKILL_FILE)
    return sorted(found)


TRAIN_STATE_FILE = "train_state.json"
"""What every policy family's trainer keeps beside a skill for an exact resume (its ``step`` reached)."""


def trained_steps(directory: str | Path) -> int:
    """The step a training in ``directory`` reached (its ``train_state.json``; 0: none began)."""
    try:
        return int(json.loads((Path(directory) / TRAIN_STATE_FILE).read_text()).get("step", 0))
    except (OSError, ValueError):
        return 0


def write_skill_json(
    directory: str | Path,
    name: str,
    *,
    kind: str = "pvedp",
    description: str = "",
    subtask: str | None = None,
    task: str | None = None,
    arms: str = "both",
    timeout_s: float = 30.0,
    checker: str = "sim",
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write the ``skill.json`` that makes ``directory`` a loadable skill of family ``kind``.

    ``arms`` is what the skill moves (``skills.base.Arms``): a whole-task skill on a mobile task,
    trained on every joint and the base, is ``"all"``."""
    if checker not in ("learned", "sim"):
        raise ValueError(f"checker must be 'learned' or 'sim', got {checker!r}")
    if arms not in ARMS_VALUES:
        raise ValueError(f"arms must be one of {', '.join(ARMS_VALUES)}, got {arms!r}")
    path = Path(directory) / SKILL_FILE
    meta = {
        "kind": kind,
        "format_version": SKILL_FORMAT_VERSION,
        "name": name,
        "description": description or f"{kind} policy for {subtask or name}",
        "subtask": subtask,
        "task": task,
        "arms": arms,
        "timeout_s": timeout_s,
        "checker": checker,
        **(extra or {}),
    }
    return write_json_atomic(path, meta)


def read_skill_json(directory: str | Path, kind: str | None = None) -> dict[str, Any]:
    """``directory``'s ``skill.json``; ``ValueError`` naming the file when it is unreadable, or
    (given ``kind``, as a family's loader does) when it is another family's or another format's."""
    meta_path = Path(directory) / SKILL_FILE
    try:
        meta: dict[str, Any] = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{meta_path}: not a readable skill file ({exc})") from exc
    if not isinstance(meta, dict):
        raise ValueError(f"{meta_path}: not a readable skill file (a JSON object is expected)")
    if kind is not None:
        if meta.get("kind") != kind:
            raise ValueError(f"{meta_path}: kind {meta.get('kind')!r} is not {kind!r}")
        if meta.get("format_version") != SKILL_FORMAT_VERSION:
            raise ValueError(
                f"{meta_path}: format_version {meta.get('format_version')!r}, expected {SKILL_FORMAT_VERSION}"
            )
    return meta


def skill_from_json(directory: Path, meta: dict[str, Any], policy: Policy, extra: dict[str, Any]) -> Skill:
    """The ``Skill`` a family's loader returns: ``policy`` with the spec ``skill.json`` (``meta``)
    gives and its checker (the learned one in ``checker/`` where ``"checker": "learned"``, else the
    simulator's stage predicate). ``extra`` (the checkpoint's) joins ``meta`` in ``Skill.meta``."""
    from skills.checkers import SimStageChecker

    name = str(meta["name"])
    subtask = meta.get("subtask")
    checker: SuccessChecker
    if meta.get("checker") == "learned" and (directory / CHECKER_DIR).is_dir():
        from skills.learned_checker import LearnedChecker

        checker = LearnedChecker.load(directory / CHECKER_DIR)
    else:
        checker = SimStageChecker(subtask or name)
    spec = SkillSpec(
        name=name,
        description=str(meta.get("description", "")),
        arms=meta.get("arms", "all" if subtask is None else "both"),
        subtask=subtask,
        task=meta.get("task"),
        timeout_s=float(meta.get("timeout_s", 30.0)),
    )
    return Skill(spec=spec, policy=policy, checker=checker, meta={"directory": str(directory), **meta, **extra})


class UnknownSkillError(KeyError):
    """A name that is not in the library; the message lists the nearest valid names."""

    def __str__(self) -> str:  # KeyError quotes its message; we want it plain.
        return str(self.args[0]) if self.args else ""


def nearest(name: str, choices: list[str], n: int = 3) -> list[str]:
    return difflib.get_close_matches(name, choices, n=n, cutoff=0.4)


class SkillLibrary:
    """A set of named skills plus named checkers usable in ``condition`` nodes."""

    def __init__(self, skills: list[Skill] | None = None) -> None:
        self._skills: dict[str, Skill] = {}
        self._checkers: dict[str, tuple[SuccessChecker, str]] = {}
        for s in skills or []:
            self.add(s)

    # -- building -------------------------------------------------------------------------
    def add(self, skill: Skill, replace: bool = False) -> None:
        if skill.name in self._skills and not replace:
            raise ValueError(f"skill {skill.name!r} is already in the library (pass replace=True)")
        self._skills[skill.name] = skill

    def add_checker(self, name: str, checker: SuccessChecker, description: str) -> None:
        self._checkers[name] = (checker, description)

    def merge(self, other: SkillLibrary, replace: bool = True) -> SkillLibrary:
        """Add every skill and checker of ``other`` (theirs win when ``replace``)."""
        for s in other:
            self.add(s, replace=replace)
        for name, (checker, desc) in other._checkers.items():
            if replace or name not in self._checkers:
                self._checkers[name] = (checker, desc)
        return self

    # -- lookup ---------------------------------------------------------------------------
    def __contains__(self, name: object) -> bool:
        return name in self._skills

    def __iter__(self) -> Iterator[Skill]:
        return iter(self._skills.values())

    def __len__(self) -> int:
        return len(self._skills)

    def names(self) -> list[str]:
        return list(self._skills)

    def get(self, name: str) -> Skill:
        try:
            return self._skills[name]
        except KeyError:
            raise UnknownSkillError(self.unknown_message("skill", name, self.names())) from None

    def checker_names(self) -> list[str]:
        """Names a ``condition`` node may use: named checkers and every skill's checker."""
        return list(self._checkers) + self.names()

    def checker(self, name: str) -> SuccessChecker:
        if name in self._checkers:
            return self._checkers[name][0]
        if name in self._skills:
            return self._skills[name].checker
        raise UnknownSkillError(self.unknown_message("checker", name, self.checker_names()))

    @staticmethod
    def unknown_message(kind: str, name: str, valid: list[str]) -> str:
        close = nearest(name, valid)
        hint = f" Did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        return f"unknown {kind} {name!r}.{hint} Valid {kind}s: {', '.join(sorted(valid)) or '(none)'}"

    def describe(self) -> list[dict[str, Any]]:
        """The JSON catalogue planners ground in: one entry per skill, then the named checkers."""
        out = [s.spec.describe() for s in self._skills.values()]
        for name, (_, desc) in self._checkers.items():
            out.append({"name": name, "description": desc, "kind": "checker"})
        return out

    def subset(self, names: list[str]) -> SkillLibrary:
        return SkillLibrary([self.get(n) for n in names])

    # -- constructors ---------------------------------------------------------------------
    @classmethod
    def from_directory(cls, root: str | Path, **options: Any) -> SkillLibrary:
        """Load every trained skill below ``root`` (each a folder with ``skill.json``); ``options``
        go to each kind's loader (e.g. ``backend="openvino"`` for PVE-DP)."""
        root = Path(root)
        if not root.is_dir():
            raise FileNotFoundError(f"skill directory {root} does not exist")
        lib = cls()
        dirs = [p.parent for p in skill_files(root)]
        if not dirs:
            raise FileNotFoundError(f"no trained skills under {root} (expected folders with {SKILL_FILE})")
        for d in dirs:
            lib.add(load_skill_dir(d, **options), replace=True)
        return lib


def prefix_skill_dirs(root: Path, task: str, subtasks: list[str], upto: str) -> list[Path]:
    """The trained skill directories under ``root`` for ``task``'s subtasks before ``upto``, in
    order: what a tree of them runs before the skill for ``upto`` starts. A missing one is an
    error naming it (a tree with a scripted leaf in between is not what a prefix of skills means)."""
    if upto not in subtasks:
        raise ValueError(f"task {task!r} has no subtask {upto!r}; its subtasks are {subtasks}")
    found: dict[str, Path] = {}
    for f in skill_files(root):
        try:
            meta = json.loads(f.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if meta.get("task") == task and meta.get("subtask") is not None:
            found.setdefault(str(meta["subtask"]), f.parent)
    wanted = subtasks[: subtasks.index(upto)]
    missing = [n for n in wanted if n not in found]
    if missing:
        raise FileNotFoundError(f"no trained skill for subtask(s) {missing} of {task!r} under {root}")
    return [found[n] for n in wanted]


def load_skill_dir(directory: str | Path, **options: Any) -> Skill:
    """Load one trained skill directory through the loader registered for its kind (``options``
    are passed to it; a loader ignores none it does not know: it raises ``TypeError``)."""
    directory = Path(directory)
    meta = read_skill_json(directory)
    from skills.families import family_names, get_family

    kind = meta.get("kind")
    if kind not in family_names():
        raise ValueError(
            f"{directory / SKILL_FILE}: unknown skill kind {kind!r}; registered policy families: {family_names()}"
        )
    loader = get_family(str(kind)).function("load")
    log.info("loading skill %s (%s) from %s", meta.get("name"), kind, directory)
    skill: Skill = loader(directory, **options)
    return skill
