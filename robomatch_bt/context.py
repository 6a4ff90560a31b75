"""The tick context: what the executive shares with the tree's nodes on every tick.

The executive owns one ``TickContext`` per run and binds it to every node that wants it (any
behaviour with a ``bind(ctx)`` method). Nodes read the current observation and the run's clock
from it and post their actions to it; that is all they write. How a node's status changes read
in the transition log, a leaf says itself when asked (``describe_transition``, returning
``TransitionDetails``); the executive's ticker notices every change and asks.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import py_trees
from pydantic import BaseModel

from hardware.interface import DT, ROBOMATCH, Action, Observation, RobotSpec
from planners.spec import CHILD_STEP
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


@dataclass(frozen=True)
class TransitionDetails:
    """What a leaf adds to the log entry of one of its status changes."""

    skill: str | None = None
    args: dict[str, Any] = field(default_factory=dict)
    reason: str = ""
    duration_s: float | None = None
    """How long it ran (None: the ticker measures it from the node's RUNNING event)."""
    check: Check | None = None
    with_state: bool = False
    """Log s_t (the observation) and a_t (``action``): a subtask boundary."""
    action: Action | None = None
    subtask: SubtaskRecord | None = None
    """For a skill that ended or was interrupted: its record in the run result."""


class TickContext:
    """Per-run shared state: observation, clock, posted commands, node paths, the robot's layout
    (``spec``: what a skill's actions are checked against; RoboMatch by default)."""

    def __init__(self, dt: float = DT, lockstep: bool = True, spec: RobotSpec | None = None) -> None:
        self.dt = dt
        self.lockstep = lockstep
        self.spec: RobotSpec = spec if spec is not None else ROBOMATCH
        self.obs: Observation | None = None
        self.tick = 0
        self.commands: list[Command] = []
        self.paths: dict[int, str] = {}
        self._wall0 = time.monotonic()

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
        """Offer ``action`` for the joints ``arms`` declares; the arbiter ignores the rest of it."""
        self.commands.append(Command(arms, action, node_path))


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
