"""Executive overhead per tick against a bare py_trees tick of the same 50-node tree.

The tree: a Parallel (re-ticking every child) of 7 memoryless Sequences of 6 leaves each, 50
nodes in all. Three sequences end in a skill node (left arm, right arm, base, merged by arms)
whose checker succeeds periodically, so transitions (with s_t and a_t) are written all the
time; the other four are condition-only and restart every tick.
Policies and checkers are trivial, so what differs between the two loops is the executive's
own work: observe, watchdog, status scan for the transition log, merging actions, the safety
filter, act, the transition log writing JSONL to disk (flushed, fsync'd per event on its
background thread), and tick timing.

Two bare baselines on the same nodes, with the observation set by hand:
``py_trees.trees.BehaviourTree(root).tick()`` (what a py_trees user calls) and draining the
``root.tick()`` generator at C speed (the least any tick can cost). The goal (<= 1.05x and
< 1 % of the 20 ms period) is reported against both. Timing on a shared machine is noisy: CPU time of this process (``time.process_time``, which
also counts the log's fsync thread) is measured, and the minimum over repeats is reported. The
goal against ``BehaviourTree.tick`` is judged on the median ratio of ``--pairs`` short paired
runs (the order alternating), since each pair sees the machine at one speed. Run:
``python benchmarks/tick_overhead.py [--ticks N] [--repeats R] [--pairs P]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import py_trees

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hardware.interface import DT, Action, Observation, RobotSpec
from robomatch_bt.context import TickContext, assign_paths
from robomatch_bt.executive import Executive
from robomatch_bt.nodes import ConditionNode, SkillNode
from robomatch_bt.testing import FAKE_SPEC, FunctionChecker, make_skill
from robomatch_bt.transitions import TransitionLog
from skills.base import Check
from skills.library import SkillLibrary


class NullRobot:
    """A robot that costs (almost) nothing: one reused observation whose clock advances on act."""

    def __init__(self, spec: RobotSpec = FAKE_SPEC) -> None:
        self._spec = spec
        self.step_count = 0
        self.obs = Observation.at_rest(np.tile([0.0, -0.96, 1.16, 0.0, -0.3, 0.0, 1.0], 2), spec)

    @property
    def spec(self) -> RobotSpec:
        return self._spec

    def connect(self) -> None: ...

    def disconnect(self) -> None: ...

    def observe(self) -> Observation:
        return self.obs

    def act(self, action: Action) -> None:
        self.step_count += 1
        self.obs.t = self.step_count * DT

    def stop(self) -> None: ...

    def __enter__(self) -> NullRobot:
        return self

    def __exit__(self, *exc: object) -> None: ...


def make_tree() -> py_trees.behaviour.Behaviour:
    """The 50-node benchmark tree (fresh nodes each call)."""
    hold = Action(qpos=np.tile([0.0, -0.96, 1.16, 0.0, -0.3, 0.0, 1.0], 2))
    true_check = Check(True, 1.0, "ok")

    def always(obs: Observation) -> Check:
        return true_check

    def act(obs: Observation) -> Action:
        return hold

    branches = []
    arms_of: list[Any] = ["left", "right", "base"]
    for b in range(7):
        kids: list[py_trees.behaviour.Behaviour] = [
            ConditionNode(FunctionChecker(always), name=f"cond{b}_{i}") for i in range(5)
        ]
        if b < 3:
            period = (97, 101, 103)[b]

            def done(obs: Observation, p: int = period) -> bool:
                return int(round(obs.t / DT)) % p == p - 1

            kids.append(SkillNode(make_skill(f"skill{b}", act=act, done=done, arms=arms_of[b], timeout_s=1e9)))
        else:  # condition-only branches: they succeed and restart every tick
            kids.append(ConditionNode(FunctionChecker(always), name=f"cond{b}_5"))
        branches.append(py_trees.composites.Sequence(f"branch{b}", memory=False, children=kids))
    policy = py_trees.common.ParallelPolicy.SuccessOnAll(synchronise=False)
    root = py_trees.composites.Parallel("root", policy=policy, children=branches)
    n = sum(1 for _ in root.iterate())
    assert n == 50, n
    return root


def bare_per_tick(ticks: int, generator: bool = False) -> float:
    root = make_tree()
    ctx = TickContext()
    ctx.paths = assign_paths(root)
    for node in root.iterate():
        bind = getattr(node, "bind", None)
        if callable(bind):
            bind(ctx)
    robot = NullRobot()
    tree = py_trees.trees.BehaviourTree(root)
    t0 = time.process_time()
    for k in range(ticks):
        ctx.obs = robot.obs
        ctx.tick = k
        ctx.commands.clear()
        if generator:
            deque(root.tick(), maxlen=0)
        else:
            tree.tick()
        robot.act(hold_action())
    return (time.process_time() - t0) / ticks


_HOLD = Action(qpos=np.zeros(14))


def hold_action() -> Action:
    return _HOLD


def executive_per_tick(ticks: int, log_path: Path, fsync: str = "background") -> tuple[float, dict[str, Any]]:
    root = make_tree()
    robot = NullRobot()
    tlog = TransitionLog(log_path, keep_in_memory=False, fsync=fsync)  # type: ignore[arg-type]
    ex = Executive(robot, SkillLibrary(), log=tlog)  # type: ignore[arg-type]
    t0 = time.process_time()
    res = ex.run(root, max_seconds=ticks * DT)
    elapsed = time.process_time() - t0
    tlog.close()
    events = sum(1 for _ in log_path.open())
    assert res.ticks == ticks, (res.ticks, res.reason)
    return elapsed / res.ticks, {"events": events, "tick_ms": res.tick_ms}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--pairs",
        type=int,
        default=20,
        help="short paired runs (BehaviourTree.tick, executive; the order alternating) whose median ratio is the "
        "noise-robust figure: on a shared VM the speed drifts by tens of percent over seconds",
    )
    ap.add_argument(
        "--pair-ticks", type=int, default=3000, help="ticks of each run of a pair (3000: one minute of a 50 Hz run)"
    )
    ap.add_argument("--json", action="store_true")
    ap.add_argument(
        "--fsync", default="background", choices=["background", "sync", "off"], help="transition log fsync mode"
    )
    args = ap.parse_args()
    bare, gen, execu = [], [], []
    info: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        bare_per_tick(200)  # warm-up
        for r in range(args.repeats):
            bare.append(bare_per_tick(args.ticks))
            gen.append(bare_per_tick(args.ticks, generator=True))
            t, info = executive_per_tick(args.ticks, Path(tmp) / f"run{r}.jsonl", args.fsync)
            execu.append(t)
        ratios = []
        for r in range(args.pairs):
            path = Path(tmp) / f"pair{r}.jsonl"
            if r % 2:
                e_pair = executive_per_tick(args.pair_ticks, path, args.fsync)[0]
                b_pair = bare_per_tick(args.pair_ticks)
            else:
                b_pair = bare_per_tick(args.pair_ticks)
                e_pair = executive_per_tick(args.pair_ticks, path, args.fsync)[0]
            ratios.append(e_pair / b_pair)
    b, g, e = min(bare), min(gen), min(execu)
    paired = float(np.median(ratios)) if ratios else None
    out = {
        "nodes": 50,
        "ticks": args.ticks,
        "repeats": args.repeats,
        "bare_BehaviourTree_tick_us": round(b * 1e6, 2),
        "bare_root_tick_generator_us": round(g * 1e6, 2),
        "executive_us_per_tick": round(e * 1e6, 2),
        "ratio_vs_BehaviourTree_tick": round(e / b, 4),
        "paired_median_ratio_vs_BehaviourTree_tick": None if paired is None else round(paired, 4),
        "paired_ratio_quartiles": [round(float(q), 4) for q in np.percentile(ratios, [25, 75])] if ratios else None,
        "pairs": args.pairs,
        "ratio_vs_root_generator": round(e / g, 4),
        "overhead_vs_generator_us": round((e - g) * 1e6, 2),
        "overhead_pct_of_20ms": round(100 * max(e - g, 0.0) / 0.02, 4),
        "transition_events_per_run": info.get("events"),
        "fsync": args.fsync,
        "executive_tick_ms": info.get("tick_ms"),
        "cpu_count": os.cpu_count(),
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>28}: {v}")
        pct_ok = out["overhead_pct_of_20ms"] < 1.0
        for base in ("BehaviourTree_tick", "root_generator"):
            ratio = out[f"ratio_vs_{base}"]
            if base == "BehaviourTree_tick" and paired is not None:
                ratio = paired  # the figure the goal is judged on: robust to the machine's drift
            met = ratio <= 1.05 and pct_ok
            print(f"{'goal vs ' + base:>28}: {'met' if met else 'NOT met'} (<= 1.05x and < 1% of 20 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
