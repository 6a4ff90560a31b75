"""Demonstration collection in simulation: the scripted experts recorded through the episode writer.

Each attempt resets the simulated robot to the next seed, rolls the task's expert out, and
records every (observation, action) step; the expert's subtask boundaries become the episode's
subtask marks. Only successful rollouts are kept (a failed one's file is discarded); the summary
says how many failed and with which seeds.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hardware.episodes import Compress, EpisodeWriter
from hardware.interface import CAMERA_NAMES, Action, Observation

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
) -> CollectSummary:
    """Record ``episodes`` successful expert demonstrations of ``task`` into ``out_dir``.

    Seeds ``seed, seed + 1, ...`` are tried until enough succeed or ``max_attempts`` (default
    2 x episodes + 5) have been made.
    """
    from hardware.sim.robot import SimRobot

    if episodes <= 0:
        raise ValueError(f"episodes must be positive, got {episodes}")
    limit = 2 * episodes + 5 if max_attempts is None else max_attempts
    summary = CollectSummary(task)
    robot = SimRobot(task, seed=seed, cameras=tuple(cameras), image_size=image_size, render=bool(cameras))
    instruction = robot.task.instruction
    with robot:
        for attempt in range(limit):
            if len(summary.kept) >= episodes:
                break
            s = seed + attempt
            robot.reset(s)
            writer = EpisodeWriter(
                out_dir,
                task=task,
                instruction=instruction,
                fps=1.0 / robot.spec.dt,
                spec=robot.spec,
                cameras=tuple(cameras),
                compress=compress,
                sim=True,
            )
            recorder = _Recorder(writer)
            try:
                result = robot.rollout_expert(max_steps=max_steps, on_step=recorder)
            except BaseException:
                writer.discard()
                raise
            if result.success and len(writer) > 0:
                recorder.finish()
                summary.kept.append(writer.close())
                log.info("seed %d: success in %d steps -> %s", s, result.steps, summary.kept[-1].name)
            else:
                writer.discard()
                summary.failed_seeds.append(s)
                log.info("seed %d: expert failed after %d steps; episode discarded", s, result.steps)
            summary.steps.append(result.steps)
            if on_episode is not None:
                on_episode(s, result.success, result.steps)
    if len(summary.kept) < episodes:
        log.warning("kept %d of %d episodes after %d attempts", len(summary.kept), episodes, limit)
    return summary
