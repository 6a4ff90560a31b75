"""The replanner: on a tree's FAILURE, ask for a new tree, a bounded number of times.

A failure has one shape from the node that failed to the planner: the ticker records the last
leaf that failed as a ``Failure``; the executive completes its reason; the replanner hands it,
with what ran so far, to the hook as a ``FailureContext``; and ``FailureContext.to_plan_context``
gives the planners' ``PlanContext`` (the planners cannot import this layer) from it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import py_trees

from hardware.interface import Observation
from planners.spec import AnyNode
from robomatch_bt.context import SubtaskRecord

if TYPE_CHECKING:
    from planners.base import PlanContext

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Failure:
    """Which node failed, running which skill (None for a condition or a raw behaviour), and why."""

    node_path: str | None
    skill: str | None
    reason: str


@dataclass
class FailureContext:
    """What a replan hook is told about a failure: the ``Failure`` and the run around it."""

    failure: Failure
    completed_subtasks: list[SubtaskRecord]
    subtasks: list[SubtaskRecord]
    tree: AnyNode | None
    """The tree the run started with (None when it was a raw py_trees behaviour)."""
    current_tree: AnyNode | None
    instruction: str | None
    attempt: int
    """1 for the first replan of this run, 2 for the second, ..."""
    observation: Observation | None = None
    tree_start_tick: int = 0
    """The tick at which ``current_tree`` started (0, or the tick of the last replan)."""

    @property
    def failed_node_path(self) -> str | None:
        return self.failure.node_path

    @property
    def skill(self) -> str | None:
        return self.failure.skill

    @property
    def reason(self) -> str:
        return self.failure.reason

    def to_plan_context(self) -> PlanContext:
        """The planners' ``PlanContext``: the failure located in ``current_tree`` and what it completed."""
        from planners.base import PlanContext

        done = [s.skill for s in self.completed_subtasks if s.start_tick >= self.tree_start_tick]
        return PlanContext(
            reason=self.failure.reason,
            failed_skill=self.failure.skill,
            failed_path=self.failure.node_path,
            completed=done,
            original=self.current_tree,
            attempt=self.attempt,
        )


ReplanHook = Callable[[FailureContext], "AnyNode | None"]
NewTree = AnyNode | py_trees.behaviour.Behaviour


class Replanner:
    """Calls ``hook`` on a failure, at most ``max_replans`` times per run; no hook, no replans."""

    def __init__(self, hook: ReplanHook | None = None, max_replans: int = 2) -> None:
        if max_replans < 0:
            raise ValueError(f"max_replans must be >= 0, got {max_replans}")
        self.hook = hook
        self.max_replans = max_replans
        self.replans = 0
        self._tree: AnyNode | None = None
        self._current: AnyNode | None = None
        self._instruction: str | None = None
        self._tree_start_tick = 0

    def start(self, tree: AnyNode | None, instruction: str | None) -> None:
        """A run starts with ``tree`` (None for a raw behaviour): no replans yet."""
        self.replans = 0
        self._tree = self._current = tree
        self._instruction = instruction
        self._tree_start_tick = 0

    @property
    def can_replan(self) -> bool:
        return self.hook is not None and self.replans < self.max_replans

    def replan(
        self, failure: Failure, subtasks: list[SubtaskRecord], observation: Observation | None, tick: int
    ) -> NewTree | None:
        """The hook's new tree for ``failure`` at ``tick`` (None: give up); counts as one replan."""
        if self.hook is None or not self.can_replan:
            return None
        context = FailureContext(
            failure=failure,
            completed_subtasks=[s for s in subtasks if s.status == "SUCCESS"],
            subtasks=list(subtasks),
            tree=self._tree,
            current_tree=self._current,
            instruction=self._instruction,
            attempt=self.replans + 1,
            observation=observation,
            tree_start_tick=self._tree_start_tick,
        )
        new_tree: NewTree | None = self.hook(context)
        self.replans += 1
        log.info("replan %d/%d after %s: %s", self.replans, self.max_replans, failure.reason, new_tree is not None)
        if new_tree is not None:
            self._current = None if isinstance(new_tree, py_trees.behaviour.Behaviour) else new_tree
            self._tree_start_tick = tick
        return new_tree
