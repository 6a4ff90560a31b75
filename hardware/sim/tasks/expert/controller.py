"""The expert controller: a plan of phases made from the state it finds, replanned while its subtask is not done.

It plans at its first ``act`` after ``reset``, from that observation alone (privileged
``obs.sim`` included), so it runs as one step of the full expert, as a skill on its own, and
from any state a policy left the robot in (to label that state with the expert's action).
"""

from __future__ import annotations

import abc
import logging

import numpy as np

from hardware.interface import Action, Observation
from hardware.sim.ik import ArmKinematics
from hardware.sim.tasks.base import SubtaskController
from hardware.sim.tasks.expert.context import Ctx, kinematics
from hardware.sim.tasks.expert.phases import Phase

log = logging.getLogger(__name__)


class ExpertController(SubtaskController):
    """Plays the phases ``plan`` makes; plans again from the current state when they run out.

    Whoever runs a controller switches away once its subtask is done, so one still being asked
    for actions after its last phase has not done its job (a grasp missed, a peg stuck at the
    mouth): it plans afresh from the state it now finds, keeping its command, up to
    ``attempts`` plans in all. After that it holds its last command and never moves on its own.
    """

    attempts: int = 3
    """Plans in all, the first one included."""

    def __init__(self) -> None:
        self._kin: ArmKinematics | None = None
        self.reset()

    def reset(self) -> None:
        self._ctx: Ctx | None = None
        self._phases: list[Phase] = []
        self._i = 0
        self._begun = False
        self.plans = 0

    @abc.abstractmethod
    def plan(self, ctx: Ctx) -> list[Phase]:
        """The phases of this subtask, from the state in ``ctx.obs``."""

    @property
    def finished(self) -> bool:
        """True once every phase of the last allowed plan has run (it only holds from now on)."""
        return self._ctx is not None and self._i >= len(self._phases) and self.plans >= self.attempts

    @property
    def settled(self) -> bool:
        """Not started, or every phase of the current plan has run."""
        return self._ctx is None or self._i >= len(self._phases)

    def _replan(self, ctx: Ctx) -> None:
        self._phases = self.plan(ctx)
        self._i = 0
        self._begun = False
        self.plans += 1
        if self.plans > 1:
            log.debug("%s: plan %d of %d from the state it found", type(self).__name__, self.plans, self.attempts)

    def act(self, obs: Observation) -> Action:
        if obs.sim is None:
            raise ValueError(f"{type(self).__name__} is a simulated expert: it needs obs.sim (privileged state)")
        if self._kin is None:
            self._kin = kinematics()
        if self._ctx is None:
            self._ctx = Ctx(self._kin, obs)
            self._replan(self._ctx)
        ctx = self._ctx
        ctx.obs = obs
        ctx.base_vel = np.zeros(2)
        if self._i >= len(self._phases) and self.plans < self.attempts:
            self._replan(ctx)
        if self._i < len(self._phases):
            phase = self._phases[self._i]
            if not self._begun:
                phase.begin(ctx)
                self._begun = True
            if phase.step(ctx):
                self._i += 1
                self._begun = False
        return Action(qpos=ctx.cmd.copy(), base_vel=ctx.base_vel.copy())
