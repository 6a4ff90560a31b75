"""Watch a run in Rerun: every camera, joints, quaternions, the base, the robot in 3-D, the tree, the log.

python examples/visualise.py --out run.rrd     # then: rerun run.rrd
python examples/visualise.py --spawn           # a live viewer (needs a display)
"""

from __future__ import annotations

import argparse

from hardware.sim.robot import SimRobot
from planners.offline import OfflinePlanner
from robomatch_bt.command import run_command
from robomatch_bt.rendering import RenderEvery
from robomatch_bt.viz import RecordingRobot, RerunSink
from skills.sim_experts import sim_expert_library


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--instruction", default="put the trash in the bin")
    parser.add_argument("--task", default="clean_trash")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="run.rrd", help="the .rrd file to write")
    parser.add_argument("--spawn", action="store_true", help="feed a live viewer instead of a file")
    args = parser.parse_args()

    sim = SimRobot(args.task, seed=args.seed, cameras=("cam_high",))
    # the sink's blueprint shows every camera of the robot; the wrist cameras, which this run
    # does not render, are rendered for the recording alone at a lower rate and size
    sink = RerunSink.for_robot(sim, None if args.spawn else args.out, spawn=args.spawn, camera_every=2)
    robot = RecordingRobot(RenderEvery(sim, every=2), sink)  # cam_high frames at 25 Hz
    with sink, robot:
        result = run_command(args.instruction, robot, sim_expert_library([args.task]), OfflinePlanner(), sink=sink)
    print(f"{result.status}; recording: {args.out if not args.spawn else 'live viewer'}")
    return 0 if result.status == "SUCCESS" else 1


if __name__ == "__main__":
    raise SystemExit(main())
