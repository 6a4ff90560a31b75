"""One sentence, end to end, from Python: plan with the offline planner, run on the simulator.

python examples/run_command.py "please clean up the trash" --task clean_trash --seed 3
"""

from __future__ import annotations

import argparse

from hardware.sim.robot import SimRobot
from planners.offline import OfflinePlanner
from robomatch_bt.command import run_command
from robomatch_bt.rendering import RenderEvery
from skills.sim_experts import sim_expert_library


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("instruction", nargs="?", default="please clean up the trash")
    parser.add_argument("--task", default="clean_trash")
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()

    library = sim_expert_library([args.task])
    # The scripted experts need no pixels: render the planner's first look only.
    with RenderEvery(SimRobot(args.task, seed=args.seed, cameras=("cam_high",)), every=0) as robot:
        result = run_command(args.instruction, robot, library, OfflinePlanner(), log_dir="runs")
    print(f"plan: {result.plan.reasoning}")
    print(f"{result.status} in {result.run.ticks} ticks; transitions in {result.run.transitions_file}")
    for s in result.run.subtasks:
        print(f"  {s.skill:<18} {s.status}")
    return 0 if result.status == "SUCCESS" else 1


if __name__ == "__main__":
    raise SystemExit(main())
