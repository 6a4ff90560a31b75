"""Success checkers that need no learning: predicates on the simulator's privileged state,
geometric checks on proprioception (gripper aperture, base pose, joint pose), and combinators.

Geometric checkers take their targets either when built or, for values left as ``None``, from
the skill arguments given to ``reset`` (so ``move_base(x=1, y=0)`` checks against (1, 0)).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from pydantic import BaseModel

from hardware.interface import ROBOMATCH, FloatArray, Observation, SimState
from skills.base import Check, SuccessChecker, reset_checker

_GRIPPER = {a.name: a.gripper for a in ROBOMATCH.arms if a.gripper is not None}
"""Arm name -> its gripper's joint index, on the RoboMatch robot these checkers are written for."""


def wrap_angle(a: float) -> float:
    """An angle in (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


class PredicateChecker(SuccessChecker):
    """Done when a predicate on the simulator state holds (privileged: simulation only)."""

    def __init__(self, predicate: Callable[[SimState], bool], name: str) -> None:
        self.predicate = predicate
        self.name = name

    def check(self, obs: Observation) -> Check:
        if obs.sim is None:
            return Check(
                False,
                0.0,
                f"{self.name}: this checker reads the simulator's privileged state and obs.sim is None "
                "(a real robot); use a learned or geometric checker there",
            )
        ok = bool(self.predicate(obs.sim))
        return Check(ok, 1.0 if ok else 0.0, f"{self.name}: {'holds' if ok else 'not yet'}")


class SimStageChecker(SuccessChecker):
    """Reads the simulator's predicate for the subtask (``obs.sim.stages[subtask]``): the
    fallback when no learned checker was trained; it cannot work on a real robot."""

    def __init__(self, subtask: str) -> None:
        self.subtask = subtask

    def check(self, obs: Observation) -> Check:
        if obs.sim is None:
            raise RuntimeError(
                f"skill {self.subtask!r} has no learned checker and this observation has no simulator state; "
                "train one with `robomatch train ... --checker`"
            )
        if self.subtask not in obs.sim.stages:
            raise KeyError(f"the simulator reports no stage {self.subtask!r}; it has {sorted(obs.sim.stages)}")
        done = bool(obs.sim.stages[self.subtask])
        return Check(done, 1.0 if done else 0.0, f"sim predicate {self.subtask}")


class GripperApertureChecker(SuccessChecker):
    """Done when one gripper's normalised opening is within [at_least, at_most] (0 closed, 1 open)."""

    def __init__(self, arm: str | None = None, at_least: float | None = None, at_most: float | None = None) -> None:
        if arm is not None and arm not in _GRIPPER:
            raise ValueError(f"arm must be 'left' or 'right', got {arm!r}")
        if at_least is None and at_most is None:
            raise ValueError("give at_least and/or at_most (normalised aperture, 0 = closed, 1 = open)")
        self.arm = arm
        self.at_least = at_least
        self.at_most = at_most
        self._arm = arm

    def reset(self, args: BaseModel) -> None:
        arm = self.arm if self.arm is not None else getattr(args, "arm", None)
        if arm not in _GRIPPER:
            raise ValueError(f"gripper checker needs arm 'left' or 'right' (from its arguments), got {arm!r}")
        self._arm = arm

    def check(self, obs: Observation) -> Check:
        arm = self._arm or "left"
        value = float(obs.qpos[_GRIPPER[arm]])
        lo = -math.inf if self.at_least is None else self.at_least
        hi = math.inf if self.at_most is None else self.at_most
        ok = lo <= value <= hi
        gap = max(lo - value, value - hi, 0.0)
        return Check(ok, 1.0 if ok else max(0.0, 1.0 - gap), f"{arm} gripper at {value:.2f} (want {lo:g}..{hi:g})")


class BasePoseChecker(SuccessChecker):
    """Done when the odometry pose is within ``pos_tol`` (m) and ``ang_tol`` (rad) of a target.

    ``x``, ``y``, ``theta`` and the tolerances left as ``None`` come from the skill arguments at
    ``reset``; a ``theta`` that stays ``None`` is not checked.
    """

    def __init__(
        self,
        x: float | None = None,
        y: float | None = None,
        theta: float | None = None,
        pos_tol: float | None = None,
        ang_tol: float | None = None,
    ) -> None:
        self._fixed = (x, y, theta, pos_tol, ang_tol)
        self.target: tuple[float, float, float | None] = (x or 0.0, y or 0.0, theta)
        self.pos_tol = pos_tol if pos_tol is not None else 0.05
        self.ang_tol = ang_tol if ang_tol is not None else 0.05

    def reset(self, args: BaseModel) -> None:
        x, y, theta, pos_tol, ang_tol = self._fixed

        def pick(fixed: float | None, key: str) -> float | None:
            if fixed is not None:
                return fixed
            value = getattr(args, key, None)
            return None if value is None else float(value)

        tx, ty = pick(x, "x"), pick(y, "y")
        if tx is None or ty is None:
            raise ValueError("base pose checker needs x and y (fixed, or from the skill arguments)")
        self.target = (tx, ty, pick(theta, "theta"))
        tol_p, tol_a = pick(pos_tol, "pos_tol"), pick(ang_tol, "ang_tol")
        self.pos_tol = 0.05 if tol_p is None else tol_p
        self.ang_tol = 0.05 if tol_a is None else tol_a

    def check(self, obs: Observation) -> Check:
        px, py, pth = (float(v) for v in obs.base_pose)
        tx, ty, tth = self.target
        dist = math.hypot(tx - px, ty - py)
        dang = 0.0 if tth is None else abs(wrap_angle(tth - pth))
        ok = dist <= self.pos_tol and dang <= self.ang_tol
        score = max(0.0, 1.0 - max(dist / max(self.pos_tol, 1e-9), dang / max(self.ang_tol, 1e-9)) / 10.0)
        return Check(ok, 1.0 if ok else score, f"base {dist:.3f} m / {dang:.3f} rad from target")


class JointPoseChecker(SuccessChecker):
    """Done when the chosen joints are all within ``tol`` of a target pose."""

    def __init__(self, target: Sequence[float], tol: float = 0.05, indices: Sequence[int] | None = None) -> None:
        self.indices = list(indices) if indices is not None else list(range(len(target)))
        self.target: FloatArray = np.asarray(target, dtype=np.float64)
        if self.target.shape != (len(self.indices),):
            raise ValueError(f"target has {self.target.shape[0]} values for {len(self.indices)} joint indices")
        self.tol = float(tol)

    def check(self, obs: Observation) -> Check:
        err = float(np.max(np.abs(obs.qpos[self.indices] - self.target)))
        ok = err <= self.tol
        return Check(ok, 1.0 if ok else max(0.0, 1.0 - err), f"max joint error {err:.3f} (tolerance {self.tol:g})")


class AllOf(SuccessChecker):
    """Done when every checker is done; score is the lowest score."""

    def __init__(self, *checkers: SuccessChecker) -> None:
        if not checkers:
            raise ValueError("AllOf needs at least one checker")
        self.checkers = checkers

    def reset(self, args: BaseModel, obs: Observation | None = None) -> None:
        for c in self.checkers:
            reset_checker(c, args, obs, self.dt)

    def check(self, obs: Observation) -> Check:
        results = [c.check(obs) for c in self.checkers]
        pending = [r.reason for r in results if not r.done]
        return Check(not pending, min(r.score for r in results), "; ".join(pending) or "all done")


class AnyOf(SuccessChecker):
    """Done when at least one checker is done; score is the highest score."""

    def __init__(self, *checkers: SuccessChecker) -> None:
        if not checkers:
            raise ValueError("AnyOf needs at least one checker")
        self.checkers = checkers

    def reset(self, args: BaseModel, obs: Observation | None = None) -> None:
        for c in self.checkers:
            reset_checker(c, args, obs, self.dt)

    def check(self, obs: Observation) -> Check:
        results = [c.check(obs) for c in self.checkers]
        hit = [r.reason for r in results if r.done]
        return Check(bool(hit), max(r.score for r in results), hit[0] if hit else "; ".join(r.reason for r in results))


class Not(SuccessChecker):
    """Done when the inner checker is not done."""

    def __init__(self, checker: SuccessChecker) -> None:
        self.checker = checker

    def reset(self, args: BaseModel, obs: Observation | None = None) -> None:
        reset_checker(self.checker, args, obs, self.dt)

    def check(self, obs: Observation) -> Check:
        r = self.checker.check(obs)
        return Check(not r.done, 1.0 - r.score, f"not ({r.reason})")


def all_of(*checkers: SuccessChecker) -> AllOf:
    return AllOf(*checkers)


def any_of(*checkers: SuccessChecker) -> AnyOf:
    return AnyOf(*checkers)


def not_(checker: SuccessChecker) -> Not:
    return Not(checker)
