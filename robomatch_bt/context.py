"""The tick context: what the executive shares with the tree's nodes on every tick.

The executive owns one ``TickContext`` per run and binds it to every node that wants it (any
behaviour with a ``bind(ctx)`` method). Nodes read the current observation from it, post their
actions to it and report transitions through it; nothing goes through a global.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import py_trees
from pydantic import BaseModel

from hardware.interface import DT, Action, Observation
from planners.spec import CHILD_STEP
from robomatch_bt.transitions import ActionRecord, CheckRecord, StateRecord, TransitionEvent, TransitionLog
from skills.base import Check


class SubtaskRecord(BaseModel):
    """One run of one skill node: what ran, how it ended, when."""

    skill: str
    status: str
    """SUCCESS, FAILURE, or INTERRUPTED (preempted by its parent or the run ending)."""
    start_tick: int
    end_tick: int
    duration_s: float
    reason: str = ""
    node_path: str = ""
    args: dict[str, Any] = {}
    policy: str = ""
    """The policy's class (e.g. PVEDPPolicy, ExpertPolicy): which kind of controller ran."""
    checker: str = ""
    """The success checker's class (e.g. LearnedChecker, PredicateChecker)."""
    source: str = ""
    """Where a trained skill was loaded from (its directory); empty for built-in skills."""


@dataclass
class Command:
    """An action a running skill posted this tick, for the joints its ``arms`` cover."""

    arms: str
    action: Action
    node_path: str


def state_record(obs: Observation) -> StateRecord:
    return StateRecord(
        t=float(obs.t),
        qpos=[float(v) for v in obs.qpos],
        ee_quat=[[float(v) for v in row] for row in np.asarray(obs.ee_quat).reshape(-1, 4)],
        base_pose=[float(v) for v in obs.base_pose],
    )


def action_record(action: Action) -> ActionRecord:
    return ActionRecord(qpos=[float(v) for v in action.qpos], base_vel=[float(v) for v in action.base_vel])


class TickContext:
    """Per-run shared state: observation, clock, posted commands, subtask records, the log."""

    def __init__(
        self,
        dt: float = DT,
        lockstep: bool = True,
        log: TransitionLog | None = None,
        run_id: str = "",
    ) -> None:
        self.dt = dt
        self.lockstep = lockstep
        self.log = log
        self.run_id = run_id
        self.obs: Observation | None = None
        self.tick = 0
        self.commands: list[Command] = []
        self.subtasks: list[SubtaskRecord] = []
        self.paths: dict[int, str] = {}
        self.last_failure: dict[str, Any] | None = None
        """Path, skill and reason of the most recent skill/condition FAILURE (for replanning)."""
        self.root: py_trees.behaviour.Behaviour | None = None
        """The tree being ticked (it changes on a replan)."""
        self.stop_reason: str | None = None
        """Why the executive is stopping the whole tree (what preempted skills record)."""
        self.roster_changed = True
        """Set when a skill starts or stops, so the executive re-checks which skills share joints."""
        self.stale_reason: str | None = None
        """Set by a skill node whose policy output went stale; the executive's watchdog then trips."""
        self._wall0 = time.monotonic()
        self._seq = 0

    # -- clock ------------------------------------------------------------------------------
    @property
    def sim_time(self) -> float:
        return self.tick * self.dt

    def wall_time(self) -> float:
        return time.monotonic() - self._wall0

    def now(self) -> float:
        """The clock skill timeouts use: sim time in lockstep, wall time otherwise."""
        return self.sim_time if self.lockstep else self.wall_time()

    # -- nodes ------------------------------------------------------------------------------
    def path_of(self, node: py_trees.behaviour.Behaviour) -> str:
        return self.paths.get(id(node), node.name)

    def post(self, arms: str, action: Action, node_path: str) -> None:
        """Offer ``action`` for the joints ``arms`` declares; the executive ignores the rest of it."""
        self.commands.append(Command(arms, action, node_path))

    def transition(
        self,
        node: py_trees.behaviour.Behaviour,
        from_status: py_trees.common.Status,
        to_status: py_trees.common.Status,
        *,
        skill: str | None = None,
        args: dict[str, Any] | None = None,
        reason: str = "",
        duration_s: float | None = None,
        check: Check | None = None,
        with_state: bool = False,
        action: Action | None = None,
    ) -> None:
        """Report one status change; a no-op when the run has no log."""
        if self.log is None:
            return
        obs = self.obs
        self._seq += 1
        event = TransitionEvent(
            run_id=self.run_id,
            seq=self._seq,
            tick=self.tick,
            sim_time=self.sim_time,
            wall_time=self.wall_time(),
            node_path=self.path_of(node),
            node_name=node.name,
            node_type=type(node).__name__,
            skill=skill,
            args=args or {},
            from_status=from_status.name,
            to_status=to_status.name,
            reason=reason,
            duration_s=duration_s,
            check=CheckRecord(done=check.done, score=check.score, reason=check.reason) if check else None,
            state=state_record(obs) if with_state and obs is not None else None,
            action=action_record(action) if with_state and action is not None else None,
        )
        self.log.emit(event)


def assign_paths(root: py_trees.behaviour.Behaviour) -> dict[int, str]:
    """Node paths as ``TreeSpec`` names them: ``root``, ``root/0/1``, a decorator's child ``.../child``."""
    paths: dict[int, str] = {}

    def walk(node: py_trees.behaviour.Behaviour, path: str) -> None:
        paths[id(node)] = path
        if isinstance(node, py_trees.decorators.Decorator):
            walk(node.decorated, f"{path}/{CHILD_STEP}")
        else:
            for i, child in enumerate(node.children):
                walk(child, f"{path}/{i}")

    walk(root, "root")
    return paths
