"""Compose a task nobody defined — "bin the trash, then park somewhere else" — from library skills.

The tree uses a retry (grasping may slip), a fallback (skip the trip to the bin when the trash is
already in it) and a classical skill (drive the base to a parking pose), then runs in simulation.

    python examples/compose_new_task.py --seed 2
"""

from __future__ import annotations

import argparse

from planners.spec import tree_to_json
from robomatch_bt import condition, fallback, retry, sequence, skill
from robomatch_bt.testing import run_tree_in_sim


def bin_and_park(park_x: float = -0.6, park_y: float = 0.4) -> object:
    return sequence(
        retry(skill("grasp_trash"), attempts=3),
        fallback(
            condition("throw_trash", label="trash already in the bin?"),
            sequence(skill("move_to_bin"), skill("throw_trash")),
        ),
        skill("move_base", x=park_x, y=park_y, theta=0.0, label="park"),
        skill("home_arms"),
        label="bin the trash, then park",
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=2)
    args = parser.parse_args()
    tree = bin_and_park()
    print(tree_to_json(tree))  # type: ignore[arg-type]
    result = run_tree_in_sim(tree, task="clean_trash", seed=args.seed)  # type: ignore[arg-type]
    print(f"{result.status}: {result.reason}")
    for s in result.subtasks:
        print(f"  {s.skill:<16} {s.status:<8} ticks {s.start_tick}-{s.end_tick}")
    return 0 if result.status == "SUCCESS" else 1


if __name__ == "__main__":
    raise SystemExit(main())
