"""What a run returns: ``RunResult`` (how it ended, what ran, how long the steps took)."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, Field

from robomatch_bt.context import SubtaskRecord
from robomatch_bt.transitions import TransitionEvent

RunStatus = Literal["SUCCESS", "FAILURE", "INTERRUPTED"]


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived (a process manager, ``kill``, a CI timeout); it unwinds like Ctrl-C."""

    signal_name = "SIGTERM"


def interruption(signal_name: str | None) -> KeyboardInterrupt:
    """What to raise for a run interrupted by ``signal_name`` so that the program around it stops
    too (the executive catches the interrupt to stop the robot and returns INTERRUPTED)."""
    return Terminated("SIGTERM") if signal_name == "SIGTERM" else KeyboardInterrupt()


class RunResult(BaseModel):
    """How a run ended and what ran."""

    status: RunStatus
    reason: str = ""
    ticks: int = 0
    sim_time: float = 0.0
    wall_time: float = 0.0
    subtasks: list[SubtaskRecord] = Field(default_factory=list)
    replans: int = 0
    transitions_file: str | None = None
    run_id: str = ""
    instruction: str | None = None
    lockstep: bool = True
    failed_node: str | None = None
    tick_ms: dict[str, float] = Field(default_factory=dict)
    """Control-step durations (observe + tick + act), ms: p50, p95, p99, max."""
    missed_deadlines: int = 0
    """Real-time mode: control steps that overran the period."""
    safety_clamped_steps: int = 0
    interrupted_by: str | None = None
    """For an INTERRUPTED run: the signal, "SIGINT" (Ctrl-C) or "SIGTERM"."""
    error_type: str | None = None
    """For a run that ended on an exception outside the tree's nodes (a robot's, the executive's):
    its class name (``reason`` has its message). None when the tree itself ended the run."""
    transitions: list[TransitionEvent] = Field(default_factory=list, exclude=True)

    def summary(self) -> dict[str, Any]:
        """The JSON the CLI prints."""
        return self.model_dump(mode="json")

    def exit_code(self) -> int:
        """0 success, 1 failure, 130 interrupted by SIGINT, 143 by SIGTERM (the shell's 128 + N)."""
        if self.status == "INTERRUPTED":
            return 143 if self.interrupted_by == "SIGTERM" else 130
        return 0 if self.status == "SUCCESS" else 1


def percentiles_ms(samples_s: list[float]) -> dict[str, float]:
    """p50, p95, p99 and max of durations in seconds, in milliseconds (empty for no samples)."""
    if not samples_s:
        return {}
    arr = np.asarray(samples_s) * 1000.0
    p50, p95, p99 = np.percentile(arr, [50, 95, 99])
    return {
        "p50": round(float(p50), 4),
        "p95": round(float(p95), 4),
        "p99": round(float(p99), 4),
        "max": round(float(arr.max()), 4),
    }
