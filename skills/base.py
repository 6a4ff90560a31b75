"""The skill interfaces: a Skill is a spec (what the planner reads), a policy (what acts) and a
success checker (what says the subtask is done)."""

from __future__ import annotations

import abc
import copy
import functools
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ConfigDict

from hardware.interface import DT, Action, Observation
from skills.arms import ARMS_VALUES as ARMS_VALUES
from skills.arms import ARMS_WITH_BASE as ARMS_WITH_BASE
from skills.arms import Arms as Arms
from skills.arms import ArmsLayout as ArmsLayout
from skills.arms import arms_layout as arms_layout
from skills.arms import restrict_to_arms as restrict_to_arms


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
    """What it moves (see ``Arms``); the executive never lets it command anything else."""
    subtask: str | None = None
    """The subtask it was trained on (its segment name in demonstrations)."""
    task: str | None = None
    """The simulated task whose scene it expects, if any."""
    timeout_s: float = 30.0

    def __post_init__(self) -> None:
        if self.arms not in ARMS_VALUES:
            raise ValueError(
                f"skill {self.name!r}: arms must be one of {', '.join(ARMS_VALUES)} "
                f"(what the skill moves; 'all' = both arms and the base), got {self.arms!r}"
            )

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
    """Acts on observations. Keeps its own state (action-chunk queue, history).

    ``dt`` is the control period (s): the executive sets it before ``reset``, so a policy that
    integrates or rate-limits knows how long one ``act`` lasts."""

    dt: float = DT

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
    """Says whether a subtask is done.

    ``reset`` may also take the attempt's first observation, ``reset(self, args, obs)``, to fix a
    goal relative to where the attempt starts (the executive passes it when the signature has a
    second parameter). ``dt`` is the control period (s), set before ``reset``."""

    dt: float = DT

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

    def cameras(self) -> tuple[str, ...]:
        """The cameras this skill's learned policy and checker read (empty for a scripted one)."""
        wanted = [str(c) for c in (self.meta.get("cameras") or [])]
        cfg = getattr(self.checker, "cfg", None)
        camera = getattr(cfg, "camera", None)
        if camera:
            wanted.append(str(camera))
        wanted += [str(c) for c in getattr(cfg, "other_cameras", ())]
        return tuple(dict.fromkeys(wanted))

    def instantiate(self) -> Skill:
        """This skill with a fresh policy and checker: what each tree element gets, so two nodes of
        one skill (e.g. ``open_gripper`` for each arm in a parallel) never share state."""
        return Skill(spec=self.spec, policy=self.policy.fresh(), checker=self.checker.fresh(), meta=self.meta)


def reset_checker(checker: SuccessChecker, args: BaseModel, obs: Observation | None, dt: float) -> None:
    """Reset ``checker`` for a new attempt: set ``dt``, and pass the first observation when its
    ``reset`` takes one (``reset(args, obs)``); older ``reset(args)`` checkers work unchanged."""
    checker.dt = dt
    if obs is not None and _takes_observation(type(checker).reset):
        checker.reset(args, obs)  # type: ignore[call-arg]
    else:
        checker.reset(args)


@functools.lru_cache(maxsize=256)
def _takes_observation(reset: Any) -> bool:
    """Whether a checker class's ``reset`` accepts the first observation (cached per function:
    ``inspect.signature`` on every reset was half a tick of the tick benchmark)."""
    import inspect

    try:
        params = list(inspect.signature(reset).parameters.values())
    except (TypeError, ValueError):
        return False
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 3 or any(p.kind is p.VAR_POSITIONAL for p in params)  # self, args, obs
