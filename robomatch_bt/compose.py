"""Compose trees in Python: builders that produce ``TreeSpec`` data, and ``build`` that turns a
``TreeSpec`` into py_trees behaviours bound to a skill library.

    tree = sequence(skill("grasp_trash"), retry(skill("move_to_bin"), attempts=2),
                    fallback(condition("throw_trash"), skill("throw_trash")))
    root = build(tree, library)

Sequences and fallbacks have memory: a child that finished is not re-run while its parent keeps
running (a finished subtask stays finished). ``parallel`` runs children together; their actions
are merged by each skill's ``arms``.

Raw py_trees behaviours mix in at the py_trees level: put ``build(spec, library)`` and your own
behaviours under any py_trees composite and give that to ``Executive.run`` (``build`` also
passes a behaviour through unchanged).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import py_trees
from py_trees.common import ParallelPolicy
from pydantic import BaseModel, ValidationError

from planners.spec import (
    AnyNode,
    ConditionSpec,
    FallbackSpec,
    ParallelSpec,
    RetrySpec,
    SequenceSpec,
    SkillNodeSpec,
    TreeSpecError,
    tree_from_dict,
    tree_from_json,
    validate,
)
from robomatch_bt.nodes import ConditionNode, FreeArgs, SkillNode
from robomatch_bt.retry_decorator import Retry
from skills.base import Skill, SuccessChecker
from skills.library import SkillLibrary

Child = AnyNode | dict[str, Any]


def _spec(child: Child) -> AnyNode:
    if isinstance(child, py_trees.behaviour.Behaviour):
        raise TypeError(
            "builders make TreeSpec data and take TreeSpec children; to mix in a raw py_trees behaviour, "
            "put build(spec, library) and the behaviour under a py_trees composite"
        )
    if isinstance(child, dict):
        return tree_from_dict(child)
    return child


def skill(name: str, timeout_s: float | None = None, label: str | None = None, **args: Any) -> SkillNodeSpec:
    """A leaf that runs library skill ``name`` with ``args`` until its checker says done."""
    return SkillNodeSpec(name=name, args=args, timeout_s=timeout_s, label=label)


def condition(checker: str, label: str | None = None, **args: Any) -> ConditionSpec:
    """A leaf that is SUCCESS when checker ``checker`` (a named checker or a skill name) says done."""
    return ConditionSpec(checker=checker, args=args, label=label)


def sequence(*children: Child, label: str | None = None) -> SequenceSpec:
    """Run children in order; FAILURE as soon as one fails."""
    return SequenceSpec(children=[_spec(c) for c in children], label=label)


def fallback(*children: Child, label: str | None = None) -> FallbackSpec:
    """Try children in order until one succeeds."""
    return FallbackSpec(children=[_spec(c) for c in children], label=label)


def parallel(*children: Child, policy: Literal["all", "one"] = "all", label: str | None = None) -> ParallelSpec:
    """Tick children together; SUCCESS when all (``policy="all"``) or one (``"one"``) succeed."""
    return ParallelSpec(children=[_spec(c) for c in children], policy=policy, label=label)


def retry(child: Child, attempts: int = 2, label: str | None = None) -> RetrySpec:
    """Run ``child`` again after a failure, up to ``attempts`` tries in all."""
    return RetrySpec(child=_spec(child), attempts=attempts, label=label)


def load_tree(path: str | Path) -> AnyNode:
    """Read a tree JSON file (a bare tree or ``{"version": 1, "tree": {...}}``)."""
    p = Path(path)
    try:
        data = p.read_bytes()  # decoded by tree_from_json, which names a bad byte instead of raising
    except OSError as exc:
        raise TreeSpecError([f"cannot read tree file {p}: {exc.strerror or exc}"]) from exc
    return tree_from_json(data)


def _condition_args(spec: ConditionSpec, library: SkillLibrary, path: str) -> BaseModel:
    model: type[BaseModel] = library.get(spec.checker).spec.args if spec.checker in library else FreeArgs
    try:
        return model.model_validate(spec.args)
    except ValidationError as exc:
        raise TreeSpecError(
            [
                f"at {path}: condition {spec.checker!r} argument "
                f"{'.'.join(str(p) for p in e.get('loc', ())) or '(args)'}: {e.get('msg')}"
                for e in exc.errors()
            ]
        ) from exc


def build(spec: AnyNode | py_trees.behaviour.Behaviour, library: SkillLibrary) -> py_trees.behaviour.Behaviour:
    """Validate ``spec`` against ``library`` (``TreeSpecError`` lists every problem) and build behaviours."""
    if isinstance(spec, py_trees.behaviour.Behaviour):
        return spec
    validate(spec, library)
    return _build(spec, _Owners(library), "root")


class _Owners:
    """Hands out policies and checkers so that no two tree elements share one.

    The first element that uses a library skill gets the library's own instances (so the object a
    user put in the library is the one that runs and can be inspected); every further element
    using it, and a condition on a checker already in use, gets a fresh instance
    (``Skill.instantiate`` / ``SuccessChecker.fresh``). Shared state was a real false success:
    ``parallel(open_gripper(left), open_gripper(right))`` reported both done from one checker."""

    def __init__(self, library: SkillLibrary) -> None:
        self.library = library
        self._used: set[int] = set()

    def skill(self, name: str) -> Skill:
        skill = self.library.get(name)
        if id(skill.policy) in self._used or id(skill.checker) in self._used:
            skill = skill.instantiate()
        self._used.update((id(skill.policy), id(skill.checker)))
        return skill

    def checker(self, name: str) -> SuccessChecker:
        checker = self.library.checker(name)
        if id(checker) in self._used:
            checker = checker.fresh()
        self._used.add(id(checker))
        return checker


def _build(spec: AnyNode, owners: _Owners, path: str) -> py_trees.behaviour.Behaviour:
    builder = BUILDERS.get(getattr(spec, "type", ""))
    if builder is None:
        raise TypeError(f"at {path}: not a tree node the executive can build: {type(spec).__name__}")
    kids = [_build(child, owners, f"{path}/{step}") for step, child in spec.children_of()]
    return builder(spec, kids, owners, path)


Builder = Callable[[Any, list[py_trees.behaviour.Behaviour], _Owners, str], py_trees.behaviour.Behaviour]
"""Turns one node (its children already built, in ``children_of`` order) into a behaviour."""


def _skill(spec: SkillNodeSpec, kids: list[py_trees.behaviour.Behaviour], owners: _Owners, path: str) -> SkillNode:
    return SkillNode(owners.skill(spec.name), spec.args, timeout_s=spec.timeout_s, name=spec.label or spec.name)


def _condition(
    spec: ConditionSpec, kids: list[py_trees.behaviour.Behaviour], owners: _Owners, path: str
) -> ConditionNode:
    return ConditionNode(
        owners.checker(spec.checker),
        _condition_args(spec, owners.library, path),
        name=spec.label or f"{spec.checker}?",
        checker_name=spec.checker,
    )


def _sequence(
    spec: SequenceSpec, kids: list[py_trees.behaviour.Behaviour], owners: _Owners, path: str
) -> py_trees.behaviour.Behaviour:
    return py_trees.composites.Sequence(spec.label or "sequence", memory=True, children=kids)


def _fallback(
    spec: FallbackSpec, kids: list[py_trees.behaviour.Behaviour], owners: _Owners, path: str
) -> py_trees.behaviour.Behaviour:
    return py_trees.composites.Selector(spec.label or "fallback", memory=True, children=kids)


def _parallel(
    spec: ParallelSpec, kids: list[py_trees.behaviour.Behaviour], owners: _Owners, path: str
) -> py_trees.behaviour.Behaviour:
    policy: ParallelPolicy.Base = (
        ParallelPolicy.SuccessOnAll(synchronise=True) if spec.policy == "all" else ParallelPolicy.SuccessOnOne()
    )
    return py_trees.composites.Parallel(spec.label or f"parallel({spec.policy})", policy=policy, children=kids)


def _retry(
    spec: RetrySpec, kids: list[py_trees.behaviour.Behaviour], owners: _Owners, path: str
) -> py_trees.behaviour.Behaviour:
    return Retry(spec.label or f"retry(x{spec.attempts})", kids[0], num_failures=spec.attempts)


BUILDERS: dict[str, Builder] = {
    SkillNodeSpec.type_name(): _skill,
    SequenceSpec.type_name(): _sequence,
    FallbackSpec.type_name(): _fallback,
    ParallelSpec.type_name(): _parallel,
    RetrySpec.type_name(): _retry,
    ConditionSpec.type_name(): _condition,
}
"""One builder per node type of ``planners.spec.NODE_SPECS`` (a test keeps the two in step)."""
