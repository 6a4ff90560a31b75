"""A PVE-DP skill driving a robot in real time at 50 Hz: missed deadlines and tick times.

The executive runs on the wall clock (``WallClock``: one control step per 20 ms, a step that
overruns is a missed deadline) for ``--steps`` steps with one PVE-DP leaf whose checker never
says done. The robot is ``FakeRobot`` (no physics) with camera frames: three fixed 240x320
images per camera, cycled, so every step brings new pixels and nothing else costs time. The
policy prefetches each chunk in its worker thread and encodes ahead, with the largest prefetch
lead its horizon allows, and never waits (``never_wait=True``: until the first chunk is ready the
arms hold); weights are random (latency does not depend on them).

Prints missed deadlines, the control step's p50 / p99 / max (observe + tick + act), how long
``act`` waited for a chunk, and the chunk latency. Goal (#13): 0 missed deadlines in 3,000 steps
with the ``paper`` preset.

    .venv/bin/python benchmarks/realtime_policy.py [--preset paper] [--backend openvino] [--steps 3000] [--threads 2] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time

import numpy as np
import torch

from hardware.interface import DT, Observation
from planners.spec import SkillNodeSpec
from robomatch_bt.executive import Executive
from robomatch_bt.testing import FAKE_SPEC, FakeRobot, FunctionChecker, start_qpos
from skills.base import Skill, SkillSpec
from skills.library import SkillLibrary
from skills.normalize import MinMaxNormalizer
from skills.pvedp.config import preset
from skills.pvedp.model import PVEDPModel
from skills.pvedp.policy import PVEDPPolicy


class CameraFakeRobot(FakeRobot):
    """``FakeRobot`` on the wall clock, with camera frames cycled from a few fixed images."""

    def __init__(self, cameras: tuple[str, ...], size: tuple[int, int]) -> None:
        super().__init__(spec=dataclasses.replace(FAKE_SPEC, lockstep=False))
        rng = np.random.default_rng(0)
        self._frames = {c: [rng.integers(0, 255, (*size, 3), dtype=np.uint8) for _ in range(3)] for c in cameras}

    def observe(self) -> Observation:
        obs = super().observe()
        k = self.step_count % 3
        obs.images = {c: f[k] for c, f in self._frames.items()}
        return obs


def run(preset_name: str, backend: str, steps: int, threads: int) -> dict[str, object]:
    torch.set_num_threads(threads)
    cfg = preset(preset_name)
    torch.manual_seed(0)
    model = PVEDPModel(cfg).eval()
    q0 = start_qpos(FAKE_SPEC)
    # actions within a few centimetres of the start pose: a random network then commands small moves
    lo = np.concatenate([q0 - 0.05, [-0.1, -0.1]])
    hi = np.concatenate([q0 + 0.05, [0.1, 0.1]])
    stats = {
        "state": {"min": [-1.0] * cfg.state_dim, "max": [1.0] * cfg.state_dim},
        "action": {"min": lo[: cfg.action_dim].tolist(), "max": hi[: cfg.action_dim].tolist()},
    }
    room = cfg.horizon - cfg.n_obs_steps - cfg.n_action_steps
    policy = PVEDPPolicy(
        model,
        MinMaxNormalizer(stats),
        backend=backend,
        num_threads=threads,
        never_wait=True,
        prefetch_lead=room,
    )
    robot = CameraFakeRobot(cfg.cameras, (240, 320))
    spec = SkillSpec(name="pvedp_realtime", description="PVE-DP, never done", arms="both", timeout_s=steps * DT + 60)
    library = SkillLibrary([Skill(spec=spec, policy=policy, checker=FunctionChecker(lambda obs: False))])
    # warm up the engine (its first call compiles) before the clock starts
    policy.predict_chunk([policy._frame(robot.observe())] * cfg.n_obs_steps)
    with robot:
        executive = Executive(robot, library, dt=DT, lockstep=False, watchdog_s=None)
        t0 = time.perf_counter()
        result = executive.run(SkillNodeSpec(name="pvedp_realtime"), max_seconds=steps * DT)
        wall = time.perf_counter() - t0
    policy.close()
    return {
        "preset": preset_name,
        "backend": policy.engine.name,
        "precision": policy.engine.precision,
        "threads": threads,
        "steps": result.ticks,
        "wall_s": round(wall, 2),
        "missed_deadlines": result.missed_deadlines,
        "tick_ms": result.tick_ms,
        "prefetch_lead": policy.prefetch_lead,
        "chunk_budget_ms": round((policy.prefetch_lead + 1) * DT * 1e3, 1),
        "chunks": len(policy.chunk_ms),
        "chunk_ms_p50": round(statistics.median(policy.chunk_ms), 1) if policy.chunk_ms else None,
        "chunk_ms_max": round(max(policy.chunk_ms), 1) if policy.chunk_ms else None,
        "wait_ms_max": round(max(policy.wait_ms), 2) if policy.wait_ms else None,
        "held_steps": policy.held_steps,
        "status": result.status,
        "reason": result.reason,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--backend", default="openvino")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    row = run(args.preset, args.backend, args.steps, args.threads)
    if args.json:
        print(json.dumps(row))
        return 0
    tick = row["tick_ms"]
    print(
        f"{row['preset']} on {row['backend']} {row['precision']}, {row['threads']} threads: {row['steps']} steps at 50 Hz "
        f"in {row['wall_s']} s; missed deadlines {row['missed_deadlines']}"
    )
    print(f"  control step ms: p50 {tick.get('p50')}, p99 {tick.get('p99')}, max {tick.get('max')}")  # type: ignore[union-attr]
    print(
        f"  chunks {row['chunks']}: p50 {row['chunk_ms_p50']} ms, max {row['chunk_ms_max']} ms (budget with prefetch lead "
        f"{row['prefetch_lead']}: {row['chunk_budget_ms']} ms); longest wait in act {row['wait_ms_max']} ms; "
        f"steps held for a chunk not yet ready: {row['held_steps']}"
    )
    print(f"  goal: 0 missed deadlines -> {'met' if row['missed_deadlines'] == 0 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
