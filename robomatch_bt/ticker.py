"""The ticker: ticks a tree once per control step and turns every status change into one event.

One signal for leaves and composites alike. While a tick runs, py_trees yields each node right
after it has set its status; the ticker compares that with the status it last saw for the node,
so changes inside one tick (a retried child failing and restarting) are seen in order. A node can
also be stopped without being ticked (a parent preempting it): after the tick, the nodes last seen
RUNNING are looked at again. Each change becomes a ``TransitionEvent`` for the log (and through it
the listeners); a leaf with ``describe_transition`` adds its details, a skill its
``SubtaskRecord``. The last leaf to fail is kept as a ``Failure`` for the replanner. A node
stopped from a finished state (SUCCESS or FAILURE to INVALID) is not a change worth logging.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

import numpy as np
import py_trees
from py_trees.common import Status

from hardware.interface import Action, Observation
from robomatch_bt.context import SubtaskRecord, TickContext, TransitionDetails, assign_paths
from robomatch_bt.nodes import SkillNode
from robomatch_bt.replanner import Failure
from robomatch_bt.transitions import ActionRecord, CheckRecord, StateRecord, TransitionEvent, TransitionLog

log = logging.getLogger(__name__)

Behaviour = py_trees.behaviour.Behaviour
_INVALID = Status.INVALID
_RUNNING = Status.RUNNING


def state_record(obs: Observation) -> StateRecord:
    """s_t as logged at a subtask boundary (built unvalidated: ``tolist`` gives exactly the plain
    floats the record holds, and this runs at every subtask boundary, inside the tick)."""
    return StateRecord.model_construct(
        t=float(obs.t),
        qpos=np.asarray(obs.qpos, dtype=np.float64).tolist(),
        ee_quat=np.asarray(obs.ee_quat, dtype=np.float64).reshape(-1, 4).tolist(),
        base_pose=np.asarray(obs.base_pose, dtype=np.float64).tolist(),
    )


def action_record(action: Action) -> ActionRecord:
    """a_t as logged at a subtask boundary (unvalidated, as ``state_record``)."""
    return ActionRecord.model_construct(
        qpos=np.asarray(action.qpos, dtype=np.float64).tolist(),
        base_vel=np.asarray(action.base_vel, dtype=np.float64).tolist(),
    )


class _Seen(dict[Behaviour, Status]):
    """Last status seen per node; a node the ticker has not met yet reads INVALID."""

    def __missing__(self, node: Behaviour) -> Status:
        return _INVALID


class Ticker:
    """Ticks the bound tree and reports its status changes (see the module docstring)."""

    def __init__(self, ctx: TickContext, log: TransitionLog | None = None, run_id: str = "") -> None:
        self.ctx = ctx
        self.log = log
        self.run_id = run_id
        self.root: Behaviour | None = None
        self.subtasks: list[SubtaskRecord] = []
        """Every skill attempt of the run, in the order they ended (kept across replans)."""
        self.failure: Failure | None = None
        """The last leaf FAILURE of the current tree (None after ``bind``)."""
        self._seen = _Seen()
        self._running: dict[Behaviour, float] = {}
        """Nodes last seen RUNNING, and the run time at which they started."""
        self._running_skills: dict[Behaviour, None] = {}
        """The skill leaves among them (kept on each change, so the supervisor's per-tick watchdog
        pass reads only these)."""
        self._seq = 0

    def bind(self, root: Behaviour) -> None:
        """Tick ``root`` from now on (a run's tree, or a replan's): paths, context, no failure yet."""
        ctx = self.ctx
        self.root = root
        ctx.paths = assign_paths(root)
        self._seen = _Seen()
        self._running = {}
        self._running_skills = {}
        self.failure = None
        for node in root.iterate():
            bind = getattr(node, "bind", None)
            if callable(bind):
                bind(ctx)
            self._seen[node] = node.status

    @property
    def running(self) -> Iterable[Behaviour]:
        """The nodes RUNNING after the last tick."""
        return self._running.keys()

    @property
    def running_skills(self) -> Iterable[SkillNode]:
        """The skill leaves RUNNING after the last tick."""
        return self._running_skills.keys()  # type: ignore[return-value]

    def tick(self) -> Status:
        """Tick the tree once; every status change is reported. Returns the root's status."""
        root = self.root
        if root is None:
            raise RuntimeError("Ticker.tick before bind(root)")
        seen = self._seen
        for node in root.tick():  # each node, right after it set its status (this is the hot loop)
            cur = node.status
            if cur is not seen[node]:
                self._changed(node, seen[node], cur, None)
        for node in self._running:
            if node.status is not _RUNNING:  # stopped by a parent without a tick of its own
                self._recheck_running(None)
                break
        return root.status

    def root_message(self) -> str:
        """The root's ``feedback_message`` ("" before ``bind``)."""
        return self.root.feedback_message if self.root is not None else ""

    def tree_failure(self) -> Failure:
        """Why the tree failed: its last failed leaf, with the root's message (or its status) as
        the reason when the leaf gave none."""
        leaf = self.failure
        status = self.root.status.name if self.root is not None else "INVALID"
        reason = (leaf.reason if leaf else "") or self.root_message() or f"the tree ended {status}"
        return Failure(leaf.node_path if leaf else None, leaf.skill if leaf else None, reason)

    def stop(self, reason: str) -> None:
        """Stop a tree that is still running (the run ends) and report what that changed."""
        root = self.root
        if root is None or root.status is not _RUNNING:
            return
        root.stop(_INVALID)
        self._recheck_running(reason)

    def _recheck_running(self, reason: str | None) -> None:
        for node in [n for n in self._running if n.status is not _RUNNING]:
            self._changed(node, _RUNNING, node.status, reason)

    def _changed(self, node: Behaviour, prev: Status, cur: Status, stop_reason: str | None) -> None:
        self._seen[node] = cur
        now = self.ctx.now()
        started = self._running.pop(node, None)
        is_skill = isinstance(node, SkillNode)
        if is_skill:
            self._running_skills.pop(node, None)
        if cur is _RUNNING:
            self._running[node] = now
            if is_skill:
                self._running_skills[node] = None
        if cur is _INVALID and prev is not _RUNNING:
            return  # reset of a finished node: nothing to report
        describe = getattr(node, "describe_transition", None)
        if callable(describe):
            details: TransitionDetails = describe(cur, stop_reason)
        else:
            details = TransitionDetails(reason=stop_reason or node.feedback_message)
        if details.subtask is not None:
            self.subtasks.append(details.subtask)
        if cur is Status.FAILURE and not node.children:
            self.failure = Failure(self.ctx.path_of(node), details.skill, details.reason)
        duration = details.duration_s
        if duration is None and started is not None:
            duration = now - started
        self._emit(node, prev, cur, details, duration)

    def _emit(
        self, node: Behaviour, prev: Status, cur: Status, details: TransitionDetails, duration: float | None
    ) -> None:
        if self.log is None:
            return
        ctx = self.ctx
        obs = ctx.obs
        check = details.check
        self._seq += 1
        event = TransitionEvent(
            run_id=self.run_id,
            seq=self._seq,
            tick=ctx.tick,
            sim_time=ctx.sim_time,
            wall_time=ctx.wall_time(),
            node_path=ctx.path_of(node),
            node_name=node.name,
            node_type=type(node).__name__,
            skill=details.skill,
            args=details.args,
            from_status=prev.name,
            to_status=cur.name,
            reason=details.reason,
            duration_s=duration,
            check=CheckRecord(done=check.done, score=check.score, reason=check.reason) if check else None,
            state=state_record(obs) if details.with_state and obs is not None else None,
            action=action_record(details.action) if details.with_state and details.action is not None else None,
        )
        self.log.emit(event)
