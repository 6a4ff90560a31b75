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
from hardware.sim.sweep import SeedJob, SeedResult, run_sweep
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


LibrarySource = SkillLibrary | Callable[[], SkillLibrary]
"""A library, or a picklable function that builds one (what worker processes need)."""


@dataclass
class TaskEvalJob(SeedJob):
    """One seed of the task's tree on a ``SimRobot`` (a sweep job: built once per worker)."""

    library: LibrarySource
    task: str
    cameras: tuple[str, ...] = ("cam_high",)
    image_size: tuple[int, int] = (240, 320)
    render: bool = True
    tree: Any = None
    """The tree to run: a ``TreeSpec`` (default: the task's AMN tree)."""
    max_seconds: float | None = None

    def setup(self) -> None:
        from hardware.sim.robot import SimRobot

        self._library = self.library if isinstance(self.library, SkillLibrary) else self.library()
        # lazy: each camera renders only when a skill reads it (a chunked policy: once per chunk)
        self._robot = SimRobot(
            self.task, seed=0, cameras=self.cameras, image_size=self.image_size, render=self.render, lazy_images=True
        )
        self._robot.connect()
        self._tree = self.tree if self.tree is not None else task_tree(self.task)
        robot = self._robot
        self._limit = self.max_seconds if self.max_seconds is not None else 1.5 * robot.task.max_steps * robot.spec.dt

    def run(self, seed: int) -> TaskOutcome:
        from robomatch_bt.executive import Executive
        from robomatch_bt.result import interruption

        robot = self._robot
        t0 = time.perf_counter()
        robot.reset(int(seed))
        watch = _StageWatch(robot)
        ex = Executive(watch, self._library, dt=robot.spec.dt, lockstep=True)
        result = ex.run(self._tree, instruction=robot.task.instruction, max_seconds=self._limit)
        if result.status == "INTERRUPTED":  # Ctrl-C or SIGTERM: the executive held the robot; stop the evaluation too
            raise interruption(result.interrupted_by)
        final = watch.last if watch.last is not None else robot.observe()
        assert final.sim is not None
        ordered: dict[str, bool] = {}
        ok = True
        for s in watch.stages:
            ok = ok and watch.reached[s.name]
            ordered[s.name] = ok
        success = result.status == "SUCCESS" and bool(robot.task.success(final.sim))
        # an exception that is not the physics giving way is the evaluation's failure, not the skills'
        crashed = result.error_type not in (None, "SimulationDiverged")
        return TaskOutcome(
            int(seed),
            success,
            "ERROR" if crashed else result.status,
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

    def close(self) -> None:
        robot = getattr(self, "_robot", None)
        if robot is not None:
            robot.disconnect()

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_")}


def failed_outcome(task: str, seed: int, error: str) -> TaskOutcome:
    """The outcome of a seed that could not run to its end (an exception, a dead worker)."""
    from hardware.sim.tasks import get_task

    stages = {s.name: False for s in get_task(task).stages()}
    return TaskOutcome(int(seed), False, "ERROR", stages, reason=error)


def evaluate_task(
    library: LibrarySource,
    task: str,
    seeds: Sequence[int],
    *,
    cameras: Sequence[str] = ("cam_high",),
    image_size: tuple[int, int] = (240, 320),
    render: bool = True,
    tree: Any = None,
    max_seconds: float | None = None,
    on_episode: Callable[[TaskOutcome], None] | None = None,
    workers: int = 1,
    ray: str | None = None,
    threads: int = 1,
) -> list[TaskOutcome]:
    """Run the task's tree (or ``tree``, a ``TreeSpec``) on every seed; outcomes in seed order (see
    the module docstring). ``workers > 1`` or ``ray`` spread the seeds over worker processes; then
    ``library`` must be a picklable function that builds it (e.g. ``functools.partial(load_library,
    "trained", task)``). Per-seed outcomes do not depend on the backend."""
    job = TaskEvalJob(library, task, tuple(cameras), image_size, render, tree, max_seconds)

    def report(r: SeedResult) -> None:
        if on_episode is not None:
            on_episode(as_outcome(r))

    def as_outcome(r: SeedResult) -> TaskOutcome:
        if r.ok:
            o: TaskOutcome = r.value
            log.info("seed %d: %s (%s)", o.seed, "success" if o.success else "failure", o.reason)
            return o
        return failed_outcome(task, r.seed, r.error or "")

    results = run_sweep(job, seeds, workers=workers, ray=ray, threads=threads, on_result=report)
    return [as_outcome(r) for r in results]


def summarise(task: str, skills: str, outcomes: list[TaskOutcome]) -> dict[str, Any]:
    """Per-stage and whole-task rates with Wilson 95% intervals, and every seed's outcome."""
    n = len(outcomes)
    stages: list[dict[str, Any]] = []
    from hardware.sim.tasks import get_task

    subtask_of = {s.name: s.subtask for s in get_task(task).stages()}
    names = list(outcomes[0].stages) if outcomes else []
    for name in names:
        k = sum(o.stages[name] for o in outcomes)
        stages.append(
            {
                "stage": name,
                "subtask": subtask_of.get(name),
                "successes": k,
                "n": n,
                "rate": k / n,
                "ci95": list(wilson_interval(k, n)),
            }
        )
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
        "| stage | subtask | successes | rate | 95% CI |",
        "| --- | --- | --- | --- | --- |",
    ]
    for s in summary["stages"]:
        lo, hi = s["ci95"]
        lines.append(
            f"| {s['stage']} | {s.get('subtask') or ''} | {s['successes']}/{s['n']} | {100 * s['rate']:.0f}% "
            f"| {100 * lo:.0f}-{100 * hi:.0f}% |"
        )
    lo, hi = summary["success_ci95"]
    lines.append(
        f"| **whole task** | | {summary['successes']}/{summary['n']} | {100 * summary['success_rate']:.0f}% "
        f"| {100 * lo:.0f}-{100 * hi:.0f}% |"
    )
    return "\n".join(lines) + "\n"


def plot_stages(summary: dict[str, Any], path: str | Path) -> Path:
    """A bar chart of success after each stage with its interval (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [f"{s['stage']}\n({s['subtask']})" if s.get("subtask") else s["stage"] for s in summary["stages"]]
    names.append("whole task")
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
