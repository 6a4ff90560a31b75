"""Evaluate a trained skill in simulation on unseen seeds.

For each seed: reset the task's seeded layout, run the scripted expert's controllers for the
subtasks before the skill's (each until its ``done`` predicate holds) so the skill starts where
it would in the whole task, then run the policy until the skill's subtask predicate holds (a
success) or the timeout passes. A whole-task skill (no subtask) runs from the start until the
task's final success. Seeds on which the expert prefix itself fails are reported, not counted.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from hardware.interface import DT
from skills.base import NoArgs, Skill

log = logging.getLogger(__name__)


@dataclass
class EpisodeOutcome:
    seed: int
    success: bool
    steps: int
    """Policy control steps until success or timeout."""
    prefix_ok: bool = True
    """False when the expert could not reach the skill's start state (seed not counted)."""
    checker_said_done: bool | None = None
    """What the skill's own checker said at the end (None if it could not run)."""
    seconds: float = 0.0


@dataclass
class EvalResult:
    skill: str
    task: str
    subtask: str | None
    outcomes: list[EpisodeOutcome] = field(default_factory=list)
    chunk_ms: list[float] = field(default_factory=list)

    @property
    def counted(self) -> list[EpisodeOutcome]:
        return [o for o in self.outcomes if o.prefix_ok]

    @property
    def success_rate(self) -> float:
        c = self.counted
        return sum(o.success for o in c) / len(c) if c else float("nan")

    def to_dict(self) -> dict[str, Any]:
        c = self.counted
        ms = np.asarray(self.chunk_ms) if self.chunk_ms else np.asarray([np.nan])
        return {
            "skill": self.skill,
            "task": self.task,
            "subtask": self.subtask,
            "seeds": [o.seed for o in self.outcomes],
            "evaluated": len(c),
            "successes": sum(o.success for o in c),
            "success_rate": self.success_rate,
            "prefix_failures": [o.seed for o in self.outcomes if not o.prefix_ok],
            "checker_agreement": (
                float(np.mean([o.checker_said_done == o.success for o in c if o.checker_said_done is not None]))
                if any(o.checker_said_done is not None for o in c)
                else None
            ),
            "chunk_ms_median": float(np.median(ms)),
            "chunk_ms_p95": float(np.percentile(ms, 95)),
            "outcomes": [asdict(o) for o in self.outcomes],
        }


def parse_seeds(text: str) -> list[int]:
    """'100-119' -> 100..119; '1,5,9' -> [1, 5, 9]; mixed '1-3,7'."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError
                seeds.extend(range(a, b + 1))
            else:
                seeds.append(int(part))
    except ValueError:
        raise ValueError(f"seeds must look like '100-119' or '1,5,9', got {text!r}") from None
    if not seeds:
        raise ValueError(f"no seeds in {text!r}")
    return seeds


def evaluate_skill(
    skill: Skill,
    task: str,
    seeds: Sequence[int],
    *,
    cameras: Sequence[str],
    image_size: tuple[int, int] = (240, 320),
    timeout_s: float | None = None,
    on_episode: Callable[[EpisodeOutcome], None] | None = None,
) -> EvalResult:
    """Success rate of ``skill`` on ``task`` over ``seeds`` (see the module docstring)."""
    from hardware.sim.robot import SimRobot

    robot = SimRobot(task, seed=int(seeds[0]), cameras=tuple(cameras), image_size=image_size)
    subtasks = robot.task.subtasks()
    names = [s.name for s in subtasks]
    sub_name = skill.spec.subtask
    if sub_name is not None and sub_name not in names:
        raise ValueError(f"task {task!r} has no subtask {sub_name!r}; its subtasks are {names}")
    idx = names.index(sub_name) if sub_name is not None else 0
    limit_s = (
        timeout_s if timeout_s is not None else (subtasks[idx].timeout_s if sub_name else robot.task.max_steps * DT)
    )
    limit = int(round(limit_s / DT))
    result = EvalResult(skill.name, task, sub_name)
    policy = skill.policy
    chunk_ms = getattr(policy, "chunk_ms", None)
    try:
        for seed in seeds:
            t0 = time.perf_counter()
            obs = robot.reset(int(seed))
            prefix_ok = True
            if sub_name is not None:
                controllers = robot.task.controllers()
                for sub in subtasks[:idx]:
                    ctrl = controllers[sub.name]
                    ctrl.reset()
                    budget = int(round(sub.timeout_s / DT))
                    for _ in range(budget):
                        assert obs.sim is not None
                        if sub.done(obs.sim):
                            break
                        robot.act(ctrl.act(obs))
                        obs = robot.observe()
                    assert obs.sim is not None
                    if not sub.done(obs.sim):
                        prefix_ok = False
                        break
            success, steps = False, 0
            checker_done: bool | None = None
            if prefix_ok:
                policy.reset(NoArgs())
                skill.checker.reset(NoArgs())
                for steps in range(1, limit + 1):  # noqa: B007 - steps is read after the loop
                    robot.act(policy.act(obs))
                    obs = robot.observe()
                    assert obs.sim is not None
                    done = subtasks[idx].done(obs.sim) if sub_name is not None else robot.task.success(obs.sim)
                    if done:
                        success = True
                        break
                if chunk_ms is not None:
                    result.chunk_ms.extend(chunk_ms)
                try:
                    checker_done = bool(skill.checker.check(obs).done)
                except (RuntimeError, KeyError) as exc:
                    log.debug("checker could not run: %s", exc)
            outcome = EpisodeOutcome(int(seed), success, steps, prefix_ok, checker_done, time.perf_counter() - t0)
            result.outcomes.append(outcome)
            log.info("seed %d: %s after %d steps", seed, "success" if success else "failure", steps)
            if on_episode is not None:
                on_episode(outcome)
    finally:
        policy.close()
        robot.disconnect()
    return result
