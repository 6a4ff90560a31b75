"""``robomatch experiment``: one command that reproduces one of the paper's tables in simulation.

  table5  the PVE-DP ablation (Table V): DP, DP + quat, DP + FE-EMA, PVE-DP and ACT, trained on
          the same demonstrations for the same steps, one skill per subtask; whole-task success
          through the task's tree on unseen seeds (and the stages reached on the way).
  table3  AMN against end-to-end policies (Table III): the tree of per-subtask PVE-DP skills
          against ACT, DP and PVE-DP trained on whole episodes (train --whole-task) and run as a
          one-leaf tree, with the same demonstrations and the same total training steps; success
          after each stage.

Each step is an ordinary robomatch command (collect, train, eval), run in this process; a step
whose output already exists is skipped, an interrupted training continues from its last
checkpoint (train --resume, exact) and an interrupted evaluation from its last seed (eval
--resume). --rounds R adds, per method, its skills after R rounds of data aggregation (robomatch
aggregate --resume; table3's end-to-end policies on the whole task) as a row of its own. So after
Ctrl-C, a crash or a budget running out, run the same command again. The work (demonstrations,
skills, evaluation reports, each command's log, experiment.json with the budget and the wall
time) goes to --out; the table to RESULTS/<table>_<task>.json, .md and .png,
with the paper's figures beside ours, rewritten after every evaluation. --dry-run prints the plan
and what already exists; --report-only writes the table from what the folder holds and runs nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path
from typing import Any

EPILOG = """examples:
  robomatch experiment table5 --task transfer_cube --dry-run
  robomatch experiment table5 --task transfer_cube --workers 2 --threads 1
  robomatch experiment table5 --task insertion --demos 50 --steps 4000 --seeds 20 --methods pvedp,dp
  robomatch experiment table5 --task transfer_cube --demos 200 --steps 5000 --rounds 2 --methods pvedp
  robomatch experiment table5 --task transfer_cube --demos 200 --steps 5000 --rounds 2 --report-only
  robomatch experiment table3 --task clean_trash --workers 2 --threads 1
  robomatch experiment table3 --task clean_trash --config tiny --demos 2 --steps 5 --seeds 2 --out /tmp/t3
"""

TABLE_HELP = {
    "table5": (
        "transfer_cube|insertion",
        "the PVE-DP ablation (paper Table V): DP, DP + quat, DP + FE-EMA, PVE-DP, ACT; whole-task success",
    ),
    "table3": (
        "clean_trash|deliver_tool",
        "AMN's tree of per-subtask PVE-DP skills vs end-to-end ACT, DP, PVE-DP (paper Table III); per stage",
    ),
}


def _size(text: str) -> tuple[int, int]:
    from robomatch_bt.cli.collect import parse_size

    return parse_size(text)


def _add_table_arguments(p: argparse.ArgumentParser, table: str) -> None:
    from robomatch_bt.experiments.methods import DEFAULT_PRESET, METHODS, TASKS
    from robomatch_bt.experiments.paper import DEMOS

    tasks = TASKS[table]
    p.add_argument("--task", required=True, choices=tasks, help=f"simulated task: {' or '.join(tasks)}")
    paper_demos = ", ".join(f"{t} {DEMOS[t]}" for t in tasks)
    p.add_argument(
        "--demos",
        type=int,
        default=None,
        help=f"scripted demonstrations to collect (default the paper's: {paper_demos})",
    )
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="training steps per per-subtask skill, the same for every method (default: the PVE-DP preset's, 8000 "
        "for cpu-crop)"
        + ("; each end-to-end policy gets this times the number of subtasks" if table == "table3" else ""),
    )
    p.add_argument(
        "--seeds",
        default=None,
        metavar="N|SEEDS",
        help="evaluation seeds: a count from 1000 (default 50: 1000-1049) or seeds like 1000-1049",
    )
    p.add_argument(
        "--workers", type=int, default=None, help="collect and eval worker processes (default: the number of cores)"
    )
    p.add_argument("--threads", type=int, default=None, help="torch threads for training and evaluation")
    p.add_argument(
        "--backend",
        choices=("eager", "openvino", "compile"),
        default=None,
        help="inference engine of the evaluations (eval --backend; default: each skill's, else eager). Not part "
        "of the budget: a rerun may change it",
    )
    p.add_argument(
        "--config",
        default=DEFAULT_PRESET,
        metavar="PRESET",
        help=f"policy preset of every method: cpu-small, cpu-crop, paper, tiny (default {DEFAULT_PRESET})",
    )
    p.add_argument(
        "--cameras",
        default=None,
        help="comma-separated cameras of every policy (default: the paper's three, "
        "cam_high,cam_left_wrist,cam_right_wrist)",
    )
    p.add_argument(
        "--image-size", type=_size, default=(240, 320), metavar="HxW", help="frames recorded and rendered (240x320)"
    )
    p.add_argument(
        "--eval-seconds",
        type=float,
        default=None,
        metavar="S",
        help="robot seconds per evaluated run (default: eval's, 1.5 x the task's step limit) and per whole-task "
        "aggregation rollout of an end-to-end policy (default: the task's step limit)",
    )
    p.add_argument(
        "--rounds",
        type=int,
        default=0,
        help="data-aggregation rounds after behaviour cloning (default 0: none). Each method then also gets a "
        "row METHOD+aggR: its skills rolled out, the scripted expert finishing each failed rollout, fine-tuned "
        "on demonstrations + corrections (robomatch aggregate); the behaviour-cloned rows stay. An end-to-end "
        "policy (Table III) is rolled out on the whole task and the expert finishes every stage it missed",
    )
    p.add_argument("--round-episodes", type=int, default=30, help="rollouts per skill and round (default 30)")
    p.add_argument("--round-steps", type=int, default=1500, help="fine-tuning steps per round (default 1500)")
    p.add_argument(
        "--round-subtasks",
        default=None,
        metavar="NAMES",
        help="only these subtasks' skills go through the rounds, comma-separated (default: every one); the "
        "others enter the aggregated rows as behaviour cloning left them. An end-to-end policy's rounds get "
        "--round-steps for each of these subtasks (the tree's budget)",
    )
    p.add_argument(
        "--round-prefix",
        choices=("expert", "tree"),
        default="tree",
        help="where a later subtask's aggregation rollouts start: where the row's own tree hands over (default: "
        "its earlier subtasks' aggregated skills run first; the states the whole task meets) or the scripted "
        "expert's prefix (the states its demonstrations start from)",
    )
    p.add_argument(
        "--round-keep",
        choices=("best", "last"),
        default="best",
        help="which round's skill enters the aggregated rows: the one whose rollouts on the aggregation seeds "
        "succeeded most (default; the last round's skill gets --round-episodes more rollouts for it) or the "
        "last. A folder aggregated under the other choice keeps its rounds; only the pick is made again",
    )
    keys = ",".join(m.key for m in METHODS[table])
    p.add_argument("--methods", default=None, help=f"only these methods, comma-separated (default all: {keys})")
    p.add_argument(
        "--out", default=None, help=f"work folder for data, skills and logs (default runs/experiments/{table}_TASK)"
    )
    p.add_argument(
        "--results", default="docs/results", help=f"where {table}_TASK.json, .md and .png go (default docs/results)"
    )
    p.add_argument("--dry-run", action="store_true", help="print the plan (what exists, what would run) and stop")
    p.add_argument(
        "--report-only",
        action="store_true",
        help="write the table from what the work folder holds now (rows not evaluated yet listed as pending), "
        "run nothing: e.g. while the methods run in other processes",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print the report (or, with --dry-run, the plan) as JSON")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "experiment",
        help="reproduce the paper's Table V (table5) or Table III (table3) in simulation, resumably",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    tables = p.add_subparsers(dest="table", metavar="TABLE")
    for table, (tasks, text) in TABLE_HELP.items():
        t = tables.add_parser(
            table,
            help=text,
            description=f"{text}. Tasks: {tasks}. Collects, trains and evaluates what is missing; rerun to resume.",
            epilog=EPILOG,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        _add_table_arguments(t, table)
    p.set_defaults(func=run, experiment_parser=p)


def _config(args: argparse.Namespace) -> Any:
    from robomatch_bt.experiments.plan import configure

    return configure(
        args.table,
        args.task,
        demos=args.demos,
        steps=args.steps,
        seeds=args.seeds,
        preset=args.config,
        cameras=tuple(c.strip() for c in args.cameras.split(",") if c.strip()) if args.cameras else None,
        image_size=args.image_size,
        methods=tuple(m.strip() for m in args.methods.split(",") if m.strip()) if args.methods else (),
        out=args.out,
        results=args.results,
        workers=args.workers,
        threads=args.threads,
        backend=args.backend,
        eval_seconds=args.eval_seconds,
        rounds=args.rounds,
        round_episodes=args.round_episodes,
        round_steps=args.round_steps,
        round_subtasks=tuple(n.strip() for n in (args.round_subtasks or "").split(",") if n.strip()),
        round_prefix=args.round_prefix,
        round_keep=args.round_keep,
        progress=not args.no_progress,
    )


def _execute(step: Any, log_file: Path) -> int:
    """Run one step's ``robomatch`` command in this process, its standard output into ``log_file``
    (progress bars and errors stay on standard error)."""
    from robomatch_bt.cli import main as cli_main

    with log_file.open("a") as out, contextlib.redirect_stdout(out):
        print(f"$ {step.command}", flush=True)
        code = cli_main(step.argv)
        print(f"exit {code}", flush=True)
    return code


def _print_plan(cfg: Any, steps: list[Any], state: dict[str, Any]) -> None:
    from robomatch_bt.experiments.plan import result_path, seed_spec
    from robomatch_bt.experiments.report import remaining

    h, w = cfg.image_size
    print(f"{cfg.table} on {cfg.task}: work folder {cfg.out}, table {result_path(cfg)}")
    print(
        f"budget: {cfg.demos} demos, {cfg.steps} steps per skill, preset {cfg.preset} ({','.join(cfg.cameras)}, "
        f"{h}x{w}); {len(cfg.seeds)} eval seeds {seed_spec(cfg.seeds)}"
        + (
            f"; {cfg.rounds} aggregation rounds of {cfg.round_episodes} rollouts and {cfg.round_steps} steps"
            + (f" ({', '.join(cfg.round_subtasks)})" if cfg.round_subtasks else "")
            + f", keeping the {cfg.round_keep} round"
            + (", later subtasks from the tree's hand-over" if cfg.round_prefix == "tree" else "")
            if cfg.rounds
            else ""
        )
    )
    for s in steps:
        detail = f" ({s.detail})" if s.detail else ""
        print(f"  [{s.status:6}] {s.name}{detail}\n           {s.command}")
    counts = {k: sum(s.status == k for s in steps) for k in ("done", "resume", "pending")}
    print(f"{counts['done']} done, {counts['resume']} to resume, {counts['pending']} to run")
    left = remaining(cfg, steps, state)
    n, r, e = left["training_steps"], left["rollouts"], left["evaluations"]
    if n or r or e:
        paces = [f"{left['seconds_per_step']:.2f} s a training step"] if left["seconds_per_step"] else []
        if r:
            rollout = left["seconds_per_rollout"]
            paces.append(f"{rollout:.0f} s an aggregation rollout" if rollout else "rollouts not timed yet")
        if left["seconds_per_evaluation"]:
            paces.append(f"{left['seconds_per_evaluation'] / 60:.0f} min an evaluation")
        pace = (
            f": about {left['hours_one_process']:.1f} h in one process at this folder's pace "
            f"({', '.join(paces)}; two processes side by side about halve it)"
            if left["hours_one_process"] is not None
            else " (no pace measured in this folder yet)"
        )
        parts = [f"{n:,} training step{'' if n == 1 else 's'}"]
        if r:
            parts.append(f"{r} aggregation rollout{'' if r == 1 else 's'}")
        parts.append(f"{e} evaluation{'' if e == 1 else 's'}")
        print(f"left: {', '.join(parts[:-1])} and {parts[-1]}{pace}")


def run(args: argparse.Namespace) -> int:
    from robomatch_bt.experiments.plan import ExperimentError, plan
    from robomatch_bt.experiments.run import load_state

    if args.table is None:
        args.experiment_parser.print_help()
        return 2
    try:
        cfg = _config(args)
        state = load_state(cfg)  # a work folder holding another budget is refused before anything else
        steps = plan(cfg)
    except (ExperimentError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.dry_run:
        if args.json:
            print(json.dumps([{**vars(s), "output": str(s.output), "command": s.command} for s in steps]))
        else:
            _print_plan(cfg, steps, state)
        return 0
    if args.report_only:
        return _report_only(args, cfg)
    return _run(args, cfg, len(steps))


def _report_only(args: argparse.Namespace, cfg: Any) -> int:
    from robomatch_bt.experiments.plan import ExperimentError, result_path
    from robomatch_bt.experiments.run import write_table

    try:
        summary = write_table(cfg, partial=True)
    except ExperimentError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary))
    else:
        pending = f"; not evaluated yet: {', '.join(summary['pending'])}" if summary["pending"] else ""
        print(f"{len(summary['rows'])} rows in {result_path(cfg)} (and .md, .png){pending}")
    return 0


def _run(args: argparse.Namespace, cfg: Any, total: int) -> int:
    from tqdm import tqdm

    from robomatch_bt.experiments import run as runner
    from robomatch_bt.experiments.plan import ExperimentError, result_path

    bar = tqdm(total=total, desc=f"{cfg.table} {cfg.task}", unit="step", disable=args.no_progress, file=sys.stderr)

    def on_step(step: Any, index: int, n: int) -> None:
        bar.n = index
        bar.set_postfix_str(f"{step.name} [{step.status}]")
        if step.status != "done":
            bar.write(f"{cfg.table} {cfg.task}: step {index + 1}/{n} {step.name} ({step.status})", file=sys.stderr)

    version = runner.freeze_code()  # the whole run is one version of the code, whatever is edited meanwhile
    bar.write(f"{cfg.table} {cfg.task}: code {version}", file=sys.stderr)
    try:
        summary = runner.run(cfg, _execute, on_step)
    except runner.StepFailed as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 130 if exc.code == 130 else 143 if exc.code == 143 else 1
    except ExperimentError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
    path = result_path(cfg)
    if args.json:
        print(json.dumps(summary))
    else:
        from robomatch_bt.experiments.report import markdown

        print(markdown(summary))
        print(f"table: {path} ({path.with_suffix('.md')}, {path.with_suffix('.png')}); work folder {cfg.out}")
    return 0
