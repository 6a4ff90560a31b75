"""Simulated RoboMatch throughput: control steps per second, as a real-time factor (1.0 = 50 steps/s).

    MUJOCO_GL=egl python benchmarks/sim_throughput.py [--task clean_trash] [--steps 500]

Rows: a bare ``mj_step`` loop on the same model, from the same reset state and with the same
arm and base motion (10 physics steps per control step, the baseline, run in this process), then ``SimRobot.act`` + ``observe`` with no camera, and with 1
and 3 cameras at 240x320 and 480x640. Each row prints steps/s, the real-time factor and the
ratio to the bare baseline (the physics rows: best of alternating repeats), in wall-clock time and in this process's CPU time (on a shared
machine the CPU-time figure is the steadier one; the renderer's threads count in it). Goals: physics alone >= 50x real time and >= 0.7x the bare loop; 3 cameras at 240x320 >= 1x.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")


Rate = tuple[float, float]
"""(control steps per wall-clock second, control steps per second of this process's CPU time)."""


def _rates(steps: int, wall0: float, cpu0: float) -> Rate:
    return steps / (time.perf_counter() - wall0), steps / max(time.process_time() - cpu0, 1e-9)


def _best(runs: list[Rate]) -> Rate:
    """The fastest wall-clock and the fastest CPU-time rate among repeated runs."""
    return max(r[0] for r in runs), max(r[1] for r in runs)


def wave(k: int) -> float:
    """The left waist's target at control step ``k``: a gentle wave, so the physics does real work."""
    return 0.3 * math.sin(k / 20)


BASE_CMD = (0.1, 0.2)
"""Base (v, omega) in every row, so both sides of a ratio move the same."""


def bare_steps_per_s(task: str, steps: int) -> Rate:
    """The baseline: ``mj_step`` x10 per control step from the state ``SimRobot`` starts in (its
    reset seed 0), with the same waving target and base motion written straight into MjData."""
    import mujoco

    from hardware.sim.robot import SimRobot

    robot = SimRobot(task, seed=0, render=False)
    model, data = robot.model, copy.copy(robot.data)
    act = int(model.actuator("left_waist").id)
    base = int(model.joint("base_x").dofadr[0])
    v, w = BASE_CMD
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        data.ctrl[act] = wave(k)
        yaw = data.qpos[base + 2]
        data.qvel[base : base + 3] = (v * math.cos(yaw), v * math.sin(yaw), w)
        mujoco.mj_step(model, data, 10)
    return _rates(steps, wall0, cpu0)


def robot_steps_per_s(task: str, cameras: tuple[str, ...], size: tuple[int, int], steps: int) -> Rate:
    import numpy as np

    from hardware.interface import Action
    from hardware.sim.robot import SimRobot

    robot = SimRobot(task, seed=0, cameras=cameras, image_size=size, render=bool(cameras))
    robot.connect()
    obs = robot.observe()
    target = obs.qpos.copy()
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        target[0] = wave(k)
        robot.act(Action(qpos=target, base_vel=np.array(BASE_CMD)))
        obs = robot.observe()
    rate = _rates(steps, wall0, cpu0)
    assert set(obs.images) == set(cameras)
    robot.disconnect()
    return rate


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="clean_trash")
    parser.add_argument("--steps", type=int, default=500, help="control steps per physics-only row (default 500)")
    parser.add_argument("--repeats", type=int, default=5, help="alternating runs of the physics rows (default 5)")
    parser.add_argument("--render-steps", type=int, default=60, help="control steps per camera row (default 60)")
    args = parser.parse_args(argv)

    bare_steps_per_s(args.task, 50)  # warm up
    # the two physics rows alternate, best of --repeats each: a busy neighbour slows whichever
    # row it lands on, and the best of several alternating runs is what each loop can do here
    bare_runs: list[Rate] = []
    robot_runs: list[Rate] = []
    for _ in range(args.repeats):
        bare_runs.append(bare_steps_per_s(args.task, args.steps))
        robot_runs.append(robot_steps_per_s(args.task, (), (240, 320), args.steps))
    base = _best(bare_runs)
    three = ("cam_high", "cam_left_wrist", "cam_right_wrist")
    rows: list[tuple[str, Rate]] = [("bare mj_step x10 (baseline)", base)]
    rows.append(("SimRobot, physics only", _best(robot_runs)))
    for size in ((240, 320), (480, 640)):
        for cams in (("cam_high",), three):
            label = f"SimRobot, {len(cams)} camera{'s' if len(cams) > 1 else ''} {size[0]}x{size[1]}"
            rows.append((label, robot_steps_per_s(args.task, cams, size, args.render_steps)))
    print(
        f"task {args.task}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}"
    )
    print("wall: control steps per wall-clock second; cpu: per second of this process's CPU time (all its threads)")
    print(f"{'configuration':<34} {'wall /s':>8} {'x real':>7} {'vs bare':>8} {'cpu /s':>8} {'x real':>7}")
    for label, (wall, cpu) in rows:
        print(f"{label:<34} {wall:>8.1f} {wall / 50:>6.1f}x {wall / base[0]:>8.2f} {cpu:>8.1f} {cpu / 50:>6.1f}x")
    physics = rows[1][1][0] / 50
    cams3 = rows[3][1][0] / 50
    ratio = rows[1][1][1] / base[1]
    print(f"goals (wall): physics >= 50x: {'met' if physics >= 50 else 'NOT met'} ({physics:.1f}x); ", end="")
    print(f"physics >= 0.7x bare (cpu): {'met' if ratio >= 0.7 else 'NOT met'} ({ratio:.2f}x); ", end="")
    print(f"3 cameras 240x320 >= 1x: {'met' if cams3 >= 1 else 'NOT met'} ({cams3:.2f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
