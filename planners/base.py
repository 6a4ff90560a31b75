"""What every planner is: ``plan(instruction, image, library, context=None) -> Plan``.

A planner turns an instruction and a scene image into a ``TreeSpec`` that has been validated
against the skill library, or raises ``PlanError`` saying what was wrong. ``PlanContext`` carries
a failure back from the executive so that the planner can plan the remaining work.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from planners.spec import AnyNode, TreeSpecError, problems, tree_from_dict, tree_to_dict
from skills.library import SkillLibrary

Image = NDArray[np.uint8]
"""An RGB image, H x W x 3 uint8 (what ``Observation.images["cam_high"]`` holds)."""


class PlanError(RuntimeError):
    """An instruction, reply or context that cannot become a valid tree; the message says why.

    ``problems`` lists individual reasons (for example every validation problem of the last
    reply); ``abilities`` lists what the planner can do, where that helps the user rephrase.
    """

    def __init__(self, message: str, problems: list[str] | None = None, abilities: list[str] | None = None) -> None:
        self.problems = list(problems or [])
        self.abilities = list(abilities or [])
        text = message
        if self.problems:
            text += "\n" + "\n".join(f"  - {p}" for p in self.problems)
        if self.abilities:
            text += "\nWhat I can do:\n" + "\n".join(f"  * {a}" for a in self.abilities)
        super().__init__(text)


@dataclass
class Plan:
    """A validated tree, the reasoning that led to it, and the raw model output (redacted)."""

    tree: AnyNode
    reasoning: str = ""
    raw: str = ""
    planner: str = ""

    def to_dict(self) -> dict[str, object]:
        """The ``{"reasoning": ..., "tree": ...}`` form the CLI prints with ``--json``."""
        return {"reasoning": self.reasoning, "tree": tree_to_dict(self.tree)}


@dataclass
class PlanContext:
    """Why the executive asks for a new plan: what failed, why, and what is already done.

    ``completed`` holds the skill names that finished with SUCCESS, in the order they finished;
    ``failed_path`` is the node path of the failed node in ``original`` (``root/0/2``), when known.
    """

    reason: str = ""
    failed_skill: str | None = None
    failed_path: str | None = None
    completed: list[str] = field(default_factory=list)
    original: AnyNode | None = None
    attempt: int = 1
    """How many times the executive has replanned this run, this request included."""

    def describe(self) -> str:
        """A few plain sentences for a prompt or the reasoning text."""
        parts = []
        if self.failed_skill or self.failed_path:
            where = f" at {self.failed_path}" if self.failed_path else ""
            parts.append(
                f"The skill {self.failed_skill or '(unknown)'}{where} failed: {self.reason or 'no reason given'}."
            )
        elif self.reason:
            parts.append(f"The previous plan failed: {self.reason}.")
        if self.completed:
            parts.append(f"Already completed, in order: {', '.join(self.completed)}.")
        else:
            parts.append("Nothing has been completed yet.")
        return " ".join(parts)


@runtime_checkable
class Planner(Protocol):
    """Anything that plans: a VLM behind an HTTP API, the offline grammar, a test double."""

    def plan(
        self,
        instruction: str,
        image: Image | None,
        library: SkillLibrary,
        context: PlanContext | None = None,
    ) -> Plan: ...


def check_tree(raw: object, library: SkillLibrary) -> AnyNode:
    """Parse and validate a tree-shaped value; raise ``TreeSpecError`` with every problem."""
    tree = tree_from_dict(raw)
    found = problems(tree, library)
    if found:
        raise TreeSpecError(found)
    return tree


def check_instruction(instruction: str, max_chars: int = 2000) -> str:
    """Refuse empty or absurdly long instructions up front, with what would be acceptable."""
    text = " ".join(str(instruction).split())
    if not text:
        raise PlanError("the instruction is empty; say what the robot should do, e.g. 'clean up the trash'")
    if len(text) > max_chars:
        raise PlanError(f"the instruction is {len(text)} characters long; at most {max_chars} are accepted")
    return text
