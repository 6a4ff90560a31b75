"""Whole-task evaluation through the behaviour tree: success after each stage, per seed.

For every seed the task's own tree (its subtasks in sequence, each a skill of the library: learned
policies ended by their learned checkers, or scripted experts) runs on a fresh ``SimRobot`` in
lockstep. The task's stage predicates (ground truth) are read at every control step; a stage
counts when it held at some step and every earlier stage counted, the paper's "success after
each stage" (Table III form). The whole task succeeds when the tree ends SUCCESS and the task's
final success holds at the end. Rates come with Wilson 95% intervals.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from hardware.interface import Observation, RobotWrapper
from skills.evaluate import wilson_interval
from skills.library import SkillLibrary

log = logging.getLogger(__name__)


@dataclass
class TaskOutcome:
    seed: int
    success: bool
    tree_status: str
    stages: dict[str, bool]
    """Stage name -> reached (in order: a stage after a missed one never counts)."""
    subtasks: list[dict[str, Any]] = field(default_factory=list)
    """What ran: skill, status, policy and checker kinds, ticks."""
    ticks: int = 0
    seconds: float = 0.0
    reason: str = ""


class _StageWatch(RobotWrapper):
    """Reads the task's stage predicates on every observation (simulation ground truth)."""

    def __init__(self, robot: Any) -> None:
        super().__init__(robot)
        self.stages = robot.task.stages()
        self.reached = {s.name: False for s in self.stages}
        self.last: Observation | None = None

    def observe(self) -> Observation:
        obs = self.robot.observe()
        if obs.sim is not None:
            for s in self.stages:
                if not self.reached[s.name] and s.predicate(obs.sim):
                    self.reached[s.name] = True
        self.last = obs
        return obs


def task_tree(task: str) -> Any:
    """The task's AMN tree: its subtasks' skills in sequence."""
    from hardware.sim.tasks import get_task
    from robomatch_bt.compose import sequence, skill

    return sequence(*[skill(s.name) for s in get_task(task).subtasks()])


def evaluate_task(
    library: SkillLibrary,
    task: str,
    seeds: Sequence[int],
    *,
    cameras: Sequence[str] = ("cam_high",),
    image_size: tuple[int, int] = (240, 320),
    render: bool = True,
    tree: Any = None,
    max_seconds: float | None = None,
    on_episode: Callable[[TaskOutcome], None] | None = None,
) -> list[TaskOutcome]:
    """Run the task's tree (or ``tree``) on every seed; see the module docstring."""
    from hardware.sim.robot import SimRobot
    from robomatch_bt.executive import Executive

    robot = SimRobot(task, seed=int(seeds[0]), cameras=tuple(cameras), image_size=image_size, render=render)
    tree = tree if tree is not None else task_tree(task)
    limit = max_seconds if max_seconds is not None else 1.5 * robot.task.max_steps * robot.spec.dt
    outcomes: list[TaskOutcome] = []
    with robot:
        for seed in seeds:
            t0 = time.perf_counter()
            robot.reset(int(seed))
            watch = _StageWatch(robot)
            ex = Executive(watch, library, dt=robot.spec.dt, lockstep=True)
            result = ex.run(tree, instruction=robot.task.instruction, max_seconds=limit)
            final = watch.last if watch.last is not None else robot.observe()
            assert final.sim is not None
            ordered: dict[str, bool] = {}
            ok = True
            for s in watch.stages:
                ok = ok and watch.reached[s.name]
                ordered[s.name] = ok
            success = result.status == "SUCCESS" and bool(robot.task.success(final.sim))
            outcome = TaskOutcome(
                int(seed),
                success,
                result.status,
                ordered,
                [
                    {
                        "skill": r.skill,
                        "status": r.status,
                        "policy": r.policy,
                        "checker": r.checker,
                        "ticks": [r.start_tick, r.end_tick],
                        "reason": r.reason,
                    }
                    for r in result.subtasks
                ],
                result.ticks,
                time.perf_counter() - t0,
                result.reason,
            )
            outcomes.append(outcome)
            log.info("seed %d: %s (%s)", seed, "success" if success else "failure", result.reason)
            if on_episode is not None:
                on_episode(outcome)
    return outcomes


def summarise(task: str, skills: str, outcomes: list[TaskOutcome]) -> dict[str, Any]:
    """Per-stage and whole-task rates with Wilson 95% intervals, and every seed's outcome."""
    n = len(outcomes)
    stages: list[dict[str, Any]] = []
    names = list(outcomes[0].stages) if outcomes else []
    for name in names:
        k = sum(o.stages[name] for o in outcomes)
        stages.append({"stage": name, "successes": k, "n": n, "rate": k / n, "ci95": list(wilson_interval(k, n))})
    k = sum(o.success for o in outcomes)
    kinds = sorted({(s["skill"], s["policy"], s["checker"]) for o in outcomes for s in o.subtasks})
    return {
        "task": task,
        "skills": skills,
        "n": n,
        "successes": k,
        "success_rate": k / n if n else float("nan"),
        "success_ci95": list(wilson_interval(k, n)),
        "stages": stages,
        "ran": [{"skill": a, "policy": b, "checker": c} for a, b, c in kinds],
        "outcomes": [asdict(o) for o in outcomes],
    }


def markdown_table(summary: dict[str, Any]) -> str:
    """The per-stage table in Markdown (stage, successes / N, rate, Wilson 95%)."""
    lines = [
        f"**{summary['task']}** with `{summary['skills']}` skills, {summary['n']} seeds",
        "",
        "| stage | successes | rate | 95% CI |",
        "| --- | --- | --- | --- |",
    ]
    for s in summary["stages"]:
        lo, hi = s["ci95"]
        lines.append(
            f"| {s['stage']} | {s['successes']}/{s['n']} | {100 * s['rate']:.0f}% | {100 * lo:.0f}-{100 * hi:.0f}% |"
        )
    lo, hi = summary["success_ci95"]
    lines.append(
        f"| **whole task** | {summary['successes']}/{summary['n']} | {100 * summary['success_rate']:.0f}% "
        f"| {100 * lo:.0f}-{100 * hi:.0f}% |"
    )
    return "\n".join(lines) + "\n"


def plot_stages(summary: dict[str, Any], path: str | Path) -> Path:
    """A bar chart of success after each stage with its interval (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s["stage"] for s in summary["stages"]] + ["whole task"]
    rates = [s["rate"] for s in summary["stages"]] + [summary["success_rate"]]
    cis = [s["ci95"] for s in summary["stages"]] + [summary["success_ci95"]]
    err = [[r - c[0] for r, c in zip(rates, cis, strict=True)], [c[1] - r for r, c in zip(rates, cis, strict=True)]]
    fig, ax = plt.subplots(figsize=(1.4 * len(names) + 1.5, 3.4))
    ax.bar(range(len(names)), rates, yerr=err, capsize=4, color="#4c72b0")
    ax.set_xticks(range(len(names)), names, rotation=20, ha="right")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success after stage")
    ax.set_title(f"{summary['task']} ({summary['skills']}), N={summary['n']}")
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    p = Path(path)
    fig.savefig(p, dpi=100)
    plt.close(fig)
    return p
