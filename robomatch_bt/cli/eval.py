"""``robomatch eval``: success rates in simulation on unseen seeds.

Two modes. ``--skill DIR``: one trained skill on its subtask, started from the scripted expert's
prefix; reports its success and its checker's agreement with the ground truth. ``--skills
trained|sim-experts|DIR``: the whole task through its behaviour tree (every subtask a skill of
that library, learned skills ended by their learned checkers), success after each stage and of
the whole task, with Wilson 95% intervals; ``--report FILE.json`` also writes FILE.md (a table)
and FILE.png (a plot). ``--whole-task-skill NAME`` runs one end-to-end policy (trained with
``robomatch train --whole-task``) as a one-leaf tree instead, ended by the task's final success.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from robomatch_bt.cli._skill_flags import (
    add_backend_argument,
    add_plugin_argument,
    add_prefix_argument,
    library_from_args,
    library_options,
    prefix_loaders,
)
from robomatch_bt.cli._sweep import add_sweep_arguments

EPILOG = """examples:
  robomatch eval --skill trained/grasp_cube --task transfer_cube --seeds 100-119
  robomatch eval --skill trained/grasp_cube --task transfer_cube --seeds 100-104 --background --json
  robomatch eval --skills trained --task transfer_cube --seeds 1000-1049 --report docs/results/transfer_cube.json
  robomatch eval --skills sim-experts --task clean_trash --seeds 0-19 --workers 2 --json
  robomatch eval --skills trained --task transfer_cube --seeds 1000-1049 --report r.json --resume
  robomatch eval --skills trained --task transfer_cube --seeds 1000-1999 --ray auto --report r.json
  robomatch eval --skills runs/ct_e2e --whole-task-skill clean_trash_e2e --task clean_trash --seeds 1000-1049
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate a trained skill in simulation",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--skill", help="one trained skill directory (with skill.json), on its subtask")
    which.add_argument(
        "--skills", help="the whole task through its tree with this library: 'trained', 'sim-experts' or a directory"
    )
    p.add_argument(
        "--sim-checkers",
        action="store_true",
        help="whole-task mode: end trained skills by the simulator's ground truth (diagnostic)",
    )
    p.add_argument(
        "--whole-task-skill",
        default=None,
        metavar="NAME",
        help="whole-task mode: run this one skill of the library (an end-to-end policy from train --whole-task) "
        "as a one-leaf tree instead of the task's sequence of subtask skills",
    )
    p.add_argument("--task", required=True, help="simulated task whose scene the skill runs in")
    add_prefix_argument(p)
    p.add_argument("--seeds", default="100-119", help="seeds, e.g. 100-119 or 3,5,8 (default 100-119)")
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="robot seconds per attempt (default: the subtask's); whole-task mode: per run (default 1.5 x the "
        "task's step limit)",
    )
    p.add_argument("--image-size", default=None, help="HxW to render (default: what the demonstrations used)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--background", action="store_true", help="compute the next chunk while the current one runs")
    p.add_argument(
        "--stop-on",
        choices=("checker", "truth"),
        default=None,
        help="end each attempt when the skill's own checker says done (as a tree does) or when the simulator's "
        "predicate holds (default: checker for a skill with a learned checker, else truth)",
    )
    p.add_argument(
        "--report",
        default=None,
        metavar="FILE",
        help="also write the JSON report to FILE, rewritten after every seed; whole-task mode adds FILE.md (table) "
        "and FILE.png (plot) and writes them to runs/eval/TASK-SKILLS.json by default",
    )
    p.add_argument(
        "--resume", action="store_true", help="skip the seeds already in --report (an interrupted sweep goes on)"
    )
    add_sweep_arguments(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (a log file keeps one line a seed)")
    add_backend_argument(p)
    add_plugin_argument(p)
    p.set_defaults(func=run)


def run_task(args: argparse.Namespace, seeds: list[int], workers: int) -> int:
    from functools import partial

    from tqdm import tqdm

    from hardware.atomic_file import write_json_atomic
    from hardware.sim.sweep import SweepError
    from robomatch_bt.cli._sweep import load_resumable
    from robomatch_bt.command import cameras_needed
    from robomatch_bt.factories import load_library
    from robomatch_bt.task_eval import TaskOutcome, evaluate_task, markdown_table, plot_stages, summarise

    if args.threads and workers == 1 and args.ray is None:
        import torch

        torch.set_num_threads(args.threads)
    try:
        library = library_from_args(args, args.task)
        tree, limit = whole_task_tree(args, library)
        size = parse_image_size(args.image_size) if args.image_size else trained_image_size(library)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    done: dict[int, TaskOutcome] = {}
    if args.resume:
        try:
            for d in load_resumable(args.report):
                if int(d["seed"]) in seeds:
                    done[int(d["seed"])] = TaskOutcome(**d)
        except (ValueError, TypeError, KeyError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    pending = [s for s in seeds if s not in done]
    learned = args.skills != "sim-experts"
    parallel = workers > 1 or args.ray is not None
    bar = tqdm(
        total=len(seeds),
        initial=len(done),
        desc=f"eval {args.task}",
        unit="seed",
        file=sys.stderr,
        disable=args.no_progress,
    )
    tally = {"ok": sum(o.success for o in done.values())}

    def ordered() -> list[TaskOutcome]:
        return [done[s] for s in seeds if s in done]

    def summary_now() -> dict[str, Any]:
        summary = summarise(args.task, args.skills, ordered())
        if args.whole_task_skill:
            summary["whole_task_skill"] = args.whole_task_skill
        return summary

    def tick(o: TaskOutcome) -> None:
        done[o.seed] = o
        tally["ok"] += int(o.success)
        bar.update(1)
        bar.set_postfix(success=f"{tally['ok']}/{bar.n}")
        # after every seed, so an interrupted sweep can --resume
        write_json_atomic(args.report, summary_now())

    try:
        evaluate_task(
            partial(load_library, args.skills, args.task, **library_options(args)) if parallel else library,
            args.task,
            pending,
            cameras=cameras_needed(library, ("cam_high",)),
            image_size=size,
            render=learned,
            tree=tree,
            max_seconds=limit,
            on_episode=tick,
            workers=workers,
            ray=args.ray,
            threads=args.threads or 1,
        ) if pending else []
    except (ValueError, KeyError, SweepError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
    summary = summary_now()
    table = markdown_table(summary)
    report = Path(args.report)
    write_json_atomic(report, summary)
    report.with_suffix(".md").write_text(table)
    plot_stages(summary, report.with_suffix(".png"))
    where = f"report: {report} (table {report.with_suffix('.md')}, plot {report.with_suffix('.png')})"
    if args.json:
        print(json.dumps(summary))
        print(where, file=sys.stderr)
    else:
        print(table)
        for r in summary["ran"]:
            print(f"  {r['skill']}: policy {r['policy']}, checker {r['checker']}")
        print(where)
    errors = [o for o in summary["outcomes"] if o["tree_status"] == "ERROR"]
    if errors:
        print(
            f"{len(errors)} seeds could not run (counted as failures): "
            + ", ".join(f"{o['seed']} ({o['reason']})" for o in errors[:5])
            + (" ..." if len(errors) > 5 else ""),
            file=sys.stderr,
        )
    return 0


def parse_image_size(text: str) -> tuple[int, int]:
    """``HxW`` as (H, W); a ``ValueError`` naming the form otherwise."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--image-size must look like HxW (e.g. 240x320), got {text!r}") from None
    return h, w


def trained_image_size(library: Any) -> tuple[int, int]:
    """The frame size the library's learned skills were trained from (their demonstrations'), else 240x320."""
    for skill in library:
        size = skill.meta.get("source_image_size")
        if size:
            return int(size[0]), int(size[1])
    return 240, 320


def whole_task_tree(args: argparse.Namespace, library: Any) -> tuple[Any, float | None]:
    """The tree whole-task mode runs (None: the task's own) and its limit in robot seconds.

    With ``--whole-task-skill`` it is that one skill as the only leaf, whose timeout is the run's limit
    (``--timeout``, else 1.5 x the task's step limit, what the task's own tree gets)."""
    if not args.whole_task_skill:
        return None, args.timeout
    from hardware.interface import DT
    from hardware.sim.tasks import get_task
    from robomatch_bt.compose import skill

    library.get(args.whole_task_skill)  # an unknown name lists the valid ones
    limit = args.timeout if args.timeout is not None else 1.5 * get_task(args.task).max_steps * DT
    return skill(args.whole_task_skill, timeout_s=limit), limit


def run(args: argparse.Namespace) -> int:
    from robomatch_bt.cli._sweep import workers_from
    from skills.evaluate import parse_seeds

    try:
        seeds = parse_seeds(args.seeds)
        workers = workers_from(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.resume and not args.report:
        print("error: --resume needs --report FILE (the report whose seeds are skipped)", file=sys.stderr)
        return 2
    if args.whole_task_skill and not args.skills:
        print("error: --whole-task-skill is for whole-task mode (--skills DIR)", file=sys.stderr)
        return 2
    if args.prefix_skills and args.skills:
        print("error: --prefix-skills is for one skill (--skill DIR); a whole task runs its own tree", file=sys.stderr)
        return 2
    if args.skills:
        if args.report is None:  # whole-task mode always leaves its table and plot behind
            label = Path(args.skills).name if args.skills != "sim-experts" else "sim-experts"
            args.report = str(Path("runs") / "eval" / f"{args.task}-{label}.json")
        return run_task(args, seeds, workers)
    return run_skill(args, seeds, workers)


def run_skill(args: argparse.Namespace, seeds: list[int], workers: int) -> int:
    from dataclasses import fields
    from functools import partial

    from hardware.atomic_file import write_json_atomic
    from hardware.sim.sweep import SweepError
    from robomatch_bt.cli._sweep import load_resumable
    from skills.evaluate import EpisodeOutcome, EvalResult, evaluate_skill
    from skills.library import load_skill_dir

    parallel = workers > 1 or args.ray is not None
    directory = Path(args.skill)
    threads = args.threads or (1 if parallel else None)
    try:
        skill = load_skill_dir(
            directory, background=args.background, num_threads=None if parallel else threads, backend=args.backend
        )
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    meta = skill.meta
    if args.image_size:
        h, w = (int(v) for v in args.image_size.lower().split("x"))
        size = (h, w)
    elif meta.get("source_image_size"):
        size = (int(meta["source_image_size"][0]), int(meta["source_image_size"][1]))
    else:
        size = (240, 320)
    policy_cfg: Any = getattr(skill.policy, "cfg", None)
    cams = meta.get("cameras") or (list(policy_cfg.cameras) if policy_cfg is not None else ["cam_high"])
    stop_on = args.stop_on or ("checker" if meta.get("checker") == "learned" else "truth")
    try:
        prefix = prefix_loaders(args, args.task, skill.spec.subtask, num_threads=threads, backend=args.backend)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        skill.policy.close()
        return 2
    names = {f.name for f in fields(EpisodeOutcome)}
    done: dict[int, EpisodeOutcome] = {}
    if args.resume:
        try:
            for d in load_resumable(args.report):
                if int(d["seed"]) in seeds:
                    done[int(d["seed"])] = EpisodeOutcome(**{k: v for k, v in d.items() if k in names})
        except (ValueError, TypeError, KeyError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    pending = [s for s in seeds if s not in done]

    def partial_report() -> dict[str, Any]:
        r = EvalResult(skill.name, args.task, skill.spec.subtask, stop_on, [done[s] for s in seeds if s in done])
        return r.to_dict()

    def report(o: EpisodeOutcome) -> None:
        done[o.seed] = o
        why = f": {o.error}" if o.error else ""
        print(
            f"seed {o.seed}: {'success' if o.success else 'failure'} ({o.steps} steps, {o.seconds:.1f} s){why}",
            file=sys.stderr,
        )
        if args.report:
            write_json_atomic(args.report, partial_report())

    try:
        result = (
            evaluate_skill(
                skill,
                args.task,
                pending,
                cameras=cams,
                image_size=size,
                timeout_s=args.timeout,
                stop_on=stop_on,
                on_episode=report,
                workers=workers,
                ray=args.ray,
                threads=threads or 1,
                loader=partial(
                    load_skill_dir, directory, background=args.background, num_threads=threads, backend=args.backend
                ),
                prefix=prefix,
            )
            if pending
            else EvalResult(skill.name, args.task, skill.spec.subtask, stop_on)
        )
    except (ValueError, SweepError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        skill.policy.close()
    chunk_ms = result.chunk_ms
    for o in result.outcomes:
        done[o.seed] = o
    result = EvalResult(skill.name, args.task, skill.spec.subtask, stop_on, [done[s] for s in seeds], chunk_ms)
    d = result.to_dict()
    d["checker_kind"] = meta.get("checker", "sim")
    d["prefix"] = args.prefix_skills or "expert"
    if args.report:
        write_json_atomic(args.report, d)
    if args.json:
        print(json.dumps(d))
    else:
        print(
            f"{d['skill']} on {d['task']}: {d['successes']}/{d['evaluated']} = {100 * d['success_rate']:.0f}% "
            f"(95% CI {100 * d['success_ci95'][0]:.0f}-{100 * d['success_ci95'][1]:.0f}%; stopped on {stop_on}; "
            f"chunk latency median {d['chunk_ms_median']:.1f} ms, p95 {d['chunk_ms_p95']:.1f} ms)"
        )
        agree = d["checker"]
        print(
            f"checker ({d['checker_kind']}) agrees with the ground truth on "
            f"{agree['on_successes']['agree']}/{agree['on_successes']['n']} attempts that reached the goal and "
            f"{agree['on_failures']['agree']}/{agree['on_failures']['n']} that did not; "
            f"false successes: {agree['false_successes']}"
        )
        if d["prefix_failures"]:
            print(f"expert prefix failed on seeds {d['prefix_failures']} (not counted)")
        errors = [o for o in result.outcomes if o.error]
        if errors:
            print(
                f"{len(errors)} seeds could not run (counted as failures): "
                + ", ".join(f"{o.seed} ({o.error})" for o in errors)
            )
    return 0
