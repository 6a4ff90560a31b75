"""``robomatch eval``: success rate of a trained skill in simulation on unseen seeds."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

EPILOG = """examples:
  robomatch eval --skill trained/grasp_cube --task transfer_cube --seeds 100-119
  robomatch eval --skill trained/grasp_cube --task transfer_cube --seeds 100-104 --background --json
"""


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate a trained skill in simulation",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--skill", required=True, help="trained skill directory (with skill.json)")
    p.add_argument("--task", required=True, help="simulated task whose scene the skill runs in")
    p.add_argument("--seeds", default="100-119", help="seeds, e.g. 100-119 or 3,5,8 (default 100-119)")
    p.add_argument("--timeout", type=float, default=None, help="seconds per attempt (default: the subtask's)")
    p.add_argument("--image-size", default=None, help="HxW to render (default: what the demonstrations used)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--background", action="store_true", help="compute the next chunk while the current one runs")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from skills.evaluate import evaluate_skill, parse_seeds
    from skills.pvedp.skill import load_skill

    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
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

    try:
        result = evaluate_skill(
            skill, args.task, seeds, cameras=cams, image_size=size, timeout_s=args.timeout, on_episode=report
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    d = result.to_dict()
    if args.json:
        print(json.dumps(d))
    else:
        print(
            f"{d['skill']} on {d['task']}: {d['successes']}/{d['evaluated']} = {100 * d['success_rate']:.0f}% "
            f"(chunk latency median {d['chunk_ms_median']:.1f} ms, p95 {d['chunk_ms_p95']:.1f} ms)"
        )
        if d["prefix_failures"]:
            print(f"expert prefix failed on seeds {d['prefix_failures']} (not counted)")
    return 0
