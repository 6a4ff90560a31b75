"""Data aggregation with an expert in the loop (DAgger-style, as HG-DAgger: the expert takes over).

One round rolls the current policy out from the expert's prefix on fresh seeds. Where the
policy fails, the simulation is rewound to a step of its own rollout and the scripted expert
takes over from that state until the subtask is done: the states the policy actually reaches,
labelled with what the expert does from them. Each corrected rollout becomes an ordinary
episode file whose steps say who chose them (``step_source``: demo for the prefix, policy,
correction); training then imitates only the correction part (``EpisodeReader.segments
(trainable=True)``). A human operator taking over from a failing policy on the real robot
through the teleop rig writes the same kind of episode, so both land in the same dataset.

An end-to-end skill (no subtask) is aggregated on the whole task: it runs from the reset until
the task's success, the stages it reaches are followed with the subtasks' predicates in order,
and the expert takes over at the stage the rollout was in and does every subtask left.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hardware.interface import DT, Action, Observation
from hardware.safety import SafetyFilter
from skills.base import NoArgs, Skill, restrict_to_arms
from skills.evaluate import (
    check_prefix,
    run_expert_prefix,
    run_expert_subtask,
    run_skill_prefix,
    wilson_interval,
    with_prefix_cameras,
)

__all__ = [
    "CorrectedRollout",
    "PrefixDemo",
    "RoundResult",
    "collect_corrections",
    "collect_prefix_demos",
    "wilson_interval",
]

log = logging.getLogger(__name__)


@dataclass
class CorrectedRollout:
    """What one aggregation rollout gave."""

    seed: int
    policy_success: bool
    """The policy finished the subtask on its own (nothing to correct)."""
    policy_steps: int
    takeover_step: int | None = None
    """The policy step the expert took over at (None: no takeover)."""
    corrected: bool = False
    """The expert's correction finished the subtask (the episode was kept)."""
    episode: str | None = None
    prefix_ok: bool = True


@dataclass
class RoundResult:
    """One aggregation round's rollouts."""

    rollouts: list[CorrectedRollout] = field(default_factory=list)

    @property
    def counted(self) -> list[CorrectedRollout]:
        return [r for r in self.rollouts if r.prefix_ok]

    @property
    def successes(self) -> int:
        return sum(r.policy_success for r in self.counted)

    @property
    def episodes(self) -> list[str]:
        return [r.episode for r in self.rollouts if r.episode]

    def to_dict(self) -> dict[str, Any]:
        return {
            "rollouts": len(self.counted),
            "policy_successes": self.successes,
            "corrections_kept": len(self.episodes),
            "outcomes": [asdict(r) for r in self.rollouts],
        }


HOLD_STEPS = 10
"""Control steps in a row the subtask predicate must hold for the policy to count as done."""

TAKEOVER_TRIES = 4
"""Takeover points tried per failed rollout: a uniformly drawn step, then half as far each time."""

StepProbe = Callable[[int, Observation, bool], None]
"""Called after every policy and correction step: (seed, observation, ground truth of the subtask)."""


def collect_corrections(
    skill: Skill,
    task: str,
    seeds: Sequence[int],
    out_dir: str | Path,
    *,
    cameras: Sequence[str],
    image_size: tuple[int, int] = (240, 320),
    timeout_s: float | None = None,
    compress: str = "jpeg",
    rng_seed: int = 0,
    on_rollout: Callable[[CorrectedRollout], None] | None = None,
    on_step: StepProbe | None = None,
    prefix: Sequence[Skill] = (),
    done: Sequence[CorrectedRollout] = (),
) -> RoundResult:
    """Roll ``skill`` out on ``seeds`` of ``task``; where it fails, let the expert take over from a
    uniformly drawn step of the failed rollout (or, where it cannot finish from there, from half as
    far in, up to ``TAKEOVER_TRIES`` points) and write the corrected rollout into ``out_dir``.

    With ``prefix`` (skills for the earlier subtasks) each rollout starts where a tree of them
    hands over (``run_skill_prefix``); their steps are recorded as policy steps, so no training
    imitates them.

    Each seed draws its takeover step from its own generator (``rng_seed``, seed), so a round
    interrupted part way can go on: ``done`` (rollouts of an earlier run of the same round) are
    kept as they are and their seeds not rolled out again, and the rest come out as they would
    have in one go."""
    from hardware.sim.robot import SimRobot, SimulationDiverged

    whole = skill.spec.subtask is None
    if whole and prefix:
        raise ValueError(f"skill {skill.name!r} is an end-to-end policy: it has no earlier subtasks to run first")
    finished = {r.seed: r for r in done}
    pending = [int(s) for s in seeds if int(s) not in finished]
    result = RoundResult()
    if not pending:  # an earlier run rolled every seed out
        result.rollouts = [finished[int(s)] for s in seeds]
        for s in (skill, *prefix):
            s.policy.close()
        return result
    robot = SimRobot(task, seed=pending[0], cameras=with_prefix_cameras(cameras, prefix), image_size=image_size)
    names = [s.name for s in robot.task.subtasks()]
    if not whole and skill.spec.subtask not in names:
        raise ValueError(f"task {task!r} has no subtask {skill.spec.subtask!r}; its subtasks are {names}")
    try:
        for seed in seeds:
            if int(seed) in finished:
                result.rollouts.append(finished[int(seed)])
                continue
            rng = np.random.default_rng((rng_seed, int(seed)))
            try:
                if whole:
                    record = _corrected_whole_rollout(robot, skill, int(seed), rng, timeout_s, on_step)
                else:
                    record = _corrected_rollout(
                        robot, skill, names.index(str(skill.spec.subtask)), int(seed), rng, timeout_s, on_step, prefix
                    )
            except SimulationDiverged as exc:  # this seed is lost, not the round
                log.warning("seed %d: %s; no episode kept", seed, exc)
                record = _Recorded(CorrectedRollout(int(seed), False, 0))
            if record.steps:
                record.rollout.episode = str(
                    _write(out_dir, task, record.steps, record.marks, tuple(cameras), compress)
                )
            result.rollouts.append(record.rollout)
            r = record.rollout
            log.info(
                "seed %d: policy %s after %d steps%s",
                seed,
                "succeeded" if r.policy_success else "failed",
                r.policy_steps,
                "" if r.policy_success else f", expert took over at step {r.takeover_step} (kept: {r.corrected})",
            )
            if on_rollout is not None:
                on_rollout(r)
    finally:
        for s in (skill, *prefix):
            s.policy.close()
        robot.disconnect()
    return result


@dataclass
class _Recorded:
    rollout: CorrectedRollout
    steps: list[tuple[Observation, Action, str]] = field(default_factory=list)
    """Empty unless a correction finished the subtask: then the whole episode to write."""
    marks: list[tuple[str, int]] = field(default_factory=list)


def _corrected_rollout(
    robot: Any,
    skill: Skill,
    idx: int,
    seed: int,
    rng: np.random.Generator,
    timeout_s: float | None,
    on_step: StepProbe | None,
    prefix_skills: Sequence[Skill] = (),
) -> _Recorded:
    sub = robot.task.subtasks()[idx]
    limit = int(round((timeout_s if timeout_s is not None else sub.timeout_s) / DT))
    obs = robot.reset(seed)
    prefix: list[tuple[Observation, Action, str]] = []
    marks: list[tuple[str, int]] = []
    safety = SafetyFilter(robot.spec)
    if prefix_skills:
        obs, ok, hold = run_skill_prefix(
            robot,
            obs,
            prefix_skills,
            safety=safety,
            on_step=lambda o, a: prefix.append((o, a, "policy")),
            on_subtask_end=lambda name: marks.append((name, len(prefix) - 1)),
        )
    else:
        obs, ok = run_expert_prefix(
            robot,
            obs,
            idx,
            on_step=lambda o, a: prefix.append((o, a, "demo")),
            on_subtask_end=lambda name: marks.append((name, len(prefix) - 1)),
        )
        hold = prefix[-1][1] if prefix else Action(qpos=obs.qpos.copy(), spec=robot.spec)
        safety.reset(hold.qpos)
    if not ok:
        return _Recorded(CorrectedRollout(seed, False, 0, prefix_ok=False))
    run = _roll_out(robot, skill, obs, safety, hold, limit, sub.done, (), seed, on_step)
    rollout = CorrectedRollout(seed, run.success, len(run.own))
    if run.success:
        return _Recorded(rollout)
    t, corrections = _take_over(
        rng, len(run.own), lambda t: _expert_finishes(robot, run.snapshots[t], [sub], sub.done, seed, on_step)[0]
    )
    rollout.takeover_step = t
    if not corrections:
        return _Recorded(rollout)
    rollout.corrected = True
    steps = prefix + [(o, a, "policy") for o, a in run.own[:t]] + [(o, a, "correction") for o, a in corrections]
    return _Recorded(rollout, steps, [*marks, (sub.name, len(steps) - 1)])


def _corrected_whole_rollout(
    robot: Any,
    skill: Skill,
    seed: int,
    rng: np.random.Generator,
    timeout_s: float | None,
    on_step: StepProbe | None,
) -> _Recorded:
    """``_corrected_rollout`` for an end-to-end skill: from the reset until the task succeeds; a
    takeover finishes the stage the rollout was in at that step and every later one."""
    subs = robot.task.subtasks()
    limit = int(round((timeout_s if timeout_s is not None else robot.task.max_steps * DT) / DT))
    obs = robot.reset(seed)
    safety = SafetyFilter(robot.spec)
    hold = Action(qpos=obs.qpos.copy(), spec=robot.spec)
    safety.reset(hold.qpos)
    run = _roll_out(robot, skill, obs, safety, hold, limit, robot.task.success, subs, seed, on_step)
    rollout = CorrectedRollout(seed, run.success, len(run.own))
    if run.success:
        return _Recorded(rollout)
    ends: list[tuple[str, int]] = []

    def finish(t: int) -> list[tuple[Observation, Action]]:
        left = subs[run.stage_at[t] :]
        steps, ends[:] = _expert_finishes(robot, run.snapshots[t], left, robot.task.success, seed, on_step)
        return steps

    t, corrections = _take_over(rng, len(run.own), finish)
    rollout.takeover_step = t
    if not corrections:
        return _Recorded(rollout)
    rollout.corrected = True
    steps = [(o, a, "policy") for o, a in run.own[:t]] + [(o, a, "correction") for o, a in corrections]
    kept = [(n, i) for n, i in run.marks if i < t] + [(n, t + i) for n, i in ends]
    return _Recorded(rollout, steps, kept)


@dataclass
class _PolicyRun:
    success: bool
    own: list[tuple[Observation, Action]] = field(default_factory=list)
    """Each policy step: the observation and the (filtered) action taken from it."""
    snapshots: list[Any] = field(default_factory=list)
    """The simulation before each policy step (where a takeover restarts)."""
    stage_at: list[int] = field(default_factory=list)
    """Stages passed before each policy step."""
    marks: list[tuple[str, int]] = field(default_factory=list)
    """Each stage passed, and the policy step it was passed on."""


def _roll_out(
    robot: Any,
    skill: Skill,
    obs: Observation,
    safety: SafetyFilter,
    hold: Action,
    limit: int,
    goal: Callable[[Any], bool],
    stages: Sequence[Any],
    seed: int,
    on_step: StepProbe | None,
) -> _PolicyRun:
    """The policy from ``obs`` until ``goal`` has held ``HOLD_STEPS`` steps or ``limit`` steps
    pass, as in a tree: it moves only the arms it declares (the rest hold their last command),
    through the executive's safety filter. ``stages`` (subtasks) are followed in order, each
    passed the first time its predicate holds."""
    skill.policy.reset(NoArgs())
    run = _PolicyRun(False)
    stage, held = 0, 0
    for _ in range(limit):
        run.snapshots.append(robot.snapshot())
        run.stage_at.append(stage)
        action = hold = safety(restrict_to_arms(skill.policy.act(obs), skill.spec.arms, hold, robot.spec))
        run.own.append((obs, action))
        robot.act(action)
        obs = robot.observe()
        while stage < len(stages) and stages[stage].done(obs.sim):
            run.marks.append((stages[stage].name, len(run.own) - 1))
            stage += 1
        holds = bool(goal(obs.sim))
        held = held + 1 if holds else 0
        if on_step is not None:
            on_step(seed, obs, holds)
        if held >= HOLD_STEPS:  # held for 0.2 s: a flickering contact is not a success
            run.success = True
            break
    return run


def _take_over(
    rng: np.random.Generator, n: int, finish: Callable[[int], list[tuple[Observation, Action]]]
) -> tuple[int, list[tuple[Observation, Action]]]:
    """The expert's correction from a uniformly drawn step of an ``n``-step failed rollout:
    ``(step, finish(step))``. A late failure may be past saving (a dropped cube): each failed
    takeover tries again from half as far in, up to ``TAKEOVER_TRIES`` points, so the states kept
    are the latest the expert can still recover; an empty correction if none worked."""
    t = int(rng.integers(0, n))
    for attempt in range(TAKEOVER_TRIES):
        corrections = finish(t)
        if corrections or t == 0 or attempt == TAKEOVER_TRIES - 1:
            return t, corrections
        log.debug("the expert could not finish from step %d; trying step %d", t, t // 2)
        t //= 2
    return t, []


def _expert_finishes(
    robot: Any,
    snapshot: Any,
    subs: Sequence[Any],
    goal: Callable[[Any], bool],
    seed: int,
    on_step: StepProbe | None,
) -> tuple[list[tuple[Observation, Action]], list[tuple[str, int]]]:
    """The scripted expert's steps from ``snapshot`` through each of ``subs`` in turn (each until
    done and settled, as in the demonstrations), with the index of the step each ends on; empty if
    one of them does not finish within its timeout or ``goal`` does not hold at the end."""
    controllers = robot.task.controllers()
    steps: list[tuple[Observation, Action]] = []
    ends: list[tuple[str, int]] = []
    obs = robot.restore(snapshot)
    for sub in subs:
        obs, done = run_expert_subtask(
            robot,
            obs,
            sub,
            controllers[sub.name],
            on_step=lambda o, a: steps.append((o, a)),
            on_observe=None if on_step is None else (lambda o: on_step(seed, o, bool(goal(o.sim)))),
        )
        if not done:
            return [], []
        if steps:
            ends.append((sub.name, len(steps) - 1))
    assert obs.sim is not None
    if not steps or not goal(obs.sim):  # nothing left to do, or done without reaching the goal
        return [], []
    return steps, ends


@dataclass
class PrefixDemo:
    """One attempt of ``collect_prefix_demos``: the seed, whether the prefix skills handed over,
    whether the expert then finished the subtask, and the episode written (None if not kept)."""

    seed: int
    prefix_ok: bool
    done: bool
    steps: int = 0
    episode: str | None = None


def collect_prefix_demos(
    prefix: Sequence[Skill],
    task: str,
    subtask: str,
    seeds: Sequence[int],
    out_dir: str | Path,
    *,
    cameras: Sequence[str],
    image_size: tuple[int, int] = (240, 320),
    compress: str = "jpeg",
    episodes: int | None = None,
    on_attempt: Callable[[PrefixDemo], None] | None = None,
) -> list[PrefixDemo]:
    """Demonstrations of ``subtask`` that start where a tree of the ``prefix`` skills (one per
    earlier subtask) hands over: the skills run as in a tree (``run_skill_prefix``), then the
    scripted expert does the subtask from that state until it is done and settled. Each kept
    episode marks the prefix's steps as policy steps (never imitated) and the expert's as
    demonstration, so training on the subtask sees the start states the tree gives it, not only
    the expert prefix's. Stops after ``episodes`` kept (default: one attempt per seed)."""
    from hardware.sim.robot import SimRobot, SimulationDiverged

    robot = SimRobot(task, seed=int(seeds[0]), cameras=with_prefix_cameras(cameras, prefix), image_size=image_size)
    subs = robot.task.subtasks()
    names = [x.name for x in subs]
    if subtask not in names:
        raise ValueError(f"task {task!r} has no subtask {subtask!r}; its subtasks are {names}")
    idx = names.index(subtask)
    check_prefix(prefix, names, subtask, empty_means_expert=False)  # these demos exist for the skills' hand-over
    controllers = robot.task.controllers()
    out: list[PrefixDemo] = []
    kept = 0
    try:
        for seed in seeds:
            if episodes is not None and kept >= episodes:
                break
            try:
                ok, done, steps, marks = _prefix_then_expert(robot, int(seed), prefix, subs[idx], controllers[subtask])
            except SimulationDiverged as exc:
                log.warning("seed %d: %s; no episode kept", seed, exc)
                ok, done, steps, marks = False, False, [], []
            attempt = PrefixDemo(int(seed), ok, done, len(steps))
            if ok and done and len(steps) > (marks[-1][1] + 1 if marks else 0):
                attempt.episode = str(
                    _write(out_dir, task, steps, [*marks, (subtask, len(steps) - 1)], tuple(cameras), compress)
                )
                kept += 1
            out.append(attempt)
            if on_attempt is not None:
                on_attempt(attempt)
    finally:
        for s in prefix:
            s.policy.close()
        robot.disconnect()
    return out


def _prefix_then_expert(
    robot: Any, seed: int, prefix: Sequence[Skill], sub: Any, ctrl: Any
) -> tuple[bool, bool, list[tuple[Observation, Action, str]], list[tuple[str, int]]]:
    """One seed of ``collect_prefix_demos``: (prefix handed over, expert done, steps, marks)."""
    steps: list[tuple[Observation, Action, str]] = []
    marks: list[tuple[str, int]] = []
    obs, ok, _ = run_skill_prefix(
        robot,
        robot.reset(seed),
        prefix,
        on_step=lambda o, a: steps.append((o, a, "policy")),
        on_subtask_end=lambda name: marks.append((name, len(steps) - 1)),
    )
    done = False
    if ok:
        _, done = run_expert_subtask(robot, obs, sub, ctrl, on_step=lambda o, a: steps.append((o, a, "demo")))
    return ok, done, steps, marks


def _write(
    out_dir: str | Path,
    task: str,
    steps: list[tuple[Observation, Action, str]],
    marks: list[tuple[str, int]],
    cameras: tuple[str, ...],
    compress: Any,
) -> Path:
    from hardware.episodes import EpisodeWriter

    with EpisodeWriter(out_dir, task, cameras=cameras, compress=compress, sim=True, durable=False) as w:
        ends = {i: n for n, i in marks}
        for i, (o, a, source) in enumerate(steps):
            w.add(o, a, source=source)
            if i in ends:
                w.mark_subtask_end(ends[i])
    return w.path
