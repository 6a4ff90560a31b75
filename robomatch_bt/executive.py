"""The executive: ticks a behaviour tree at the control rate and drives a robot with it.

One control step: observe -> tick the tree (running skills post actions) -> merge the posted
actions by declared ``arms`` (in or out of a parallel node, each skill commands only what it
declares: ``left`` / ``right`` that arm's joints and gripper, ``both`` the two arms, ``base`` the
base, ``all`` everything; joints no running skill declares hold their last target, the base
stops unless a ``base`` or ``all`` skill drives it) -> safety filter -> act. In simulation (a
robot with ``step_count``) it runs in lockstep: one tick is one control step and a run is
deterministic for a seed. On real hardware it keeps a wall-clock rate and counts missed
deadlines. ``robot.stop()`` runs on every way out of ``run``.
"""

from __future__ import annotations

import logging
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import py_trees
from py_trees.common import Status
from pydantic import BaseModel, Field

from hardware.interface import DT, FloatArray, Observation, Robot
from planners.spec import AnyNode, TreeSpecError
from robomatch_bt.compose import build
from robomatch_bt.context import SubtaskRecord, TickContext, assign_paths
from robomatch_bt.nodes import SkillNode
from robomatch_bt.safety import SafetyFilter
from robomatch_bt.stall_guard import StallGuard
from robomatch_bt.transitions import Listener, TransitionEvent, TransitionLog
from skills.base import ARM_SLICES, ARMS_WITH_BASE
from skills.library import SkillLibrary

if TYPE_CHECKING:
    from planners.base import PlanContext

log = logging.getLogger(__name__)

RunStatus = Literal["SUCCESS", "FAILURE", "INTERRUPTED"]


class WatchdogTrip(RuntimeError):
    """Observations or policy output went stale: the robot is stopped."""


@dataclass
class FailureContext:
    """What a replan hook is told about a failure."""

    failed_node_path: str | None
    skill: str | None
    reason: str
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

    def to_plan_context(self) -> PlanContext:
        """The planners' ``PlanContext``: the failure located in ``current_tree`` and what it completed."""
        from planners.base import PlanContext

        done = [s.skill for s in self.completed_subtasks if s.start_tick >= self.tree_start_tick]
        return PlanContext(
            reason=self.reason,
            failed_skill=self.skill,
            failed_path=self.failed_node_path,
            completed=done,
            original=self.current_tree,
            attempt=self.attempt,
        )


ReplanHook = Callable[[FailureContext], "AnyNode | None"]


class RunResult(BaseModel):
    """How a run ended and what ran."""

    status: RunStatus
    reason: str = ""
    ticks: int = 0
    sim_time: float = 0.0
    wall_time: float = 0.0
    subtasks: list[SubtaskRecord] = Field(default_factory=list)
    replans: int = 0
    transitions_file: str | None = None
    run_id: str = ""
    instruction: str | None = None
    lockstep: bool = True
    failed_node: str | None = None
    tick_ms: dict[str, float] = Field(default_factory=dict)
    """Control-step durations (observe + tick + act), ms: p50, p95, p99, max."""
    missed_deadlines: int = 0
    """Real-time mode: control steps that overran the period."""
    safety_clamped_steps: int = 0
    interrupted_by: str | None = None
    """For an INTERRUPTED run: the signal, "SIGINT" (Ctrl-C) or "SIGTERM"."""
    transitions: list[TransitionEvent] = Field(default_factory=list, exclude=True)

    def summary(self) -> dict[str, Any]:
        """The JSON the CLI prints."""
        return self.model_dump(mode="json")

    def exit_code(self) -> int:
        """0 success, 1 failure, 130 interrupted by SIGINT, 143 by SIGTERM (the shell's 128 + N)."""
        if self.status == "INTERRUPTED":
            return 143 if self.interrupted_by == "SIGTERM" else 130
        return 0 if self.status == "SUCCESS" else 1


class _Watch:
    """Composite / raw behaviours the executive reports transitions for (our leaves report themselves).

    Compared once per tick, after it: a node's final status in a tick is what is logged.
    """

    def __init__(self) -> None:
        self.nodes: list[py_trees.behaviour.Behaviour] = []
        self.last: list[Status] = []
        self.since: dict[int, float] = {}


class Executive:
    """Runs trees on a robot. See the module docstring for one control step."""

    def __init__(
        self,
        robot: Robot,
        library: SkillLibrary,
        dt: float = DT,
        lockstep: bool | None = None,
        log: TransitionLog | None = None,
        safety: SafetyFilter | None = None,
        watchdog_s: float | None = 0.5,
        replan: ReplanHook | None = None,
        max_replans: int = 2,
        listeners: list[Listener] | None = None,
        log_dir: str | Path | None = None,
    ) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be positive, got {dt}")
        if max_replans < 0:
            raise ValueError(f"max_replans must be >= 0, got {max_replans}")
        self.robot = robot
        self.library = library
        self.dt = float(dt)
        self.lockstep = hasattr(robot, "step_count") if lockstep is None else bool(lockstep)
        self.log = log
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.safety = safety if safety is not None else SafetyFilter(robot.spec)
        self.watchdog_s = watchdog_s
        self.replan = replan
        self.max_replans = max_replans
        self.listeners = list(listeners or [])
        self._warned_overlap: set[tuple[str, str]] = set()

    # -- public -------------------------------------------------------------------------------
    def run(
        self,
        tree: AnyNode | py_trees.behaviour.Behaviour,
        instruction: str | None = None,
        max_seconds: float | None = None,
    ) -> RunResult:
        """Run ``tree`` until it succeeds or fails (after replans), time runs out, or Ctrl-C.

        A tree that does not validate raises ``TreeSpecError`` before the robot is commanded.
        """
        run_id = uuid.uuid4().hex[:12]
        own_log = self.log is None
        if self.log is not None:
            tlog = self.log
        elif self.log_dir is not None:
            tlog = TransitionLog(self.log_dir / f"{run_id}.transitions.jsonl")
        else:
            tlog = TransitionLog(None)
        for listener in self.listeners:
            tlog.add_listener(listener)
        first_event = len(tlog.events)
        ctx = TickContext(dt=self.dt, lockstep=self.lockstep, log=tlog, run_id=run_id)
        spec: AnyNode | None = None if isinstance(tree, py_trees.behaviour.Behaviour) else tree
        result = RunResult(status="FAILURE", run_id=run_id, instruction=instruction, lockstep=self.lockstep)
        result.transitions_file = str(tlog.path) if tlog.path is not None else None
        tick_s: list[float] = []
        root: py_trees.behaviour.Behaviour | None = None
        status, reason = "FAILURE", ""
        clamped_before = self.safety.clamped_steps
        watch = _Watch()
        guard = StallGuard(self._safe_stop, self.watchdog_s) if self.watchdog_s and not self.lockstep else None
        try:
            root = build(tree, self.library)
            if guard is not None:
                guard.start()
            status, reason, root = self._loop(root, spec, ctx, instruction, max_seconds, tick_s, result, watch, guard)
        except KeyboardInterrupt as exc:
            result.interrupted_by = getattr(exc, "signal_name", "SIGINT")
            status, reason = "INTERRUPTED", f"interrupted by {result.interrupted_by}"
            log.warning("run %s interrupted by %s; stopping the robot", run_id, result.interrupted_by)
        except WatchdogTrip as exc:
            status, reason = "FAILURE", f"watchdog: {exc}"
            log.error("run %s: %s; robot stopped", run_id, reason)
        except Exception as exc:
            if isinstance(exc, TreeSpecError) and root is None:
                raise
            status, reason = "FAILURE", f"{type(exc).__name__}: {exc}"
            log.exception("run %s failed with an exception; robot stopped", run_id)
        finally:
            if guard is not None:
                guard.close()
            self._safe_stop()
            running = ctx.root if ctx.root is not None else root
            if running is not None and running.status is Status.RUNNING:
                ctx.stop_reason = f"run ended: {reason or 'interrupted'}"
                try:
                    running.stop(Status.INVALID)
                    # composites report by status change: give each one its final event too
                    self._report_changes(ctx, watch, f"run ended: {reason or 'interrupted'}")
                except Exception:
                    log.exception("stopping the tree raised")
            for listener in self.listeners:
                tlog.remove_listener(listener)
            self._finish_log(tlog, own_log)
        result.status = status  # type: ignore[assignment]
        result.reason = reason
        result.ticks = ctx.tick
        result.sim_time = round(ctx.sim_time, 6)
        result.wall_time = round(ctx.wall_time(), 6)
        result.subtasks = list(ctx.subtasks)
        result.safety_clamped_steps = self.safety.clamped_steps - clamped_before
        if status == "FAILURE" and ctx.last_failure is not None and result.failed_node is None:
            result.failed_node = ctx.last_failure["node_path"]
        result.tick_ms = _percentiles(tick_s)
        result.transitions = tlog.events[first_event:]
        return result

    # -- internals ------------------------------------------------------------------------------
    def _safe_stop(self) -> None:
        try:
            self.robot.stop()
        except Exception:
            log.exception("robot.stop() raised (it must not); continuing")

    @staticmethod
    def _finish_log(tlog: TransitionLog, own: bool) -> None:
        try:
            if own:
                tlog.close()
            else:
                tlog.flush()
        except Exception:
            log.exception("closing the transition log raised")

    def _bind(self, root: py_trees.behaviour.Behaviour, ctx: TickContext, watch: _Watch) -> None:
        ctx.root = root
        ctx.paths = assign_paths(root)
        watch.nodes.clear()
        watch.last.clear()
        watch.since.clear()
        for node in root.iterate():
            bind = getattr(node, "bind", None)
            if callable(bind):
                bind(ctx)
            if isinstance(node, SkillNode):
                node.watchdog_s = self.watchdog_s
            if not getattr(node, "self_reporting", False):
                watch.nodes.append(node)
                watch.last.append(node.status)

    def _loop(
        self,
        root: py_trees.behaviour.Behaviour,
        spec: AnyNode | None,
        ctx: TickContext,
        instruction: str | None,
        max_seconds: float | None,
        tick_s: list[float],
        result: RunResult,
        watch: _Watch,
        guard: StallGuard | None,
    ) -> tuple[str, str, py_trees.behaviour.Behaviour]:
        robot = self.robot
        safety = self.safety
        self._bind(root, ctx, watch)
        current_spec = spec
        wd = self.watchdog_s
        lockstep = self.lockstep
        dt = self.dt
        perf = time.perf_counter
        target: FloatArray | None = None
        cmd = np.empty(16)
        last_t = -np.inf
        last_t_change = 0.0
        next_deadline = perf() + dt
        replans = 0
        tree_start_tick = 0
        while True:
            t0 = perf()
            if guard is not None:
                guard.kick()
            obs = robot.observe()
            observe_s = perf() - t0
            now = ctx.tick * dt if lockstep else ctx.wall_time()
            if target is None:
                target = np.array(obs.qpos, dtype=np.float64)
                safety.reset(target)
                last_t_change = now
            if wd is not None:
                if obs.t > last_t:
                    last_t = obs.t
                    last_t_change = now
                elif now - last_t_change > wd:
                    raise WatchdogTrip(
                        f"observation timestamp stuck at t={obs.t:.3f} s for {now - last_t_change:.2f} s"
                    )
                if not lockstep and observe_s > wd:
                    raise WatchdogTrip(f"robot.observe() took {observe_s:.3f} s (watchdog {wd} s)")
            ctx.obs = obs
            ctx.commands.clear()
            self._tick(root, ctx, watch)
            if ctx.stale_reason is not None:
                raise WatchdogTrip(ctx.stale_reason)
            status = root.status
            if status is Status.SUCCESS:
                ctx.tick += 1
                tick_s.append(perf() - t0)
                return "SUCCESS", root.feedback_message or "the tree succeeded", root
            if status is not Status.RUNNING:
                ctx.tick += 1
                tick_s.append(perf() - t0)
                failure = ctx.last_failure or {}
                reason = failure.get("reason") or root.feedback_message or f"the tree ended {status.name}"
                result.failed_node = failure.get("node_path")
                new_tree = None
                if self.replan is not None and replans < self.max_replans:
                    fc = FailureContext(
                        failed_node_path=failure.get("node_path"),
                        skill=failure.get("skill"),
                        reason=reason,
                        completed_subtasks=[s for s in ctx.subtasks if s.status == "SUCCESS"],
                        subtasks=list(ctx.subtasks),
                        tree=spec,
                        current_tree=current_spec,
                        instruction=instruction,
                        attempt=replans + 1,
                        observation=obs,
                        tree_start_tick=tree_start_tick,
                    )
                    if guard is not None:  # planning takes seconds: hold the robot, not the guard
                        self._safe_stop()
                        with guard.paused():
                            new_tree = self.replan(fc)
                    else:
                        new_tree = self.replan(fc)
                    replans += 1
                    result.replans = replans
                    log.info("replan %d/%d after %s: %s", replans, self.max_replans, reason, new_tree is not None)
                if new_tree is None:
                    return "FAILURE", reason, root
                root = build(new_tree, self.library)
                current_spec = new_tree if not isinstance(new_tree, py_trees.behaviour.Behaviour) else None
                ctx.last_failure = None
                tree_start_tick = ctx.tick
                self._bind(root, ctx, watch)
                continue
            self._merge(ctx, target, cmd)
            action = safety.filter_vector(cmd)
            if guard is not None and guard.tripped is not None:
                raise WatchdogTrip(guard.tripped)  # the guard stopped the robot: never command it again
            robot.act(action)
            target = action.qpos
            ctx.tick += 1
            end = perf()
            tick_s.append(end - t0)
            if max_seconds is not None and (ctx.sim_time if lockstep else ctx.wall_time()) >= max_seconds:
                return "FAILURE", f"time limit of {max_seconds:g} s reached with the tree still running", root
            if not lockstep:
                if end > next_deadline:
                    result.missed_deadlines += 1
                    next_deadline = end + dt
                else:
                    time.sleep(next_deadline - end)
                    next_deadline += dt

    def _tick(self, root: py_trees.behaviour.Behaviour, ctx: TickContext, watch: _Watch) -> None:
        _drain(root.tick())
        self._report_changes(ctx, watch)

    def _report_changes(self, ctx: TickContext, watch: _Watch, reason: str | None = None) -> None:
        last = watch.last
        for k, node in enumerate(watch.nodes):
            cur = node.status
            prev = last[k]
            if cur is not prev:
                last[k] = cur
                self._report(node, prev, cur, ctx, watch, reason)

    def _report(
        self,
        node: py_trees.behaviour.Behaviour,
        prev: Status,
        cur: Status,
        ctx: TickContext,
        watch: _Watch,
        reason: str | None = None,
    ) -> None:
        i = id(node)
        now = ctx.now()
        duration = None
        if cur is Status.RUNNING:
            watch.since[i] = now
        else:
            start = watch.since.pop(i, None)
            duration = now - start if start is not None else None
        if cur is Status.INVALID and prev is not Status.RUNNING:
            return  # reset of a finished node: nothing to report
        ctx.transition(node, prev, cur, reason=reason or node.feedback_message, duration_s=duration)

    def _merge(self, ctx: TickContext, target: FloatArray, cmd: FloatArray) -> None:
        """Write into ``cmd`` (16,) one command from the actions the running skills posted this tick.

        Every skill, in or out of a parallel node, commands only what its ``arms`` declare:
        ``left`` / ``right`` the seven ``Action.qpos`` entries of that arm (gripper included),
        ``both`` the fourteen of the two arms, ``base`` the base velocity, ``all`` the arms and
        the base. Whatever a skill returns for anything else is ignored. Joints that no running
        skill declares hold ``target``, the previous step's command (the measured ``qpos`` at
        the start of a run); the base velocity is zero unless a ``base`` or ``all`` skill runs.
        When two running skills declare the same joints, the later one in tick order wins and
        a warning names both.
        """
        commands = ctx.commands
        cmd[:14] = target
        cmd[14:] = 0.0
        if ctx.roster_changed:
            ctx.roster_changed = False
            self._warn_overlaps(ctx)
        for c in commands:
            sl = ARM_SLICES[c.arms]
            cmd[sl] = c.action.qpos[sl]
            if c.arms in ARMS_WITH_BASE:
                cmd[14:] = c.action.base_vel

    def _warn_overlaps(self, ctx: TickContext) -> None:
        seen: dict[int, str] = {}
        for cmd in ctx.commands:
            idx = list(range(14)[ARM_SLICES[cmd.arms]])
            if cmd.arms in ARMS_WITH_BASE:
                idx += [14, 15]
            for j in idx:
                other = seen.get(j)
                if other is not None and other != cmd.node_path:
                    pair = (other, cmd.node_path)
                    if pair not in self._warned_overlap:
                        self._warned_overlap.add(pair)
                        log.warning("skills at %s and %s command the same joints; the later one wins", *pair)
                seen[j] = cmd.node_path


def _drain(ticking: Iterator[py_trees.behaviour.Behaviour]) -> None:
    """Run a tick generator to its end at C speed."""
    deque(ticking, maxlen=0)


def _percentiles(samples: list[float]) -> dict[str, float]:
    if not samples:
        return {}
    arr = np.asarray(samples) * 1000.0
    p50, p95, p99 = np.percentile(arr, [50, 95, 99])
    return {
        "p50": round(float(p50), 4),
        "p95": round(float(p95), 4),
        "p99": round(float(p99), 4),
        "max": round(float(arr.max()), 4),
    }
