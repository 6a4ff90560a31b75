"""The executive: ticks a behaviour tree at the control rate and drives a robot with it.

It composes five parts, each in its own module: the ``Ticker`` (py_trees tick; every node status
change, leaf or composite, becomes one transition event for the log and its listeners), the
rate keeper (``Lockstep`` for a robot whose spec declares it, e.g. the simulator: one tick is one
control step, deterministic for a seed; else ``WallClock``: real time, missed deadlines counted),
the ``Arbiter`` (merges the posted actions by declared ``arms``), the ``Supervisor`` (watchdogs,
the safety filter, ``robot.stop()`` on every way out of ``run``) and the ``Replanner`` (on FAILURE,
a new tree from the hook, a bounded number of times). One control step: observe -> tick ->
merge -> safety filter -> act -> pace.
"""

from __future__ import annotations

import logging
import time
import uuid
from pathlib import Path

import py_trees
from py_trees.common import Status

from hardware.interface import DT, Robot
from hardware.safety import SafetyFilter
from planners.spec import AnyNode, TreeSpecError
from robomatch_bt.arbiter import Arbiter
from robomatch_bt.compose import build
from robomatch_bt.context import TickContext
from robomatch_bt.rate import rate_keeper
from robomatch_bt.replanner import Failure, FailureContext, ReplanHook, Replanner
from robomatch_bt.result import RunResult, RunStatus, percentiles_ms
from robomatch_bt.supervisor import Supervisor, WatchdogTrip
from robomatch_bt.ticker import Ticker
from robomatch_bt.transitions import Listener, TransitionLog, run_log
from skills.library import SkillLibrary

__all__ = ["Executive", "Failure", "FailureContext", "ReplanHook", "RunResult", "RunStatus", "WatchdogTrip"]

log = logging.getLogger(__name__)


class Executive:
    """Runs trees on a robot: the parts of the module docstring, composed.

    ``lockstep`` None takes the robot's ``spec.lockstep``; ``log`` is a log shared by the runs
    (else one per run, a file in ``log_dir`` when given); ``replan(FailureContext)`` returns a new
    tree or None, at most ``max_replans`` times per run; ``watchdog_s`` None turns the watchdogs off.
    """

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
        self.robot = robot
        self.library = library
        self.rate = rate_keeper(robot, dt, lockstep)
        self.supervisor = Supervisor(robot, safety, watchdog_s, self.rate.lockstep)
        self.arbiter = Arbiter(robot.spec)
        self.replanner = Replanner(replan, max_replans)
        self.log = log
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.listeners = list(listeners or [])

    @property
    def dt(self) -> float:
        return self.rate.dt

    @property
    def lockstep(self) -> bool:
        return self.rate.lockstep

    @property
    def safety(self) -> SafetyFilter:
        return self.supervisor.safety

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
        result = RunResult(status="FAILURE", run_id=run_id, instruction=instruction, lockstep=self.lockstep)
        ctx = TickContext(dt=self.dt, lockstep=self.lockstep, spec=self.robot.spec)
        tick_s: list[float] = []
        status, reason = "FAILURE", ""
        clamped_before = self.supervisor.clamped_steps
        self.replanner.start(None if isinstance(tree, py_trees.behaviour.Behaviour) else tree, instruction)
        with run_log(self.log, self.log_dir, run_id, self.listeners) as tlog:
            first_event = len(tlog.events)
            result.transitions_file = str(tlog.path) if tlog.path is not None else None
            ticker = Ticker(ctx, tlog, run_id)
            try:
                with self.supervisor.session():  # robot.stop() on every way out
                    try:
                        ticker.bind(build(tree, self.library))
                        self.supervisor.arm()
                        status, reason = self._loop(ticker, ctx, max_seconds, tick_s, result)
                    except KeyboardInterrupt as exc:
                        result.interrupted_by = getattr(exc, "signal_name", "SIGINT")
                        status, reason = "INTERRUPTED", f"interrupted by {result.interrupted_by}"
                        log.warning("run %s interrupted by %s; stopping the robot", run_id, result.interrupted_by)
                    except WatchdogTrip as exc:
                        status, reason = "FAILURE", f"watchdog: {exc}"
                        log.error("run %s: %s; robot stopped", run_id, reason)
                    except Exception as exc:
                        if isinstance(exc, TreeSpecError) and ticker.root is None:
                            raise
                        status, reason = "FAILURE", f"{type(exc).__name__}: {exc}"
                        result.error_type = type(exc).__name__
                        log.exception("run %s failed with an exception; robot stopped", run_id)
            finally:
                try:  # every node still running gets its final event
                    ticker.stop(f"run ended: {reason or 'interrupted'}")
                except Exception:
                    log.exception("stopping the tree raised")
        result.status = status  # type: ignore[assignment]
        result.reason = reason
        result.ticks = ctx.tick
        result.sim_time = round(ctx.sim_time, 6)
        result.wall_time = round(ctx.wall_time(), 6)
        result.subtasks = list(ticker.subtasks)
        result.replans = self.replanner.replans
        result.missed_deadlines = self.rate.missed_deadlines
        result.safety_clamped_steps = self.supervisor.clamped_steps - clamped_before
        if status == "FAILURE" and ticker.failure is not None and result.failed_node is None:
            result.failed_node = ticker.failure.node_path
        result.tick_ms = percentiles_ms(tick_s)
        result.transitions = tlog.events[first_event:]
        return result

    def _loop(
        self, ticker: Ticker, ctx: TickContext, max_seconds: float | None, tick_s: list[float], result: RunResult
    ) -> tuple[str, str]:
        """Control steps until the tree ends (after replans) or time runs out: (status, reason)."""
        robot, supervisor, arbiter, rate = self.robot, self.supervisor, self.arbiter, self.rate
        perf = time.perf_counter
        commands = ctx.commands
        rate.start()
        started = False
        while True:
            t0 = perf()
            supervisor.kick()
            obs = robot.observe()
            observe_s = perf() - t0
            if not started:
                started = True
                arbiter.reset(obs.qpos)
            supervisor.observed(obs, ctx.now(), observe_s)
            ctx.obs = obs
            commands.clear()
            status = ticker.tick()
            supervisor.check_skills(ticker.running_skills, ctx.now())
            if status is Status.RUNNING:
                action = supervisor.filter(arbiter.merge(commands))
                robot.act(action)
                arbiter.sent(action.qpos)
                ctx.tick += 1
                end = perf()
                tick_s.append(end - t0)
                if max_seconds is not None and (ctx.sim_time if rate.lockstep else ctx.wall_time()) >= max_seconds:
                    return "FAILURE", f"time limit of {max_seconds:g} s reached with the tree still running"
                rate.pace(end)
                continue
            ctx.tick += 1
            tick_s.append(perf() - t0)
            if status is Status.SUCCESS:
                return "SUCCESS", ticker.root_message() or "the tree succeeded"
            failure = ticker.tree_failure()
            result.failed_node = failure.node_path
            new_tree = None
            if self.replanner.can_replan:
                with supervisor.holding():  # planning takes seconds: the robot holds meanwhile
                    new_tree = self.replanner.replan(failure, ticker.subtasks, obs, ctx.tick)
            if new_tree is None:
                return "FAILURE", failure.reason
            ticker.bind(build(new_tree, self.library))
