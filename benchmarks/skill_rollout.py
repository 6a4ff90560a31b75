"""A learned skill's rollout in the simulator with its cameras, as an evaluation runs it: real-time factor.

One PVE-DP policy (random weights: the time a step takes does not depend on them) drives a
``SimRobot`` in lockstep with the cameras its preset reads, at the frame size evaluations
render (240x320), for ``--steps`` control steps per run. Two rows, alternating, best of
``--repeats`` each: cameras rendered on every observation (the baseline, as before lazy images)
and rendered only when the policy reads them (``SimRobot(lazy_images=True)``, what ``robomatch
eval`` uses). Each prints control steps per second of wall time, the real-time factor (50 Hz =
1x), renders per step and the ratio to the baseline, and the goal of #13 (a learned-skill
rollout with its cameras >= 3x real time).

    MUJOCO_GL=egl .venv/bin/python benchmarks/skill_rollout.py [--preset cpu-crop] [--cameras cam_high,cam_left_wrist,cam_right_wrist] [--backend openvino] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from hardware.interface import DT, START_ARM_QPOS, Action
from hardware.sim.robot import SimRobot
from skills.normalize import MinMaxNormalizer
from skills.pvedp.config import preset
from skills.pvedp.model import PVEDPModel
from skills.pvedp.policy import PVEDPPolicy


def make_policy(preset_name: str, cameras: tuple[str, ...] | None, backend: str, threads: int) -> PVEDPPolicy:
    cfg = preset(preset_name)
    if cameras:
        cfg = cfg.model_copy(update={"cameras": cameras})
    torch.manual_seed(0)
    model = PVEDPModel(cfg).eval()
    robot_start = np.tile(START_ARM_QPOS, 2)  # both arms at the start pose
    # actions within a few centimetres of the start pose: a random network then makes small moves
    lo = np.concatenate([robot_start - 0.05, [-0.05, -0.05]])
    hi = np.concatenate([robot_start + 0.05, [0.05, 0.05]])
    stats = {
        "state": {"min": [-1.0] * cfg.state_dim, "max": [1.0] * cfg.state_dim},
        "action": {"min": lo[: cfg.action_dim].tolist(), "max": hi[: cfg.action_dim].tolist()},
    }
    return PVEDPPolicy(model, MinMaxNormalizer(stats), backend=backend, num_threads=threads, background=True)


def rollout(policy: PVEDPPolicy, task: str, steps: int, lazy: bool) -> dict[str, float]:
    """Control steps per wall second and renders per step of one rollout from seed 0."""
    with SimRobot(task, seed=0, cameras=policy.cfg.cameras, lazy_images=lazy) as robot:
        obs = robot.reset(0)
        policy.reset()
        renderer = robot._renderer
        before = renderer.renders if renderer is not None else 0
        t0 = time.perf_counter()
        for _ in range(steps):
            action = policy.act(obs)
            robot.act(Action(qpos=action.qpos, base_vel=action.base_vel))
            obs = robot.observe()
        wall = time.perf_counter() - t0
        renders = (renderer.renders if renderer is not None else 0) - before
    return {"steps_per_s": steps / wall, "x_real_time": steps * DT / wall, "renders_per_step": renders / steps}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="cpu-crop")
    ap.add_argument(
        "--cameras",
        default="cam_high,cam_left_wrist,cam_right_wrist",
        help="the policy's cameras (default: the paper's three, as the tables' skills; '' = the preset's)",
    )
    ap.add_argument("--task", default="transfer_cube")
    ap.add_argument("--backend", default="openvino")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=200, help="control steps per run (default 200)")
    ap.add_argument("--repeats", type=int, default=3, help="alternating runs of each row (default 3)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cameras = tuple(c for c in args.cameras.split(",") if c) or None
    policy = make_policy(args.preset, cameras, args.backend, args.threads)
    try:
        rollout(policy, args.task, 20, lazy=True)  # warm up the engine and the renderer
        runs: dict[str, list[dict[str, float]]] = {"every observation": [], "when read (lazy)": []}
        for _ in range(args.repeats):
            runs["every observation"].append(rollout(policy, args.task, args.steps, lazy=False))
            runs["when read (lazy)"].append(rollout(policy, args.task, args.steps, lazy=True))
    finally:
        policy.close()
    best = {k: max(v, key=lambda r: r["steps_per_s"]) for k, v in runs.items()}
    base = best["every observation"]["steps_per_s"]
    lazy = best["when read (lazy)"]
    out = {
        "preset": args.preset,
        "cameras": list(policy.cfg.cameras),
        "backend": policy.engine.name,
        "threads": args.threads,
        "steps": args.steps,
        "rows": {
            k: {**{m: round(x, 3) for m, x in r.items()}, "vs_baseline": round(r["steps_per_s"] / base, 3)}
            for k, r in best.items()
        },
        "goal_3x_real_time_met": lazy["x_real_time"] >= 3.0,
        "load": os.getloadavg()[0],
    }
    if args.json:
        print(json.dumps(out))
        return 0
    print(
        f"{args.preset} with {len(policy.cfg.cameras)} cameras at 240x320 on {policy.engine.name}, {args.threads} thread(s), "
        f"{args.task}, {args.steps} steps a run, best of {args.repeats}; load {out['load']:.1f}"
    )
    print(f"{'cameras rendered':<20} {'steps/s':>8} {'x real':>7} {'renders/step':>13} {'vs baseline':>12}")
    for k, r in out["rows"].items():  # type: ignore[union-attr]
        print(
            f"{k:<20} {r['steps_per_s']:>8.1f} {r['x_real_time']:>6.2f}x {r['renders_per_step']:>13.2f} {r['vs_baseline']:>11.2f}x"
        )
    print(
        f"goal: a learned-skill rollout with its cameras >= 3x real time: {'met' if out['goal_3x_real_time_met'] else 'NOT met'} ({lazy['x_real_time']:.2f}x)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
