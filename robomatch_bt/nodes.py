"""The leaves of a RoboMatch tree: ``SkillNode`` (a skill runs until its checker says done) and
``ConditionNode`` (one checker verdict, no action).

Both read the observation from the executive's ``TickContext`` (bound with ``bind``) and a
skill posts its actions to it. Neither reports anything itself: the executive's ticker sees
every status change and asks the node to describe it (``describe_transition``).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Status
from pydantic import BaseModel, ConfigDict

from hardware.interface import DT, Action, ActionError, RobotSpec
from robomatch_bt.context import SubtaskRecord, TickContext, TransitionDetails
from skills.base import Check, Skill, SuccessChecker, reset_checker

log = logging.getLogger(__name__)


class FreeArgs(BaseModel):
    """Arguments of a named checker that declares no argument model: passed through as given."""

    model_config = ConfigDict(extra="allow")


def _arms_for(skill: Skill, args: BaseModel) -> str:
    """The joints a skill commands: its spec's ``arms``, narrowed by an ``arm`` argument when it has one."""
    arm = getattr(args, "arm", None)
    if skill.spec.arms in ("both", "left", "right") and arm in ("left", "right"):
        return str(arm)
    return skill.spec.arms


def _as_action(out: Any, spec: RobotSpec) -> Action:
    """The policy's output as an ``Action`` validated against the robot's ``spec``; ``ActionError``
    saying what was wrong.

    An ``Action`` is validated again here: its arrays are numpy arrays a policy can still write
    NaN into after construction, and it may have been built for another layout. Anything else
    must be a vector of numbers in the ``Action.vector()`` layout."""
    if isinstance(out, Action):
        return Action(np.array(out.qpos, dtype=np.float64), np.array(out.base_vel, dtype=np.float64), spec)
    if isinstance(out, (str, bytes, dict)) or not hasattr(out, "__len__"):
        raise ActionError(f"a policy must return an Action or a {spec.action_dim}-vector, got {type(out).__name__}")
    try:
        arr = np.asarray(out, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ActionError(f"a policy must return an Action or a {spec.action_dim}-vector of numbers: {exc}") from None
    return Action.from_vector(arr, spec)


def _as_check(out: Any, owner: str) -> Check:
    """A checker's verdict, refused (``TypeError``) when it is not a ``Check``."""
    if not isinstance(out, Check):
        raise TypeError(
            f"checker of {owner!r} returned {type(out).__name__} {out!r:.40}, not a Check; "
            "return Check(done=..., score=..., reason=...)"
        )
    return out


class SkillNode(py_trees.behaviour.Behaviour):
    """Run one skill: ``initialise`` resets policy and checker, ``update`` checks then acts.

    SUCCESS when the checker says done. FAILURE on timeout, on an exception from the policy or
    the checker, or on a non-finite action, with the reason in ``feedback_message`` and in the
    transition log. Preempted by a parent (``terminate(INVALID)``), it stops commanding: its
    arms hold their last target and the base stops (the executive's default for uncommanded
    joints). In or out of a parallel node, its action commands only what its ``arms`` declare
    (narrowed to one arm by an ``arm`` argument); the executive ignores the rest of it. It keeps
    when its policy last gave an action and how long the last one took, for the supervisor's
    watchdog.
    """

    def __init__(
        self,
        skill: Skill,
        args: dict[str, Any] | BaseModel | None = None,
        timeout_s: float | None = None,
        name: str | None = None,
    ) -> None:
        super().__init__(name=name or skill.name)
        self.skill = skill
        model = skill.spec.args
        if isinstance(args, BaseModel):
            self.args: BaseModel = model.model_validate(args.model_dump())
        else:
            self.args = model.model_validate(args or {})
        self.args_dict: dict[str, Any] = self.args.model_dump(mode="json")
        self.timeout_s = float(timeout_s if timeout_s is not None else skill.spec.timeout_s)
        self.arms = _arms_for(skill, self.args)
        self.ctx: TickContext | None = None
        self._path = ""
        self._start = 0.0
        self._start_tick = 0
        self._init_error: str | None = None
        self._outcome_reason = ""
        self._outcome_check: Check | None = None
        self._last_action: Action | None = None
        self._last_output = 0.0
        self._last_act_s = 0.0
        self._end: tuple[int, float] | None = None
        """(tick, duration) when the current attempt ended, for its record."""

    def bind(self, ctx: TickContext) -> None:
        self.ctx = ctx
        self._path = ctx.paths.get(id(self), "")

    def _context(self) -> TickContext:
        if self.ctx is None:
            raise RuntimeError(
                f"skill node {self.name!r} is not bound to a TickContext; run the tree with Executive.run()"
            )
        return self.ctx

    @property
    def last_output_at(self) -> float:
        """Run time (``TickContext.now``) of the policy's last action (the attempt's start before one)."""
        return self._last_output

    @property
    def last_act_s(self) -> float:
        """Seconds the policy's last ``act`` call took."""
        return self._last_act_s

    # -- lifecycle --------------------------------------------------------------------------
    def initialise(self) -> None:
        ctx = self._context()
        self._start = ctx.now()
        self._start_tick = ctx.tick
        self._last_output = self._start
        self._init_error = None
        self._outcome_reason = ""
        self._outcome_check = None
        self._last_action = None
        self._last_act_s = 0.0
        self._end = None
        try:
            self.skill.policy.dt = ctx.dt
            self.skill.policy.reset(self.args)
            reset_checker(self.skill.checker, self.args, ctx.obs, ctx.dt)
        except Exception as exc:
            self._init_error = f"reset of skill {self.skill.name!r} raised {type(exc).__name__}: {exc}"
            log.warning("%s", self._init_error)

    def update(self) -> Status:
        return self._decide(self._context())

    def _fail(self, reason: str, check: Check | None = None) -> Status:
        self._outcome_reason = reason
        self._outcome_check = check
        self.feedback_message = reason
        return Status.FAILURE

    def _decide(self, ctx: TickContext) -> Status:
        if self._init_error is not None:
            return self._fail(self._init_error)
        obs = ctx.obs
        if obs is None:
            return self._fail("no observation in the tick context")
        try:
            check = _as_check(self.skill.checker.check(obs), self.skill.name)
        except TypeError as exc:
            return self._fail(str(exc))
        except Exception as exc:
            return self._fail(f"checker of {self.skill.name!r} raised {type(exc).__name__}: {exc}")
        if check.done:
            self._outcome_reason = check.reason or "checker says done"
            self._outcome_check = check
            self.feedback_message = self._outcome_reason
            return Status.SUCCESS
        now = ctx.now()
        elapsed = now - self._start
        if elapsed >= self.timeout_s:
            why = f"; last check: {check.reason}" if check.reason else ""
            return self._fail(f"timed out after {elapsed:.2f} s (timeout {self.timeout_s:g} s){why}", check)
        t0 = time.perf_counter()
        try:
            out = self.skill.policy.act(obs)
        except ActionError as exc:
            return self._fail(f"non-finite or malformed action from {self.skill.name!r} blocked: {exc}", check)
        except Exception as exc:
            return self._fail(f"policy of {self.skill.name!r} raised {type(exc).__name__}: {exc}", check)
        self._last_act_s = time.perf_counter() - t0
        if out is None:
            return Status.RUNNING
        try:
            action = _as_action(out, ctx.spec)
        except ActionError as exc:
            return self._fail(f"non-finite or malformed action from {self.skill.name!r} blocked: {exc}", check)
        self._last_action = action
        self._last_output = now
        ctx.post(self.arms, action, self._path or ctx.path_of(self))
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        ctx = self.ctx
        if ctx is None or (new_status is Status.INVALID and self.status is not Status.RUNNING):
            return  # a finished node reset by its parent: nothing ran
        self._end = (ctx.tick, ctx.now() - self._start)

    def describe_transition(self, to_status: Status, stop_reason: str | None = None) -> TransitionDetails:
        """The log entry's details for a change to ``to_status`` (``stop_reason``: why the run stopped it)."""
        if to_status is Status.RUNNING:
            return TransitionDetails(skill=self.skill.name, args=self.args_dict, reason="started")
        ctx = self._context()
        end_tick, duration = self._end if self._end is not None else (ctx.tick, ctx.now() - self._start)
        if to_status is Status.INVALID:
            reason, label = stop_reason or "preempted", "INTERRUPTED"
        else:
            reason, label = self._outcome_reason, to_status.name
        record = SubtaskRecord(
            skill=self.skill.name,
            status=label,
            start_tick=self._start_tick,
            end_tick=end_tick,
            duration_s=round(duration, 6),
            reason=reason,
            node_path=ctx.path_of(self),
            args=self.args_dict,
            policy=type(self.skill.policy).__name__,
            checker=type(self.skill.checker).__name__,
            source=str(self.skill.meta.get("directory", "")),
        )
        return TransitionDetails(
            skill=self.skill.name,
            args=self.args_dict,
            reason=reason,
            duration_s=duration,
            check=self._outcome_check,
            with_state=to_status is Status.SUCCESS,
            action=self._last_action,
            subtask=record,
        )


class ConditionNode(py_trees.behaviour.Behaviour):
    """SUCCESS when its checker says done, else FAILURE: one verdict per tick, no action.

    The ticker logs a transition when the verdict changes (not on every re-check of a memoryless
    parent).
    """

    def __init__(
        self,
        checker: SuccessChecker,
        args: BaseModel | None = None,
        name: str = "condition",
        checker_name: str | None = None,
    ) -> None:
        super().__init__(name=name)
        self.checker = checker
        self.checker_name = checker_name or name
        self.args = args if args is not None else FreeArgs()
        self.args_dict: dict[str, Any] = self.args.model_dump(mode="json")
        self.ctx: TickContext | None = None
        self._reset_error: str | None = None
        self._check: Check | None = None

    def bind(self, ctx: TickContext) -> None:
        self.ctx = ctx

    def initialise(self) -> None:
        self._reset_error = None
        try:
            ctx = self.ctx
            reset_checker(self.checker, self.args, ctx.obs if ctx is not None else None, ctx.dt if ctx else DT)
        except Exception as exc:
            self._reset_error = f"reset of checker {self.checker_name!r} raised {type(exc).__name__}: {exc}"

    def update(self) -> Status:
        ctx = self.ctx
        if ctx is None:
            raise RuntimeError(f"condition {self.name!r} is not bound to a TickContext; run it with Executive.run()")
        check: Check | None = None
        if self._reset_error is not None:
            status, reason = Status.FAILURE, self._reset_error
        elif ctx.obs is None:
            status, reason = Status.FAILURE, "no observation in the tick context"
        else:
            try:
                check = _as_check(self.checker.check(ctx.obs), self.checker_name)
                status = Status.SUCCESS if check.done else Status.FAILURE
                reason = check.reason
            except TypeError as exc:
                check, status, reason = None, Status.FAILURE, str(exc)
            except Exception as exc:
                status, reason = Status.FAILURE, f"checker {self.checker_name!r} raised {type(exc).__name__}: {exc}"
        self.feedback_message = reason
        self._check = check
        return status

    def describe_transition(self, to_status: Status, stop_reason: str | None = None) -> TransitionDetails:
        """The log entry's details for a change to ``to_status``: the verdict and its check."""
        return TransitionDetails(args=self.args_dict, reason=stop_reason or self.feedback_message, check=self._check)
