"""Scripted-expert success over N seeds for any registered task, printed as a table.

    python benchmarks/expert_success.py --task clean_trash --seeds 50
    python benchmarks/expert_success.py --task all --json

Rollouts run without rendering (privileged state only). Prints, per task: success rate, the
rate of reaching each stage, mean / max episode length, the failed seeds, and wall time.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any


def evaluate(task: str, seeds: list[int], max_steps: int | None) -> dict[str, Any]:
    from hardware.sim.robot import SimRobot
    from hardware.sim.rollout import rollout_expert

    robot = SimRobot(task, seed=seeds[0], render=False)
    results = []
    t0 = time.perf_counter()
    for seed in seeds:
        robot.reset(seed)
        results.append(rollout_expert(robot, max_steps=max_steps))
    wall = time.perf_counter() - t0
    names = [s.name for s in results[0].stages]
    steps = [r.steps for r in results]
    return {
        "task": task,
        "episodes": len(results),
        "success_rate": sum(r.success for r in results) / len(results),
        "stage_rates": {n: sum(r.stages[i].success for r in results) / len(results) for i, n in enumerate(names)},
        "mean_steps": sum(steps) / len(steps),
        "max_steps": max(steps),
        "failed_seeds": [r.seed for r in results if not r.success],
        "wall_s": wall,
        "control_steps_per_s": sum(steps) / wall if wall > 0 else float("nan"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="clean_trash", help="a registered task name, or 'all' (every available task)")
    parser.add_argument("--seeds", type=int, default=50, help="number of seeds (0..N-1), default 50")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--max-steps", type=int, default=None, help="override the task's episode limit")
    parser.add_argument("--json", action="store_true", help="print one JSON object per task instead of a table")
    args = parser.parse_args(argv)

    from hardware.sim.tasks import UnknownTaskError, select_tasks

    try:
        tasks = select_tasks(args.task)
    except UnknownTaskError as exc:
        print(exc, file=sys.stderr)
        return 2
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    rows = []
    for task in tasks:
        try:
            rows.append(evaluate(task, seeds, args.max_steps))
        except (UnknownTaskError, ImportError) as exc:
            print(f"{task}: cannot load ({exc})", file=sys.stderr)
    if args.json:
        for row in rows:
            print(json.dumps(row))
        return 0
    print(f"{'task':<16} {'episodes':>8} {'success':>8} {'mean steps':>10} {'max':>6} {'wall s':>7}  stages")
    for row in rows:
        stages = "  ".join(f"{n} {100 * r:.0f}%" for n, r in row["stage_rates"].items())
        print(
            f"{row['task']:<16} {row['episodes']:>8} {100 * row['success_rate']:>7.0f}% {row['mean_steps']:>10.0f} "
            f"{row['max_steps']:>6} {row['wall_s']:>7.1f}  {stages}"
        )
        if row["failed_seeds"]:
            print(f"{'':<16} failed seeds: {row['failed_seeds']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
