"""Speed-up of a parallel seed sweep over a serial one, on the same seeds, in one run.

Runs the whole-task evaluation (the task's tree on the scripted experts, as ``robomatch eval
--skills sim-experts`` does) once in this process (``--workers 1``) and once on N worker
processes, checks that every seed's outcome is identical, and prints both wall times and their
ratio. ``--render`` also renders cam_high at 240x320 every step, as a learned-skill evaluation
does (the common case: the physics-only sweep is short enough that starting the workers shows).

    python benchmarks/sweep_speedup.py                       # clean_trash, seeds 0-19, 2 workers
    python benchmarks/sweep_speedup.py --render --seeds 0-11
    python benchmarks/sweep_speedup.py --json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict
from functools import partial

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> int:
    from hardware.sim.sweep import default_workers
    from robomatch_bt.factories import load_library
    from robomatch_bt.task_eval import evaluate_task
    from skills.evaluate import parse_seeds

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="clean_trash")
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--workers", type=int, default=default_workers())
    ap.add_argument("--render", action="store_true", help="render cam_high at 240x320 every step")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)
    library = partial(load_library, "sim-experts", args.task)

    def sweep(workers: int) -> tuple[float, list[dict[str, object]]]:
        t0 = time.perf_counter()
        outcomes = evaluate_task(library, args.task, seeds, render=args.render, workers=workers)
        wall = time.perf_counter() - t0
        return wall, [{k: v for k, v in asdict(o).items() if k != "seconds"} for o in outcomes]

    serial_s, serial = sweep(1)
    parallel_s, parallel = sweep(args.workers)
    result = {
        "task": args.task,
        "seeds": len(seeds),
        "render": args.render,
        "workers": args.workers,
        "cores": default_workers(),
        "serial_s": round(serial_s, 2),
        "parallel_s": round(parallel_s, 2),
        "speedup": round(serial_s / parallel_s, 2),
        "identical": serial == parallel,
        "successes": sum(bool(o["success"]) for o in serial),
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"{args.task}, {len(seeds)} seeds{' (rendering cam_high)' if args.render else ''}: "
            f"serial {serial_s:.1f} s, {args.workers} workers {parallel_s:.1f} s -> {result['speedup']:.2f}x; "
            f"per-seed outcomes {'identical' if result['identical'] else 'DIFFER'}; "
            f"{result['successes']}/{len(seeds)} successes"
        )
    return 0 if result["identical"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
