"""What an experiment does: the methods a table compares, its budget, and the ``robomatch`` commands
that produce it, each marked ``done``, ``resume`` or ``pending`` from what its work folder holds.

Work folder layout (``ExperimentConfig.out``)::

    experiment.json            the budget and every step's wall time (``robomatch_bt.experiments.run``)
    data/<task>/               demonstrations (collected into data/<task>.partial, renamed when complete)
    skills/<method>/<skill>/   one trained skill per subtask, or <task>_e2e for an end-to-end method
    eval/<method>[_<S>s].json  ``robomatch eval`` whole-task reports (+ .md, .png); _<S>s: --eval-seconds S
    eval/<method>.<subtask>[_<S>s].json  table5: each skill alone from the scripted expert's prefix
    aggregate/<method>+agg<R>/<skill>/  with --rounds R: ``robomatch aggregate``'s rounds of one skill;
                               the last round's skill is copied to skills/<method>+agg<R>/<skill>
    logs/<step>.log            each command's standard output

A training is done when its ``skill.json`` exists and its trainer's ``train_state.json`` reached
the steps asked for; a ``train_state.json`` short of them is resumed exactly (``train --resume``).
An evaluation is done when its report holds exactly the seeds asked for and is newer than its
skills; a report with some of them is continued (``eval --resume``). An aggregation is done when
its final skill was copied; before, it goes on (``aggregate --resume``).
"""

from __future__ import annotations

import json
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from robomatch_bt.experiments import paper
from robomatch_bt.experiments.methods import (
    AGGREGATE_FIRST_SEED,
    DEFAULT_CAMERAS,
    DEFAULT_IMAGE_SIZE,
    DEFAULT_PRESET,
    FIRST_EVAL_SEED,
    METHODS,
    TASKS,
    Method,
    aggregated,
    recipe_flags,
)

Table = Literal["table3", "table5"]
Status = Literal["done", "resume", "pending"]
StepKind = Literal["collect", "train", "aggregate", "eval", "eval_skill"]
RoundKeep = Literal["best", "last"]
RoundPrefix = Literal["expert", "tree"]


class ExperimentError(Exception):
    """An experiment that cannot run as asked; the message says what to change."""


STATE_FILE = "experiment.json"
BUDGET_FIELDS = ("table", "task", "demos", "steps", "preset", "cameras", "image_size", "seed")
"""The settings that fix an experiment's data and weights: another value needs another work folder."""


class ExperimentConfig(BaseModel):
    """One table on one task: its budget (``BUDGET_FIELDS``) and how to run it."""

    model_config = ConfigDict(frozen=True)

    table: Table
    task: str
    demos: int = Field(gt=0, description="scripted-expert demonstrations, collected from seed `seed` on")
    steps: int = Field(gt=0, description="training steps per per-subtask skill (end-to-end: times the subtasks)")
    preset: str = DEFAULT_PRESET
    cameras: tuple[str, ...]
    image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE
    seed: int = 0
    seeds: tuple[int, ...] = Field(description="unseen evaluation seeds")
    methods: tuple[str, ...] = ()
    """Method keys to run (empty: all of the table's)."""
    out: Path
    results: Path = Path("docs/results")
    workers: int | None = None
    threads: int | None = None
    backend: str | None = None
    """``robomatch eval --backend`` of every evaluation (None: eval's default); outside the budget."""
    eval_seconds: float | None = None
    """Robot seconds per evaluated run (None: ``robomatch eval``'s default, 1.5 x the task's step limit),
    and per whole-task aggregation rollout of an end-to-end policy (None: the task's step limit)."""
    rounds: int = Field(default=0, ge=0)
    """Data-aggregation rounds after behaviour cloning (0: none). Each per-subtask method then also
    gets a row ``<key>+agg<R>``: its skills rolled out ``round_episodes`` times a round, the scripted
    expert finishing every failed rollout, fine-tuned ``round_steps`` steps on all the data. Outside
    the budget: the behaviour-cloned skills are the same, the aggregated ones are extra rows."""
    round_episodes: int = Field(default=30, gt=0)
    round_steps: int = Field(default=1500, gt=0)
    round_subtasks: tuple[str, ...] = ()
    """The subtasks whose skills go through the rounds (empty: every one); the others' skills enter
    the aggregated row as behaviour cloning left them (``aggregate --rounds 0``)."""
    round_prefix: RoundPrefix = "tree"
    """Where a later subtask's aggregation rollouts start: the scripted expert's prefix (the state its
    demonstrations start from), or where the row's own tree hands over (its earlier subtasks'
    aggregated skills run first, ``aggregate --prefix-skills``), the states the whole task meets."""
    round_keep: RoundKeep = "best"
    """Which round's skill enters the aggregated row (``aggregate --keep``): the one whose rollouts
    on the aggregation seeds succeeded most (the last round's skill rolled out once more for it), or
    the last. Never chosen on the evaluation's seeds."""
    progress: bool = True

    def budget(self) -> dict[str, Any]:
        """The budget as JSON values (what ``experiment.json`` keeps and a rerun must match)."""
        dumped = self.model_dump(mode="json")
        return {k: dumped[k] for k in BUDGET_FIELDS}

    def selected(self) -> tuple[Method, ...]:
        """The behaviour-cloned methods this run covers, in table order."""
        every = METHODS[self.table]
        return tuple(m for m in every if not self.methods or m.key in self.methods)

    def aggregated(self, method: Method) -> Method | None:
        """``method``'s aggregated row with this run's ``rounds`` (None: no rounds)."""
        return aggregated(method, self.rounds) if self.rounds else None

    def method(self, key: str) -> Method:
        """A row by key: a table method or its aggregated row with this run's rounds."""
        for m in METHODS[self.table]:
            if m.key == key:
                return m
            agg = self.aggregated(m)
            if agg is not None and agg.key == key:
                return agg
        raise ExperimentError(f"{self.table} has no method {key!r}")

    def rounds_of(self, subtask: str) -> int:
        """Aggregation rounds of the skill for ``subtask`` in the aggregated rows (an end-to-end
        skill, ``<task>_e2e``, always has them)."""
        if subtask not in subtasks(self.task) or not self.round_subtasks or subtask in self.round_subtasks:
            return self.rounds
        return 0

    def round_steps_of(self, method: Method) -> int:
        """Fine-tuning steps a round gives each of ``method``'s skills: ``round_steps``, and an
        end-to-end policy that many for each subtask the tree's skills aggregate (the same budget)."""
        if not method.whole_task:
            return self.round_steps
        return self.round_steps * len(self.round_subtasks or subtasks(self.task))

    def aggregate_seeds(self) -> range:
        """Every aggregation rollout seed (the same for every method's skills), with ``round_keep``
        best the last round's skill's rollouts too."""
        rolled = self.rounds + (1 if self.rounds and self.round_keep == "best" else 0)
        return range(AGGREGATE_FIRST_SEED, AGGREGATE_FIRST_SEED + rolled * self.round_episodes)


def configure(
    table: Table,
    task: str,
    *,
    demos: int | None = None,
    steps: int | None = None,
    seeds: str | None = None,
    preset: str = DEFAULT_PRESET,
    cameras: tuple[str, ...] | None = None,
    image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE,
    methods: tuple[str, ...] = (),
    out: str | Path | None = None,
    results: str | Path = "docs/results",
    workers: int | None = None,
    threads: int | None = None,
    backend: str | None = None,
    eval_seconds: float | None = None,
    rounds: int = 0,
    round_episodes: int = 30,
    round_steps: int = 1500,
    round_subtasks: tuple[str, ...] = (),
    round_prefix: RoundPrefix = "tree",
    round_keep: RoundKeep = "best",
    progress: bool = True,
) -> ExperimentConfig:
    """An ``ExperimentConfig`` with the defaults filled in: the paper's number of demonstrations,
    the PVE-DP preset's steps, the paper's three cameras (``DEFAULT_CAMERAS``), 50 seeds from
    1000, ``runs/experiments/<table>_<task>``.
    ``seeds`` is a count (``"50"``: 1000-1049) or a list (``"1000-1049"``, ``"1000,1003"``)."""
    if task not in TASKS[table]:
        raise ExperimentError(f"{table} runs on {' or '.join(TASKS[table])} (the paper's tasks), not {task!r}")
    positive: list[tuple[str, float | None]] = [
        ("--demos", demos),
        ("--steps", steps),
        ("--eval-seconds", eval_seconds),
    ]
    positive += [("--round-episodes", round_episodes), ("--round-steps", round_steps)]
    for flag, value in positive:
        if value is not None and value <= 0:
            raise ExperimentError(f"{flag} must be positive, got {value}")
    if rounds < 0:
        raise ExperimentError(f"--rounds must be 0 or more, got {rounds}")
    keys = [m.key for m in METHODS[table]]
    unknown = [m for m in methods if m not in keys]
    if unknown:
        raise ExperimentError(f"unknown method(s) {unknown} for {table}; its methods: {', '.join(keys)}")
    cameras = tuple(cameras) if cameras else DEFAULT_CAMERAS
    pvedp = family_config("pvedp", preset, cameras)
    for policy in sorted({m.policy for m in METHODS[table]}):
        family_config(policy, preset, cameras)  # an unknown preset or camera fails here, not hours later
    cfg = ExperimentConfig(
        table=table,
        task=task,
        demos=demos if demos is not None else paper.DEMOS[task],
        steps=steps if steps is not None else int(pvedp.train.steps),
        preset=preset,
        cameras=tuple(pvedp.cameras),
        image_size=image_size,
        seeds=tuple(parse_seed_count(seeds)),
        methods=tuple(methods),
        out=Path(out) if out is not None else Path("runs") / "experiments" / f"{table}_{task}",
        results=Path(results),
        workers=workers,
        threads=threads,
        backend=backend,
        eval_seconds=eval_seconds,
        rounds=rounds,
        round_episodes=round_episodes,
        round_steps=round_steps,
        round_subtasks=tuple(round_subtasks),
        round_prefix=round_prefix,
        round_keep=round_keep,
        progress=progress,
    )
    unknown_subtasks = [n for n in cfg.round_subtasks if n not in subtasks(task)]
    if unknown_subtasks:
        raise ExperimentError(f"--round-subtasks {unknown_subtasks}: {task}'s subtasks are {subtasks(task)}")
    demo_seeds = range(cfg.seed, cfg.seed + 2 * cfg.demos + 5)  # what collect may try (its default limit)
    if any(s in demo_seeds for s in cfg.seeds):
        raise ExperimentError(
            f"evaluation seeds must be unseen: collection may use seeds {demo_seeds.start}-{demo_seeds.stop - 1}; "
            f"choose seeds from {demo_seeds.stop} on (default {FIRST_EVAL_SEED}-{FIRST_EVAL_SEED + paper.TRIALS - 1})"
        )
    agg = cfg.aggregate_seeds()
    if any(s in agg for s in cfg.seeds) or (agg and (agg.start < demo_seeds.stop and demo_seeds.start < agg.stop)):
        raise ExperimentError(
            f"the aggregation rollouts use seeds {agg.start}-{agg.stop - 1}, which the demonstrations or the "
            "evaluation use too; fewer --rounds or --round-episodes, or other --seeds"
        )
    return cfg


def family_config(policy: str, preset: str, cameras: tuple[str, ...] | None) -> Any:
    """The family's preset (with ``cameras`` when given), as ``robomatch train`` builds it."""
    from skills.families import get_family

    family = get_family(policy)
    if preset not in family.presets:
        raise ExperimentError(f"policy family {policy!r} has no preset {preset!r}; its presets: {family.presets}")
    return family.function("configure")(preset, {"cameras": cameras} if cameras else {})


def parse_seed_count(text: str | None) -> list[int]:
    """``None`` -> 1000..1049; ``"N"`` -> N seeds from 1000; otherwise ``skills.evaluate.parse_seeds``."""
    from skills.evaluate import parse_seeds

    if text is None:
        return list(range(FIRST_EVAL_SEED, FIRST_EVAL_SEED + paper.TRIALS))
    if text.strip().isdigit():
        n = int(text)
        if n < 1:
            raise ExperimentError(f"--seeds: give at least one seed, got {text!r}")
        return list(range(FIRST_EVAL_SEED, FIRST_EVAL_SEED + n))
    try:
        return parse_seeds(text)
    except ValueError as exc:
        raise ExperimentError(f"--seeds takes a count (50) or seeds like 1000-1049: {exc}") from None


def seed_spec(seeds: tuple[int, ...] | list[int]) -> str:
    """Seeds as ``robomatch eval --seeds`` takes them: runs of consecutive seeds as ``a-b``."""
    parts: list[str] = []
    ordered = list(seeds)
    i = 0
    while i < len(ordered):
        j = i
        while j + 1 < len(ordered) and ordered[j + 1] == ordered[j] + 1:
            j += 1
        parts.append(str(ordered[i]) if i == j else f"{ordered[i]}-{ordered[j]}")
        i = j + 1
    return ",".join(parts)


# -- the work folder ----------------------------------------------------------------------


def subtasks(task: str) -> list[str]:
    """The task's subtasks, in order (one skill each in a tree)."""
    from hardware.sim.tasks import get_task

    return [s.name for s in get_task(task).subtasks()]


def data_dir(cfg: ExperimentConfig) -> Path:
    return cfg.out / "data" / cfg.task


def partial_data_dir(cfg: ExperimentConfig) -> Path:
    return cfg.out / "data" / f"{cfg.task}.partial"


def skills_dir(cfg: ExperimentConfig, method: Method) -> Path:
    """The library ``robomatch eval --skills`` loads for ``method``."""
    return cfg.out / "skills" / method.key


def skill_dirs(cfg: ExperimentConfig, method: Method) -> list[Path]:
    names = [f"{cfg.task}_e2e"] if method.whole_task else subtasks(cfg.task)
    return [skills_dir(cfg, method) / n for n in names]


def _limit(cfg: ExperimentConfig) -> str:
    return f"_{cfg.eval_seconds:g}s" if cfg.eval_seconds else ""


def eval_report(cfg: ExperimentConfig, method: Method) -> Path:
    """``eval/<method>.json``; with ``eval_seconds``, ``eval/<method>_<S>s.json`` (another limit is another
    measurement, never mistaken for this one)."""
    return cfg.out / "eval" / f"{method.key}{_limit(cfg)}.json"


def skill_eval_report(cfg: ExperimentConfig, method: Method, subtask: str) -> Path:
    """``eval/<method>.<subtask>.json``: one skill alone, from the scripted expert's prefix (with
    ``eval_seconds``, ``..._<S>s.json``, as the whole-task report)."""
    return cfg.out / "eval" / f"{method.key}.{subtask}{_limit(cfg)}.json"


def evaluates_skills_alone(cfg: ExperimentConfig, method: Method) -> bool:
    """Table V also measures each per-subtask skill alone: where whole-task success is zero for
    every method (a first subtask none of them learned at the budget), the later subtasks, started
    from the expert's prefix, still tell the variants apart."""
    return cfg.table == "table5" and not method.whole_task


def aggregate_dir(cfg: ExperimentConfig, method: Method, subtask: str) -> Path:
    """``robomatch aggregate``'s work for one skill of an aggregated row (its rounds' data and skills)."""
    return cfg.out / "aggregate" / method.key / subtask


def _rollout_count(record: Path) -> tuple[int, float | None] | None:
    """A rollout record's count and seconds (a round's ``rollouts.json``, or a partial record that
    aggregate rewrites after each rollout); None where there is none or it is unreadable."""
    try:
        data = json.loads(record.read_text())
    except (OSError, ValueError):
        return None
    n = int(data["rollouts"]) if "rollouts" in data else len(data.get("outcomes", []))
    spent = data.get("rollout_seconds", data.get("seconds"))
    return n, (float(spent) if spent else None)


def rollout_records(work: Path, rounds: int) -> tuple[list[tuple[int, float | None, bool]], int]:
    """What an aggregation in ``work`` has recorded: per round ``(rollouts, seconds, finished)``
    (finished: the round's ``rollouts.json`` exists; else its partial record, or nothing yet),
    and how many final rollouts are recorded so far."""
    per_round = []
    for k in range(1, rounds + 1):
        done = _rollout_count(work / f"round_{k}" / "rollouts.json")
        partial = None if done else _rollout_count(work / f"round_{k}" / "rollouts.partial.json")
        n, spent = done or partial or (0, None)
        per_round.append((n, spent, done is not None))
    final = _rollout_count(work / "final_rollouts.partial.json")
    return per_round, (final[0] if final else 0)


def _aggregation_progress(work: Path, rounds: int, episodes: int, round_steps: int) -> str:
    """Where an unfinished ``robomatch aggregate`` in ``work`` stands, from the records it leaves
    after each rollout and checkpoint: ``round 2 of 2: 7 of 30 rollouts``, ``round 1 of 2:
    fine-tuning, 750 of 1500 steps``, ``final rollouts: 12 of 30``."""
    from skills.library import trained_steps

    per_round, final = rollout_records(work, rounds)
    for k, (n, _, finished) in enumerate(per_round, start=1):
        if not finished:
            return f"round {k} of {rounds}: {n} of {episodes} rollouts"
        reached = trained_steps(work / f"round_{k}" / "skill")
        if reached < round_steps:
            return f"round {k} of {rounds}: fine-tuning, {reached} of {round_steps} steps"
    return f"final rollouts: {final} of {episodes}"


def result_path(cfg: ExperimentConfig) -> Path:
    """``<results>/<table>_<task>.json`` (with ``.md`` and ``.png`` beside it)."""
    return cfg.results / f"{cfg.table}_{cfg.task}.json"


def train_steps(cfg: ExperimentConfig, method: Method) -> int:
    """Gradient steps of each of ``method``'s skills: an end-to-end policy gets what the whole tree
    gets; an aggregated row its behaviour cloning plus every round's fine-tuning."""
    bc = cfg.steps * len(subtasks(cfg.task)) if method.whole_task else cfg.steps
    return bc + cfg.rounds * cfg.round_steps_of(method) if method.base is not None else bc


def count_episodes(directory: Path) -> int:
    return len(list(directory.glob("episode_*.hdf5"))) if directory.is_dir() else 0


# -- steps --------------------------------------------------------------------------------


@dataclass
class Step:
    """One ``robomatch`` command of the plan, with what its output folder already holds."""

    kind: StepKind
    name: str
    argv: list[str]
    output: Path
    method: str | None = None
    status: Status = "pending"
    detail: str = ""
    subtask: str | None = None
    """The subtask an ``eval_skill`` step measures its skill alone on."""

    @property
    def command(self) -> str:
        """The command line (what ``--dry-run`` prints and a person can run by hand)."""
        return shlex.join(["robomatch", *self.argv])

    @property
    def slug(self) -> str:
        """A file name for the step's log."""
        return self.name.replace("/", "-").replace(" ", "_")


def plan(cfg: ExperimentConfig, methods: tuple[Method, ...] | None = None) -> list[Step]:
    """Every step of the experiment in order (collect; per method its trainings, then its
    evaluation), each with its current status; ``methods`` defaults to the selected ones."""
    steps = [collect_step(cfg)]
    chosen = cfg.selected() if methods is None else tuple(m for m in methods if m.base is None)
    for method in chosen:
        steps += [train_step(cfg, method, d) for d in skill_dirs(cfg, method)]
        steps += _eval_steps(cfg, method)
        agg = cfg.aggregated(method)
        if agg is not None and (methods is None or agg in methods):
            steps += [aggregate_step(cfg, agg, d.name) for d in skill_dirs(cfg, method)]
            steps += _eval_steps(cfg, agg)
    return steps


def _eval_steps(cfg: ExperimentConfig, method: Method) -> list[Step]:
    steps = [eval_step(cfg, method)]
    if evaluates_skills_alone(cfg, method):
        steps += [skill_eval_step(cfg, method, d) for d in skill_dirs(cfg, method)]
    return steps


def collect_step(cfg: ExperimentConfig) -> Step:
    h, w = cfg.image_size
    argv = ["collect", "--task", cfg.task, "--episodes", str(cfg.demos), "--out", str(partial_data_dir(cfg))]
    argv += ["--seed", str(cfg.seed), "--cameras", ",".join(cfg.cameras), "--image-size", f"{h}x{w}"]
    argv += ["--compress", "jpeg", "--resume"]  # an interrupted collection goes on (its seeds are fixed)
    if cfg.workers:
        argv += ["--workers", str(cfg.workers)]
    step = Step("collect", f"collect {cfg.task}", argv, data_dir(cfg))
    n = count_episodes(step.output)
    if n == cfg.demos:
        step.status, step.detail = "done", f"{n} episodes"
    elif n:
        raise ExperimentError(
            f"{step.output} holds {n} episodes, not the {cfg.demos} asked for; use another --out or --demos {n}"
        )
    return step


def _process_flags(cfg: ExperimentConfig) -> list[str]:
    """A training command's torch threads and progress bar, as the experiment was asked."""
    return (["--threads", str(cfg.threads)] if cfg.threads else []) + ([] if cfg.progress else ["--no-progress"])


def train_step(cfg: ExperimentConfig, method: Method, out: Path) -> Step:
    steps = train_steps(cfg, method)
    argv = ["train", "--data", str(data_dir(cfg))]
    argv += ["--whole-task"] if method.whole_task else ["--subtask", out.name]
    argv += ["--policy", method.policy, "--config", cfg.preset, "--cameras", ",".join(cfg.cameras)]
    argv += ["--steps", str(steps), "--seed", str(cfg.seed), "--out", str(out), *method.flags]
    argv += recipe_flags(cfg.task, method.policy, None if method.whole_task else out.name)
    argv += _process_flags(cfg)
    step = Step("train", f"train {method.key}/{out.name}", argv, out, method.key)
    from skills.library import TRAIN_STATE_FILE, trained_steps

    reached = trained_steps(out)
    if (out / "skill.json").is_file() and reached >= steps:
        step.status, step.detail = "done", f"{reached} steps"
    elif (out / TRAIN_STATE_FILE).is_file():
        step.status, step.detail = "resume", f"at step {reached} of {steps}"
        step.argv.append("--resume")
    return step


def aggregate_step(cfg: ExperimentConfig, method: Method, subtask: str) -> Step:
    """Rounds of data aggregation of ``method.base``'s skill for ``subtask``; the round's skill
    ``round_keep`` picks becomes ``skills/<method>/<subtask>``. Rounds done under the other
    ``round_keep`` are kept; only the pick is made again."""
    assert method.base is not None
    work, final = aggregate_dir(cfg, method, subtask), skills_dir(cfg, method) / subtask
    source = cfg.out / "skills" / method.base / subtask
    argv = ["aggregate", "--skill", str(source), "--data", str(data_dir(cfg)), "--task", cfg.task]
    rounds = cfg.rounds_of(subtask)
    round_steps = cfg.round_steps_of(method)
    argv += ["--rounds", str(rounds), "--episodes", str(cfg.round_episodes), "--steps", str(round_steps)]
    argv += ["--seeds-from", str(AGGREGATE_FIRST_SEED), "--out", str(work), "--final", str(final)]
    keep = cfg.round_keep if rounds else "last"  # no rounds: nothing to choose between
    argv += ["--keep", keep, *(["--no-final-eval"] if keep == "last" else [])]
    prefix = None
    if rounds and cfg.round_prefix == "tree" and not method.whole_task and subtasks(cfg.task).index(subtask) > 0:
        prefix = str(skills_dir(cfg, method))  # the earlier subtasks' skills of this row, aggregated before
        argv += ["--prefix-skills", prefix]
    argv += ["--resume", *_process_flags(cfg)]
    if method.whole_task and cfg.eval_seconds:  # an end-to-end rollout is a whole-task run, as an evaluation
        argv += ["--timeout", f"{cfg.eval_seconds:g}"]
    step = Step("aggregate", f"aggregate {method.key}/{subtask}", argv, final, method.key)
    report = work / "aggregate.json"
    asked = {"rounds": rounds, "episodes": cfg.round_episodes, "steps": round_steps, "prefix_skills": prefix}
    try:
        settings = json.loads(report.read_text()).get("settings") if report.is_file() else None
    except (OSError, ValueError):
        settings = None
    if settings is not None and {k: settings.get(k) for k in asked} != asked:
        raise ExperimentError(
            f"{work} holds aggregation rounds with other settings ({settings}); use another --out or the same "
            f"--rounds/--round-episodes/--round-steps/--round-subtasks/--round-prefix"
        )
    if (final / "skill.json").is_file() and settings is not None and settings.get("keep", "last") == keep:
        step.status, step.detail = "done", f"{rounds} rounds"
    elif settings is not None and (final / "skill.json").is_file():
        step.status, step.detail = "resume", f"rounds done; the {keep} round is kept instead"
    elif work.exists():
        step.status, step.detail = "resume", _aggregation_progress(work, rounds, cfg.round_episodes, round_steps)
    return step


def _eval_flags(cfg: ExperimentConfig, report: Path) -> list[str]:
    """What every evaluation of the experiment is given: its report, frame size, workers, threads, engine."""
    argv = ["--report", str(report), "--image-size", "x".join(str(v) for v in cfg.image_size)]
    if cfg.workers:
        argv += ["--workers", str(cfg.workers)]
    if cfg.threads:
        argv += ["--threads", str(cfg.threads)]
    if cfg.backend:
        argv += ["--backend", cfg.backend]
    if not cfg.progress:
        argv.append("--no-progress")
    return argv


def eval_step(cfg: ExperimentConfig, method: Method) -> Step:
    report = eval_report(cfg, method)
    argv = ["eval", "--skills", str(skills_dir(cfg, method)), "--task", cfg.task, "--seeds", seed_spec(cfg.seeds)]
    argv += _eval_flags(cfg, report)
    if method.whole_task:
        argv += ["--whole-task-skill", f"{cfg.task}_e2e"]
    if cfg.eval_seconds:
        argv += ["--timeout", f"{cfg.eval_seconds:g}"]
    step = Step("eval", f"eval {report.stem}", argv, report, method.key)
    return _eval_status(cfg, step, [d / "skill.json" for d in skill_dirs(cfg, method)])


def skill_eval_step(cfg: ExperimentConfig, method: Method, skill: Path) -> Step:
    """One per-subtask skill alone on its subtask, from the scripted expert's prefix, ended by the
    simulator's predicate (``robomatch eval --skill``)."""
    report = skill_eval_report(cfg, method, skill.name)
    argv = ["eval", "--skill", str(skill), "--task", cfg.task, "--seeds", seed_spec(cfg.seeds), "--stop-on", "truth"]
    argv += _eval_flags(cfg, report)
    if cfg.eval_seconds:
        argv += ["--timeout", f"{cfg.eval_seconds:g}"]
    step = Step("eval_skill", f"eval {method.key}.{skill.name}", argv, report, method.key, subtask=skill.name)
    return _eval_status(cfg, step, [skill / "skill.json"])


def _eval_status(cfg: ExperimentConfig, step: Step, skills: list[Path]) -> Step:
    """``step`` marked done (its report holds exactly the seeds asked for and is newer than
    ``skills``), to resume (some of them) or pending."""
    report = step.output
    if not report.is_file():
        return step
    if not all(s.is_file() for s in skills) or report.stat().st_mtime < max(s.stat().st_mtime for s in skills):
        step.detail = "its report is older than its skills: evaluated again"
        return step
    try:
        seen = {int(o["seed"]) for o in json.loads(report.read_text()).get("outcomes", [])}
    except (OSError, ValueError, KeyError, TypeError):
        step.detail = "its report is unreadable: evaluated again"
        return step
    asked = set(cfg.seeds)
    if seen == asked:
        step.status, step.detail = "done", f"{len(seen)} seeds"
    elif seen & asked:
        step.status, step.detail = "resume", f"{len(seen & asked)} of {len(asked)} seeds"
        step.argv.append("--resume")
    return step


def refresh(cfg: ExperimentConfig, step: Step) -> Step:
    """The step again, with the status its output folder gives now (an earlier step may have run)."""
    if step.kind == "collect":
        return collect_step(cfg)
    method = cfg.method(str(step.method))
    if step.kind == "train":
        return train_step(cfg, method, step.output)
    if step.kind == "aggregate":
        return aggregate_step(cfg, method, step.output.name)
    if step.kind == "eval_skill":
        return skill_eval_step(cfg, method, skills_dir(cfg, method) / str(step.subtask))
    return eval_step(cfg, method)


def reported(cfg: ExperimentConfig) -> tuple[Method, ...]:
    """The rows the table shows: the selected methods (and with rounds their aggregated rows), and
    any other of the table that the work folder holds an up-to-date evaluation of (a run with other
    ``--methods`` made it)."""
    chosen = cfg.selected()
    rows: list[Method] = []
    for m in METHODS[cfg.table]:
        if m in chosen or eval_step(cfg, m).status == "done":
            rows.append(m)
        agg = cfg.aggregated(m)
        if agg is not None and (m in chosen or eval_step(cfg, agg).status == "done"):
            rows.append(agg)
    return tuple(rows)
