"""Evaluate a trained skill in simulation on unseen seeds.

For each seed: reset the task's seeded layout, run the scripted expert's controllers for the
subtasks before the skill's (each until its ``done`` predicate holds) so the skill starts where
it would in the whole task, then run the policy until the skill's subtask predicate holds (a
success) or the timeout passes. A whole-task skill (no subtask) runs from the start until the
task's final success. Seeds on which the expert prefix itself fails are reported, not counted.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from hardware.interface import DT, Action, Observation
from hardware.safety import SafetyFilter
from hardware.sim.sweep import SeedJob, SeedResult, run_sweep
from skills.base import NoArgs, Skill, reset_checker, restrict_to_arms

if TYPE_CHECKING:
    from hardware.sim.robot import SimRobot

log = logging.getLogger(__name__)


@dataclass
class EpisodeOutcome:
    seed: int
    success: bool
    """The attempt ended with the subtask done: stopped by the skill's checker while the
    ground-truth predicate held (or, when the run stops on the ground truth, that it held)."""
    steps: int
    """Policy control steps until the attempt stopped."""
    prefix_ok: bool = True
    """False when the expert could not reach the skill's start state (seed not counted)."""
    checker_said_done: bool | None = None
    """The skill's own checker said done during the attempt (None if it could not run)."""
    seconds: float = 0.0
    truth_step: int | None = None
    """First step at which the ground-truth predicate had held for ``hold_steps`` in a row (None: never)."""
    checker_step: int | None = None
    """First step at which the checker said done (None: never)."""
    checker_truth: bool | None = None
    """The ground truth at ``checker_step``: False is a false success."""
    diverged: bool = False
    """The physics blew up under the policy's actions (the attempt counts as a failure)."""
    error: str | None = None
    """Why the attempt could not run to its end (an exception, a dead worker); a failure."""

    @property
    def reached(self) -> bool:
        """The ground truth held at some step of the attempt."""
        return self.truth_step is not None

    @property
    def checker_agrees(self) -> bool | None:
        """On an attempt that reached the goal: the checker said done while the goal held; on one
        that never did: the checker never said done."""
        if self.checker_said_done is None:
            return None
        if self.reached:
            return bool(self.checker_said_done and self.checker_truth)
        return not self.checker_said_done


@dataclass
class EvalResult:
    skill: str
    task: str
    subtask: str | None
    stop_on: str = "truth"
    outcomes: list[EpisodeOutcome] = field(default_factory=list)
    chunk_ms: list[float] = field(default_factory=list)

    @property
    def counted(self) -> list[EpisodeOutcome]:
        return [o for o in self.outcomes if o.prefix_ok]

    @property
    def success_rate(self) -> float:
        c = self.counted
        return sum(o.success for o in c) / len(c) if c else float("nan")

    def checker_agreement(self) -> dict[str, Any]:
        """Agreement of the skill's checker with the ground truth, on attempts that reached the
        goal and on those that did not, counted separately."""
        out: dict[str, Any] = {}
        for key, group in (
            ("on_successes", [o for o in self.counted if o.reached]),
            ("on_failures", [o for o in self.counted if not o.reached]),
        ):
            votes = [o.checker_agrees for o in group if o.checker_agrees is not None]
            out[key] = {"agree": int(sum(votes)), "n": len(votes), "rate": float(np.mean(votes)) if votes else None}
        out["false_successes"] = sum(1 for o in self.counted if o.checker_said_done and o.checker_truth is False)
        return out

    def to_dict(self) -> dict[str, Any]:
        c = self.counted
        ms = np.asarray(self.chunk_ms) if self.chunk_ms else np.asarray([np.nan])
        k = sum(o.success for o in c)
        agreement = self.checker_agreement()
        votes = [o.checker_agrees for o in c if o.checker_agrees is not None]
        return {
            "skill": self.skill,
            "task": self.task,
            "subtask": self.subtask,
            "stop_on": self.stop_on,
            "seeds": [o.seed for o in self.outcomes],
            "evaluated": len(c),
            "successes": k,
            "success_rate": self.success_rate,
            "success_ci95": list(wilson_interval(k, len(c))),
            "reached": sum(o.reached for o in c),
            "prefix_failures": [o.seed for o in self.outcomes if not o.prefix_ok],
            "checker_agreement": float(np.mean(votes)) if votes else None,
            "checker": agreement,
            "chunk_ms_median": float(np.median(ms)),
            "chunk_ms_p95": float(np.percentile(ms, 95)),
            "outcomes": [
                {**asdict(o), "reached": o.reached, "checker_agrees": o.checker_agrees} for o in self.outcomes
            ],
        }


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95% by default); (nan, nan) for n = 0."""
    if n <= 0:
        return float("nan"), float("nan")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # in exact arithmetic the interval holds p; rounding can put an end a hair inside it (6 of 6
    # gave 0.9999999999999999), which a plot's error bar then draws as a negative length
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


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


PrefixStep = Callable[[Observation, Action], None]
"""Called for every expert step of a prefix: (observation, action taken from it)."""
SubtaskEnd = Callable[[str], None]
"""Called when a prefix subtask's predicate holds (its name)."""


def run_expert_subtask(
    robot: SimRobot,
    obs: Observation,
    sub: Any,
    ctrl: Any,
    *,
    on_step: PrefixStep | None = None,
    on_observe: Callable[[Observation], None] | None = None,
) -> tuple[Observation, bool]:
    """Run the scripted controller ``ctrl`` of subtask ``sub`` (reset here) from ``obs`` until the
    predicate holds and the controller has settled, as in the demonstrations, or the subtask's
    timeout passes. ``on_step`` sees each observation and the action taken from it, ``on_observe``
    each observation after a step. Returns the last observation and whether the subtask is done."""
    ctrl.reset()
    for _ in range(int(round(sub.timeout_s / DT))):
        assert obs.sim is not None
        if sub.done(obs.sim) and ctrl.settled:
            break
        action = ctrl.act(obs)
        if on_step is not None:
            on_step(obs, action)
        robot.act(action)
        obs = robot.observe()
        if on_observe is not None:
            on_observe(obs)
    assert obs.sim is not None
    return obs, bool(sub.done(obs.sim))


def run_expert_prefix(
    robot: SimRobot,
    obs: Observation,
    upto: int,
    *,
    on_step: PrefixStep | None = None,
    on_subtask_end: SubtaskEnd | None = None,
) -> tuple[Observation, bool]:
    """Run the task's scripted expert through its first ``upto`` subtasks (``run_expert_subtask``
    each). Returns the last observation and whether every prefix subtask was done: the state a
    skill for subtask ``upto`` starts from, the state its demonstrations start from."""
    controllers = robot.task.controllers()
    for sub in robot.task.subtasks()[:upto]:
        obs, done = run_expert_subtask(robot, obs, sub, controllers[sub.name], on_step=on_step)
        if not done:
            return obs, False
        if on_subtask_end is not None:
            on_subtask_end(sub.name)
    return obs, True


def with_prefix_cameras(cameras: Sequence[str], prefix: Sequence[Skill]) -> tuple[str, ...]:
    """``cameras`` plus every camera the ``prefix`` skills read: what a robot running both renders."""
    return tuple(dict.fromkeys([*cameras, *(c for p in prefix for c in p.cameras())]))


def check_prefix(
    prefix: Sequence[Skill], subtasks: Sequence[str], subtask: str | None, *, empty_means_expert: bool = True
) -> None:
    """Refuse ``prefix`` skills that are not the task's subtasks before ``subtask``, in order. An
    empty ``prefix`` passes when the caller runs the expert's prefix instead (``empty_means_expert``)."""
    before = list(subtasks[: subtasks.index(subtask)]) if subtask in subtasks else []
    if (prefix or not empty_means_expert) and [p.spec.subtask for p in prefix] != before:
        raise ValueError(f"prefix skills cover {[p.spec.subtask for p in prefix]}; {subtask!r} starts after {before}")


def run_skill_prefix(
    robot: SimRobot,
    obs: Observation,
    skills: Sequence[Skill],
    *,
    safety: SafetyFilter | None = None,
    on_step: PrefixStep | None = None,
    on_subtask_end: SubtaskEnd | None = None,
) -> tuple[Observation, bool, Action]:
    """Run ``skills`` for the task's first ``len(skills)`` subtasks as a behaviour tree of them
    would: each moves only its arms, every command passes the executive's safety filter
    (``safety``, reset here; a fresh one by default), each skill is ended by its own checker
    (never the simulator's predicate) or fails at its timeout. Returns the last observation,
    whether every checker said done, and the last command sent (what the next skill's other arms
    hold). The state a skill starts from inside the whole task, which the expert's prefix only
    approximates (a learned grasp hands over sooner and lower than the scripted one)."""
    subtasks = robot.task.subtasks()
    if len(skills) > len(subtasks):
        raise ValueError(f"{len(skills)} prefix skills for a task with {len(subtasks)} subtasks")
    safety = safety if safety is not None else SafetyFilter(robot.spec)
    safety.reset(obs.qpos)
    hold = Action(qpos=obs.qpos.copy(), spec=robot.spec)
    for sub, skill in zip(subtasks, skills):
        if skill.spec.subtask != sub.name:
            raise ValueError(
                f"prefix skill {skill.name!r} is for subtask {skill.spec.subtask!r}, expected {sub.name!r}"
            )
        skill.policy.dt = DT
        skill.policy.reset(NoArgs())
        reset_checker(skill.checker, NoArgs(), obs, DT)
        done = False
        for _ in range(int(round(skill.spec.timeout_s / DT))):
            hold = safety(restrict_to_arms(skill.policy.act(obs), skill.spec.arms, hold, robot.spec))
            if on_step is not None:
                on_step(obs, hold)
            robot.act(hold)
            obs = robot.observe()
            if skill.checker.check(obs).done:
                done = True
                break
        if not done:
            return obs, False, hold
        if on_subtask_end is not None:
            on_subtask_end(sub.name)
    return obs, True, hold


StepProbe = Callable[[int, Observation, bool], None]
"""Called after every policy step of an attempt: (seed, observation, ground truth of the subtask)."""


SkillSource = Skill | Callable[[], Skill]
"""A skill, or a picklable function that loads one (what worker processes need)."""


@dataclass
class SkillEvalJob(SeedJob):
    """One attempt of a skill on its subtask per seed (a sweep job: set up once per worker)."""

    skill: SkillSource
    task: str
    cameras: tuple[str, ...]
    image_size: tuple[int, int] = (240, 320)
    timeout_s: float | None = None
    stop_on: str = "truth"
    confirm_steps: int = 25
    hold_steps: int = 10
    on_step: StepProbe | None = None
    prefix: tuple[SkillSource, ...] = ()
    """Skills for the earlier subtasks, run before each attempt as a tree would (empty: the expert)."""

    def setup(self) -> None:
        from hardware.sim.robot import SimRobot

        self._skill = self.skill if isinstance(self.skill, Skill) else self.skill()
        self._prefix = [s if isinstance(s, Skill) else s() for s in self.prefix]
        robot = SimRobot(  # lazy: the expert's prefix renders nothing, a chunked policy once per chunk
            self.task,
            seed=0,
            cameras=with_prefix_cameras(self.cameras, self._prefix),
            image_size=self.image_size,
            lazy_images=True,
        )
        self._robot = robot
        subtasks = robot.task.subtasks()
        names = [s.name for s in subtasks]
        sub_name = self._skill.spec.subtask
        if sub_name is not None and sub_name not in names:
            raise ValueError(f"task {self.task!r} has no subtask {sub_name!r}; its subtasks are {names}")
        self._idx = names.index(sub_name) if sub_name is not None else 0
        check_prefix(self._prefix, names, sub_name)
        self._sub = subtasks[self._idx] if sub_name is not None else None
        limit_s = (
            self.timeout_s
            if self.timeout_s is not None
            else (self._sub.timeout_s if self._sub is not None else robot.task.max_steps * DT)
        )
        self._limit = int(round(limit_s / DT))

    def close(self) -> None:
        for skill in [getattr(self, "_skill", None), *getattr(self, "_prefix", [])]:
            if skill is not None:
                skill.policy.close()
        if getattr(self, "_robot", None) is not None:
            self._robot.disconnect()

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}

    def _truth(self, o: Observation) -> bool:
        assert o.sim is not None
        return bool(self._sub.done(o.sim) if self._sub is not None else self._robot.task.success(o.sim))

    def run(self, seed: int) -> tuple[EpisodeOutcome, list[float]]:
        """The attempt's outcome and the policy's chunk latencies (ms) during it."""
        from hardware.sim.robot import SimulationDiverged

        robot, skill, policy = self._robot, self._skill, self._skill.policy
        t0 = time.perf_counter()
        obs = robot.reset(int(seed))
        prefix_ok = True
        last = [Action(qpos=obs.qpos.copy(), spec=robot.spec)]
        safety = SafetyFilter(robot.spec)
        if self._prefix:
            obs, prefix_ok, last[0] = run_skill_prefix(robot, obs, self._prefix, safety=safety)
        else:
            if self._sub is not None:
                obs, prefix_ok = run_expert_prefix(robot, obs, self._idx, on_step=lambda o, a: last.__setitem__(0, a))
            safety.reset(last[0].qpos)  # the skill's first command is limited from the expert's last
        hold, arms = last[0], skill.spec.arms
        outcome = EpisodeOutcome(int(seed), False, 0, prefix_ok)
        chunk_ms: list[float] = []
        if prefix_ok:
            policy.dt = DT
            policy.reset(NoArgs())
            checker_ok = True
            try:
                reset_checker(skill.checker, NoArgs(), obs, DT)
            except Exception as exc:  # a checker that cannot even reset is reported, not fatal
                log.debug("checker could not reset: %s", exc)
                checker_ok = False
            steps = 0
            run = 0
            while steps < self._limit:
                steps += 1
                try:
                    # as in a tree: the skill moves only what it declares, the rest holds, and
                    # every command passes the executive's safety filter (a far first target of a
                    # chunk is approached at the filter's step limit, not in one step)
                    hold = safety(restrict_to_arms(policy.act(obs), arms, hold, robot.spec))
                    robot.act(hold)
                except SimulationDiverged as exc:  # the attempt fails; the sweep goes on
                    log.warning("seed %d: %s", seed, exc)
                    outcome.diverged = True
                    break
                obs = robot.observe()
                holds = self._truth(obs)
                run = run + 1 if holds else 0
                if self.on_step is not None:
                    self.on_step(int(seed), obs, holds)
                if run >= self.hold_steps and outcome.truth_step is None:
                    outcome.truth_step = steps
                if checker_ok and outcome.checker_step is None:
                    try:
                        if skill.checker.check(obs).done:
                            outcome.checker_step, outcome.checker_truth = steps, holds
                    except (RuntimeError, KeyError) as exc:
                        log.debug("checker could not run: %s", exc)
                        checker_ok = False
                if self.stop_on == "checker" and outcome.checker_step is not None:
                    # A tree would start the next skill now. To judge the checker by the same rule
                    # as the policy, hold the last command while the goal must hold (hold_steps).
                    try:
                        while holds and run < self.hold_steps:
                            robot.act(hold)
                            obs = robot.observe()
                            steps += 1
                            holds = self._truth(obs)
                            run = run + 1 if holds else 0
                    except SimulationDiverged as exc:
                        log.warning("seed %d: %s", seed, exc)
                        outcome.diverged = True
                    if run >= self.hold_steps and outcome.truth_step is None:
                        outcome.truth_step = steps
                    break
                if (
                    self.stop_on == "truth"
                    and outcome.truth_step is not None
                    and steps - outcome.truth_step >= self.confirm_steps
                ):
                    break
            outcome.steps = steps
            outcome.checker_said_done = (outcome.checker_step is not None) if checker_ok else None
            if self.stop_on == "checker":
                outcome.success = bool(
                    outcome.checker_step is not None and outcome.checker_truth and outcome.truth_step is not None
                )
            else:
                outcome.success = outcome.truth_step is not None
            chunk_ms = list(getattr(policy, "chunk_ms", None) or [])
        outcome.seconds = time.perf_counter() - t0
        log.info("seed %d: %s after %d steps", seed, "success" if outcome.success else "failure", outcome.steps)
        return outcome, chunk_ms


def evaluate_skill(
    skill: Skill,
    task: str,
    seeds: Sequence[int],
    *,
    cameras: Sequence[str],
    image_size: tuple[int, int] = (240, 320),
    timeout_s: float | None = None,
    stop_on: str = "truth",
    confirm_steps: int = 25,
    hold_steps: int = 10,
    on_episode: Callable[[EpisodeOutcome], None] | None = None,
    on_step: StepProbe | None = None,
    workers: int = 1,
    ray: str | None = None,
    threads: int = 1,
    loader: Callable[[], Skill] | None = None,
    prefix: Sequence[SkillSource] = (),
) -> EvalResult:
    """Success rate of ``skill`` on ``task`` over ``seeds`` (see the module docstring).

    ``stop_on="checker"`` ends each attempt when the skill's own checker says done, as a
    behaviour tree does (success = the ground truth held then and for ``hold_steps`` while the
    robot holds its last command, so a checker firing on a flickering contact is a false
    success); ``"truth"`` ends it
    ``confirm_steps`` after the simulator's predicate first holds (the checker may agree then).
    Every step the checker is asked too, so its agreement with the ground truth is measured.
    ``prefix`` (skills, or in parallel picklable loaders, for the subtasks before this one) starts
    each attempt where a tree of those skills hands over (``run_skill_prefix``) instead of after
    the expert's prefix; a seed whose prefix skill timed out is reported, not counted.
    The goal counts as reached only once the predicate has held for ``hold_steps`` control steps
    in a row (0.2 s by default): contact predicates flicker, and a finger brushing the cube for one
    step is not a handover.

    ``workers > 1`` or ``ray`` spread the seeds over worker processes, each loading its own copy
    with ``loader`` (a picklable function such as ``functools.partial(load_skill, directory)``);
    ``on_step``, which would run in the worker, is not allowed then. A seed whose attempt raised,
    or whose worker died, counts as a failure with the reason in ``EpisodeOutcome.error``.
    """
    if stop_on not in ("truth", "checker"):
        raise ValueError(f"stop_on must be 'truth' or 'checker', got {stop_on!r}")
    parallel = workers > 1 or ray is not None
    if parallel and on_step is not None:
        raise ValueError("on_step runs in this process: use workers=1 with it")
    if parallel and loader is None:
        raise ValueError("parallel evaluation needs a loader that builds the skill in each worker")
    source: SkillSource = loader if parallel and loader is not None else skill
    job = SkillEvalJob(
        source, task, tuple(cameras), image_size, timeout_s, stop_on, confirm_steps, hold_steps, on_step, tuple(prefix)
    )
    result = EvalResult(skill.name, task, skill.spec.subtask, stop_on)

    def outcome_of(r: SeedResult) -> tuple[EpisodeOutcome, list[float]]:
        if r.ok:
            o: tuple[EpisodeOutcome, list[float]] = r.value
            return o
        return EpisodeOutcome(r.seed, False, 0, True, error=r.error), []

    def report(r: SeedResult) -> None:
        if on_episode is not None:
            on_episode(outcome_of(r)[0])

    for r in run_sweep(job, seeds, workers=workers, ray=ray, threads=threads, on_result=report):
        o, ms = outcome_of(r)
        result.outcomes.append(o)
        result.chunk_ms.extend(ms)
    return result
