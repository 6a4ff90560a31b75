"""What a transfer_cube tree's success is worth 0.5 s later: is the cube still in the left gripper?

``robomatch eval --skills`` counts the whole task done when the tree ends SUCCESS and the task's
success predicate (a left finger on the cube, the cube off the table, no right finger on it) holds
at that instant. That instant reading is also ACT's simulated convention, but a cube falling past a
left finger meets it too. This diagnostic replays the evaluation of a library on the given seeds
and, after each success, keeps the robot's last command for ``--hold`` control steps and reads
whether the cube is still off the table and touched by a left finger (the right hand may still
brush it: the scripted expert's own hand-over ends with the right fingers half open against it).

    MUJOCO_GL=egl .venv/bin/python scripts/transfer_cube_after_success.py --skills DIR --seeds 1000-1049 \\
        [--backend openvino] [--hold 25]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from typing import Any

from hardware.interface import Action
from hardware.sim.tasks.transfer_cube import CUBE, CUBE_HALF, left_touch, off_table
from robomatch_bt.command import cameras_needed
from robomatch_bt.factories import load_library
from robomatch_bt.task_eval import TaskEvalJob, TaskOutcome
from skills.evaluate import parse_seeds


@dataclass
class _AfterSuccess(TaskEvalJob):
    """``TaskEvalJob`` that also reads the cube ``hold`` steps after a success."""

    hold: int = 25

    def setup(self) -> None:
        super().setup()
        robot = self._robot
        send = robot.act
        self.last: Action | None = None

        def act(action: Action) -> None:
            send(action)
            self.last = action

        robot.act = act  # type: ignore[method-assign]

    def run(self, seed: int) -> tuple[TaskOutcome, bool | None]:  # type: ignore[override]
        outcome = super().run(seed)
        if not outcome.success or self.last is None:
            return outcome, None
        robot = self._robot
        hold = Action(qpos=self.last.qpos, spec=robot.spec)
        for _ in range(self.hold):
            robot.act(hold)
        sim = robot.observe().sim
        assert sim is not None
        return outcome, bool(left_touch(sim) and off_table(sim, CUBE, CUBE_HALF))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--skills", required=True, help="a directory of trained skills (or 'sim-experts')")
    ap.add_argument("--seeds", default="1000-1049", help="LO-HI (default 1000-1049)")
    ap.add_argument("--hold", type=int, default=25, help="control steps the last command is kept (default 25 = 0.5 s)")
    ap.add_argument("--backend", default=None, help="the learned policies' inference engine")
    ap.add_argument("--image-size", default="240x320", help="HxW frames (default 240x320)")
    args = ap.parse_args()
    h, w = (int(v) for v in args.image_size.split("x"))
    library = load_library(args.skills, "transfer_cube", backend=args.backend)
    cams = cameras_needed(library, ("cam_high",))
    job = _AfterSuccess(library, "transfer_cube", cams, (h, w), args.skills != "sim-experts", hold=args.hold)
    job.setup()
    rows: list[dict[str, Any]] = []
    try:
        for seed in parse_seeds(args.seeds):
            outcome, kept = job.run(seed)
            rows.append({"seed": seed, "success": outcome.success, "kept": kept})
            print(json.dumps(rows[-1]), flush=True)
    finally:
        job.close()
    successes = [r for r in rows if r["success"]]
    n_kept = sum(bool(r["kept"]) for r in successes)
    print(
        f"{len(successes)}/{len(rows)} successes; cube still in the left gripper {args.hold} steps later: "
        f"{n_kept}/{len(successes)}"
    )


if __name__ == "__main__":
    main()
