"""Random actions from each task's gym action space: does the simulation ever diverge?

    python benchmarks/random_actions.py                      # 10,000 steps on every task
    python benchmarks/random_actions.py --task insertion --steps 2000 --seed 3
    python benchmarks/random_actions.py --json

Each step samples a fresh action uniformly from ``RoboMatchEnv.action_space`` (every joint target
anywhere in its range, base velocity anywhere in its limits) and steps the unwrapped env without
cameras; an episode that ends (success or ``max_steps``) or diverges is reset and the run goes on.
Prints, per task: steps run, divergences (``SimulationDiverged``), observations outside the
observation space, the largest arm joint speed seen (rad/s), wall time and steps per second.
Exits 1 if any task diverged or left its observation space, 2 on a bad task name.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np


def run(task: str, steps: int, seed: int) -> dict[str, Any]:
    """``steps`` random actions on ``task`` (action-space and reset seeds from ``seed``)."""
    from hardware.sim.gym import RoboMatchEnv
    from hardware.sim.robot import SimulationDiverged

    env = RoboMatchEnv(task, cameras=())
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    arm = np.array([k for k in range(14) if k not in (6, 13)])
    diverged: list[int] = []
    outside = 0
    episodes = 1
    max_speed = 0.0
    t0 = time.perf_counter()
    for i in range(steps):
        try:
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        except SimulationDiverged:
            diverged.append(i)
            env.reset()
            episodes += 1
            continue
        if not env.observation_space.contains(obs):
            outside += 1
        max_speed = max(max_speed, float(np.max(np.abs(obs["qvel"][arm]))))
        if terminated or truncated:
            env.reset()
            episodes += 1
    wall = time.perf_counter() - t0
    env.close()
    return {
        "task": task,
        "steps": steps,
        "seed": seed,
        "divergences": len(diverged),
        "diverged_at": diverged[:20],
        "outside_observation_space": outside,
        "episodes": episodes,
        "max_arm_speed": max_speed,
        "wall_s": wall,
        "steps_per_s": steps / wall if wall > 0 else float("nan"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="all", help="a registered task name, or 'all' (every available task)")
    parser.add_argument("--steps", type=int, default=10_000, help="random steps per task, default 10000")
    parser.add_argument("--seed", type=int, default=0, help="seed of the action sampler and the resets, default 0")
    parser.add_argument("--json", action="store_true", help="print one JSON object per task instead of a table")
    args = parser.parse_args(argv)

    from hardware.sim.tasks import UnknownTaskError, select_tasks

    try:
        tasks = select_tasks(args.task)
    except UnknownTaskError as exc:
        print(exc, file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rows = []
    for task in tasks:
        row = run(task, args.steps, args.seed)
        rows.append(row)
        if args.json:
            print(json.dumps(row), flush=True)
    total = time.perf_counter() - t0
    if not args.json:
        print(
            f"{'task':<16} {'steps':>7} {'diverged':>8} {'outside':>7} {'episodes':>8} {'max rad/s':>9} "
            f"{'wall s':>7} {'steps/s':>8}"
        )
        for row in rows:
            print(
                f"{row['task']:<16} {row['steps']:>7} {row['divergences']:>8} {row['outside_observation_space']:>7} "
                f"{row['episodes']:>8} {row['max_arm_speed']:>9.1f} {row['wall_s']:>7.1f} {row['steps_per_s']:>8.0f}"
            )
            if row["divergences"]:
                print(f"{'':<16} diverged at steps {row['diverged_at']}")
        print(f"total wall time {total:.1f} s (seed {args.seed})")
    bad = any(row["divergences"] or row["outside_observation_space"] for row in rows)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
