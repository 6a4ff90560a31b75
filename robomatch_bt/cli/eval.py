"""``robomatch eval``: success rates in simulation on unseen seeds.

Two modes. ``--skill DIR``: one trained skill on its subtask, started from the scripted expert's
prefix; reports its success and its checker's agreement with the ground truth. ``--skills
trained|sim-experts|DIR``: the whole task through its behaviour tree (every subtask a skill of
that library, learned skills ended by their learned checkers), success after each stage and of
the whole task, with Wilson 95% intervals; ``--report FILE.json`` also writes FILE.md (a table)
and FILE.png (a plot).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

EPILOG = """examples:
  robomatch eval --skill trained/grasp_cube --task transfer_cube --seeds 100-119
  robomatch eval --skill trained/grasp_cube --task transfer_cube --seeds 100-104 --background --json
  robomatch eval --skills trained --task transfer_cube --seeds 1000-1049 --report docs/results/transfer_cube.json
  robomatch eval --skills sim-experts --task clean_trash --seeds 0-19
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
    p.add_argument("--task", required=True, help="simulated task whose scene the skill runs in")
    p.add_argument("--seeds", default="100-119", help="seeds, e.g. 100-119 or 3,5,8 (default 100-119)")
    p.add_argument("--timeout", type=float, default=None, help="seconds per attempt (default: the subtask's)")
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
    p.add_argument("--report", default=None, metavar="FILE", help="also write the JSON report to FILE")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run_task(args: argparse.Namespace, seeds: list[int]) -> int:
    from tqdm import tqdm

    from robomatch_bt.command import cameras_needed, load_library
    from robomatch_bt.task_eval import evaluate_task, markdown_table, plot_stages, summarise

    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    try:
        library = load_library(args.skills, args.task, sim_checkers=args.sim_checkers)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    learned = args.skills != "sim-experts"
    bar = tqdm(total=len(seeds), desc=f"eval {args.task}", unit="seed", file=sys.stderr)
    done = {"ok": 0}

    def tick(o: Any) -> None:
        done["ok"] += int(o.success)
        bar.update(1)
        bar.set_postfix(success=f"{done['ok']}/{bar.n}")

    try:
        outcomes = evaluate_task(
            library,
            args.task,
            seeds,
            cameras=cameras_needed(library, ("cam_high",)),
            render=learned,
            on_episode=tick,
        )
    except (ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
    summary = summarise(args.task, args.skills, outcomes)
    table = markdown_table(summary)
    if args.report:
        report = Path(args.report)
        report.parent.mkdir(parents=True, exist_ok=True)
        report.write_text(json.dumps(summary, indent=1))
        report.with_suffix(".md").write_text(table)
        plot_stages(summary, report.with_suffix(".png"))
    if args.json:
        print(json.dumps(summary))
    else:
        print(table)
        for r in summary["ran"]:
            print(f"  {r['skill']}: policy {r['policy']}, checker {r['checker']}")
    return 0


def run(args: argparse.Namespace) -> int:
    from skills.evaluate import evaluate_skill, parse_seeds
    from skills.pvedp.skill import load_skill

    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.skills:
        return run_task(args, seeds)
    directory = Path(args.skill)
    try:
        skill = load_skill(directory, background=args.background, num_threads=args.threads)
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

    def report(o: Any) -> None:
        print(
            f"seed {o.seed}: {'success' if o.success else 'failure'} ({o.steps} steps, {o.seconds:.1f} s)",
            file=sys.stderr,
        )

    stop_on = args.stop_on or ("checker" if meta.get("checker") == "learned" else "truth")
    try:
        result = evaluate_skill(
            skill,
            args.task,
            seeds,
            cameras=cams,
            image_size=size,
            timeout_s=args.timeout,
            stop_on=stop_on,
            on_episode=report,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    d = result.to_dict()
    d["checker_kind"] = meta.get("checker", "sim")
    if args.report:
        Path(args.report).write_text(json.dumps(d, indent=1))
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
    return 0
