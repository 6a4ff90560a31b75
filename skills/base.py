"""The skill interfaces: a Skill is a spec (what the planner reads), a policy (what acts) and a
success checker (what says the subtask is done)."""

from __future__ import annotations

import abc
import copy
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict

from hardware.interface import Action, Observation

Arms = Literal["left", "right", "both", "base"]


class NoArgs(BaseModel):
    """Argument model of a skill that takes no arguments."""

    model_config = ConfigDict(extra="forbid")


@dataclass(frozen=True)
class SkillSpec:
    """What a skill is, as a planner sees it."""

    name: str
    description: str
    args: type[BaseModel] = NoArgs
    arms: Arms = "both"
    subtask: str | None = None
    """The subtask it was trained on (its segment name in demonstrations)."""
    task: str | None = None
    """The simulated task whose scene it expects, if any."""
    timeout_s: float = 30.0

    def describe(self) -> dict[str, Any]:
        """The JSON catalogue entry a planner grounds in."""
        return {
            "name": self.name,
            "description": self.description,
            "args_schema": self.args.model_json_schema(),
            "arms": self.arms,
            "subtask": self.subtask,
            "task": self.task,
            "timeout_s": self.timeout_s,
        }


@dataclass(frozen=True)
class Check:
    """A checker's verdict: done or not, a score in [0, 1], and why."""

    done: bool
    score: float = 0.0
    reason: str = ""


class Policy(abc.ABC):
    """Acts on observations. Keeps its own state (action-chunk queue, history)."""

    @abc.abstractmethod
    def reset(self, args: BaseModel) -> None:
        """Start a new episode of this skill with validated arguments."""

    @abc.abstractmethod
    def act(self, obs: Observation) -> Action: ...

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release threads or devices."""

    def fresh(self) -> Policy:
        """A new, independent instance for another tree element (its own queue and history).

        The default deep-copies; policies with large read-only parts (network weights) override
        it to share them."""
        return copy.deepcopy(self)


class SuccessChecker(abc.ABC):
    """Says whether a subtask is done."""

    def reset(self, args: BaseModel) -> None:  # noqa: B027 - optional hook
        """Start checking a new attempt."""

    @abc.abstractmethod
    def check(self, obs: Observation) -> Check: ...

    def fresh(self) -> SuccessChecker:
        """A new, independent instance for another tree element or condition (default: a deep copy)."""
        return copy.deepcopy(self)


@dataclass
class Skill:
    """A spec + a policy + a checker: one leaf of a behaviour tree."""

    spec: SkillSpec
    policy: Policy
    checker: SuccessChecker
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.spec.name

    def instantiate(self) -> Skill:
        """This skill with a fresh policy and checker: what each tree element gets, so two nodes of
        one skill (e.g. ``open_gripper`` for each arm in a parallel) never share state."""
        return Skill(spec=self.spec, policy=self.policy.fresh(), checker=self.checker.fresh(), meta=self.meta)
