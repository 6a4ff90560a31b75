"""Replanning without a model: the part of a tree that remains after a failure.

Skill leaves already completed (``PlanContext.completed``, matched in order, depth first) are
dropped; the failed skill is wrapped in a ``retry`` so that the executive tries it again; empty
composites disappear. Both planners use this; the VLM planner only when it is asked to.
"""

from __future__ import annotations

from planners.base import PlanContext
from planners.spec import AnyNode, FallbackSpec, RetrySpec, SkillNodeSpec, iter_nodes


def _failed_path(tree: AnyNode, context: PlanContext, done: set[str]) -> str | None:
    """The path of the failed leaf: the given path when it names a skill, else the first leaf of that name."""
    nodes = {p: n for p, n, _ in iter_nodes(tree)}
    if context.failed_path and isinstance(nodes.get(context.failed_path), SkillNodeSpec | RetrySpec):
        return context.failed_path
    if context.failed_skill:
        for p, n, _ in iter_nodes(tree):
            if isinstance(n, SkillNodeSpec) and n.name == context.failed_skill and p not in done:
                return p
    return None


def _completed_paths(tree: AnyNode, completed: list[str]) -> set[str]:
    """Paths of the leaves that ``completed`` (skill names, in finishing order) accounts for."""
    done: set[str] = set()
    i = 0
    for p, n, _ in iter_nodes(tree):
        if i >= len(completed):
            break
        if isinstance(n, SkillNodeSpec) and n.name == completed[i]:
            done.add(p)
            i += 1
    return done


def remaining_work(tree: AnyNode, context: PlanContext, retry_attempts: int = 2) -> AnyNode | None:
    """``tree`` without its completed leaves, the failed one wrapped in a retry; None when nothing remains."""
    done = _completed_paths(tree, context.completed)
    failed = _failed_path(tree, context, done)

    def rebuild(node: AnyNode, path: str, under_retry: bool) -> AnyNode | None:
        if isinstance(node, SkillNodeSpec):
            if path in done:
                return None
            if path == failed and not under_retry and retry_attempts > 1:
                label = f"retry {node.name}"
                return RetrySpec(child=node, attempts=retry_attempts, label=label)
            return node
        if node.arity == "leaf":
            return node  # a condition (or any other leaf) is checked again
        inside_retry = isinstance(node, RetrySpec)
        kept = [r for step, c in node.children_of() if (r := rebuild(c, f"{path}/{step}", inside_retry)) is not None]
        if not kept:
            return None
        if (
            isinstance(node, FallbackSpec)
            and len(kept) < len(node.children)
            and any(p.startswith(f"{path}/") for p in done)
        ):
            return None  # one alternative already succeeded: the fallback as a whole is done
        rebuilt = node.with_children(kept)
        if isinstance(rebuilt, RetrySpec) and path == failed:
            rebuilt = rebuilt.model_copy(update={"attempts": max(rebuilt.attempts, retry_attempts)})
        return rebuilt

    return rebuild(tree, "root", False)
