"""Demonstration collection in simulation: the scripted experts recorded through the episode writer.

Each attempt resets the simulated robot to the next seed, rolls the task's expert out, and
records every (observation, action) step; the expert's subtask boundaries become the episode's
subtask marks. Only successful rollouts are kept (a failed one's file is discarded); the summary
says how many failed and with which seeds.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hardware.atomic_file import write_json_atomic
from hardware.episodes import Compress, EpisodeWriter
from hardware.interface import CAMERA_NAMES, Action, Observation
from hardware.sim.rollout import rollout_expert
from hardware.sim.sweep import SeedJob, SeedResult, run_sweep

log = logging.getLogger(__name__)

EpisodeCallback = Callable[[int, bool, int], None]
"""Called after each attempt: (seed, success, steps)."""


@dataclass
class CollectSummary:
    task: str
    kept: list[Path] = field(default_factory=list)
    failed_seeds: list[int] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)

    @property
    def failed(self) -> int:
        return len(self.failed_seeds)


class _Recorder:
    """The rollout's step callback: records each step and marks subtask changes."""

    def __init__(self, writer: EpisodeWriter) -> None:
        self.writer = writer
        self.active: str | None = None

    def __call__(self, step: int, obs: Observation, action: Action, active: str) -> None:
        if self.active is not None and active != self.active:
            self.writer.mark_subtask_end(self.active)
        self.active = active
        self.writer.add(obs, action)

    def finish(self) -> None:
        last = self.writer.marks[-1][1] if self.writer.marks else -1
        if self.active is not None and len(self.writer) - 1 > last:
            self.writer.mark_subtask_end(self.active)


@dataclass
class CollectJob(SeedJob):
    """One seeded expert rollout recorded into ``out_dir`` (a sweep job: one simulator per worker).

    Workers share the directory safely: each episode claims its index by creating its temporary
    file exclusively, so two workers never write the same file."""

    task: str
    out_dir: str
    cameras: tuple[str, ...] = CAMERA_NAMES
    image_size: tuple[int, int] = (480, 640)
    compress: Compress = "none"
    max_steps: int | None = None

    def setup(self) -> None:
        from hardware.sim.robot import SimRobot

        self._robot = SimRobot(
            self.task, seed=0, cameras=self.cameras, image_size=self.image_size, render=bool(self.cameras)
        )
        self._robot.connect()

    def run(self, seed: int) -> tuple[bool, int, str | None]:
        """(expert succeeded, steps, path of the kept episode or None)."""
        robot = self._robot
        robot.reset(seed)
        writer: EpisodeWriter | None = None
        try:  # an interrupt (SIGTERM from the sweep) anywhere in here drops the half episode
            writer = EpisodeWriter(
                self.out_dir,
                task=self.task,
                instruction=robot.task.instruction,
                fps=1.0 / robot.spec.dt,
                spec=robot.spec,
                cameras=self.cameras,
                compress=self.compress,
                sim=True,
            )
            recorder = _Recorder(writer)
            result = rollout_expert(robot, max_steps=self.max_steps, on_step=recorder, finish_motion=True)
            if result.success and len(writer) > 0:
                recorder.finish()
                path = writer.close()
                log.info("seed %d: success in %d steps -> %s", seed, result.steps, path.name)
                return True, result.steps, str(path)
        except BaseException:
            if writer is not None and not writer.path.exists():
                writer.discard()
            raise
        writer.discard()
        log.info("seed %d: expert failed after %d steps; episode discarded", seed, result.steps)
        return False, result.steps, None

    def close(self) -> None:
        robot = getattr(self, "_robot", None)
        if robot is not None:
            robot.disconnect()

    def __getstate__(self) -> dict[str, object]:
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}


JOURNAL = "collect.journal.json"
"""Each finished attempt of a collection in its folder (seed, success, steps, episode file),
rewritten after every attempt, so an interrupted collection can go on (``collect(resume=True)``)."""


def _read_journal(out_dir: Path) -> dict[int, tuple[bool, int, str | None]]:
    """The attempts an earlier collection into ``out_dir`` recorded, each success's episode still
    on disk; every other file in the folder that looks like an episode (the one being written
    when it stopped) is deleted. {} if there is no readable journal."""
    from hardware.episodes import list_episodes

    try:
        rows = json.loads((out_dir / JOURNAL).read_text())["attempts"]
        done = {int(r["seed"]): (bool(r["success"]), int(r["steps"]), r["episode"]) for r in rows}
    except (OSError, ValueError, KeyError, TypeError):
        done = {}
    done = {s: v for s, v in done.items() if not v[0] or (v[2] is not None and Path(v[2]).is_file())}
    kept = {Path(v[2]).name for v in done.values() if v[2]}
    for path in [*list_episodes(out_dir), *out_dir.glob(".episode_*.tmp")]:
        if path.name not in kept:
            path.unlink()
    return done


def _write_journal(out_dir: Path, results: list[SeedResult]) -> None:
    rows = [
        {"seed": r.seed, "success": bool(r.value[0]), "steps": int(r.value[1]), "episode": r.value[2]}
        for r in sorted(results, key=lambda r: r.seed)
        if r.ok
    ]
    write_json_atomic(out_dir / JOURNAL, {"attempts": rows})


def collect(
    task: str,
    episodes: int,
    out_dir: str | os.PathLike[str],
    seed: int = 0,
    cameras: Sequence[str] = CAMERA_NAMES,
    image_size: tuple[int, int] = (480, 640),
    compress: Compress = "none",
    max_attempts: int | None = None,
    max_steps: int | None = None,
    on_episode: EpisodeCallback | None = None,
    workers: int = 1,
    ray: str | None = None,
    resume: bool = False,
) -> CollectSummary:
    """Record ``episodes`` successful expert demonstrations of ``task`` into ``out_dir``.

    Seeds ``seed, seed + 1, ...`` are tried until enough succeed or ``max_attempts`` (default
    2 x episodes + 5) have been made. With ``workers > 1`` (or ``ray``) the seeds run side by side
    into the same directory; the episodes kept are those of the first ``episodes`` successful
    seeds, as in a serial run (a worker that finished a later seed meanwhile has its surplus
    episode removed).

    Every finished attempt is recorded in the folder's ``JOURNAL``; with ``resume`` the attempts
    it holds are not made again (a seed's demonstration is the same every time), the episode being
    written when the earlier run stopped is deleted, and the result is the one a run in one go
    gives.
    """
    if episodes <= 0:
        raise ValueError(f"episodes must be positive, got {episodes}")
    limit = 2 * episodes + 5 if max_attempts is None else max_attempts
    summary = CollectSummary(task)
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    job = CollectJob(task, str(out_dir), tuple(cameras), image_size, compress, max_steps)
    seeds = range(seed, seed + limit)
    earlier = _read_journal(root) if resume else {}
    finished = [SeedResult(s, earlier[s]) for s in seeds if s in earlier]
    if finished:
        log.info("%d attempts already made (%s); going on", len(finished), root / JOURNAL)

    def successes(done: list[SeedResult]) -> int:
        return sum(1 for r in done if r.ok and r.value[0])

    before = list(finished)

    def enough(done: list[SeedResult]) -> bool:
        return successes(before) + successes(done) >= episodes

    def report(r: SeedResult) -> None:
        finished.append(r)
        _write_journal(root, finished)
        if on_episode is not None:
            on_episode(r.seed, bool(r.ok and r.value[0]), int(r.value[1]) if r.ok else 0)

    pending = [s for s in seeds if s not in earlier]
    if successes(before) < episodes and pending:
        run_sweep(job, pending, workers=workers, ray=ray, until=enough, on_result=report)
    results = sorted(finished, key=lambda r: r.seed)
    crashed = [r for r in results if not r.ok]
    for r in results:
        if r.ok and r.value[0] and len(summary.kept) < episodes:
            summary.kept.append(Path(r.value[2]))
        elif r.ok and r.value[0]:  # a later seed finished while the first N were still running
            Path(r.value[2]).unlink(missing_ok=True)
            continue
        else:
            summary.failed_seeds.append(r.seed)
        summary.steps.append(int(r.value[1]) if r.ok else 0)
    (root / JOURNAL).unlink(missing_ok=True)  # finished: the folder holds only its episodes
    if crashed and len(crashed) == len(results):
        raise RuntimeError(f"every collection attempt failed; the first: seed {crashed[0].seed}: {crashed[0].error}")
    for r in crashed:
        log.warning("seed %d could not be collected: %s", r.seed, r.error)
    if len(summary.kept) < episodes:
        log.warning("kept %d of %d episodes after %d attempts", len(summary.kept), episodes, limit)
    return summary
