"""The seed sweep engine: ordered results, identical across backends, crashes fail one seed."""

from __future__ import annotations

import importlib.util
import os
import time
from dataclasses import dataclass

import pytest

from hardware.sim.sweep import SeedJob, SweepError, parse_workers, run_sweep


@dataclass
class SquareJob(SeedJob):
    """Squares the seed; seed 13 raises, seed 66 kills its own worker process."""

    delay: float = 0.0
    die_on: int = 66

    def setup(self) -> None:
        self.pid = os.getpid()

    def run(self, seed: int) -> tuple[int, int]:
        if seed == 13:
            raise ValueError("unlucky seed")
        if seed == self.die_on:
            os._exit(3)
        time.sleep(self.delay * (seed % 3))
        return seed * seed, self.pid


@dataclass
class BrokenSetup(SeedJob):
    def setup(self) -> None:
        raise FileNotFoundError("no such skill directory: /nowhere")

    def run(self, seed: int) -> int:  # pragma: no cover - never reached
        return seed


def test_in_process_results_come_in_seed_order_and_a_raising_seed_fails_alone() -> None:
    got = run_sweep(SquareJob(), [5, 13, 2])
    assert [r.seed for r in got] == [5, 13, 2]
    assert got[0].value[0] == 25 and got[2].value[0] == 4
    assert not got[1].ok and "ValueError: unlucky seed" in (got[1].error or "")
    assert got[0].value[1] == os.getpid()


def test_two_worker_processes_give_the_serial_values_and_a_dead_worker_fails_only_its_seed() -> None:
    seeds = [3, 66, 1, 13, 7, 4, 9]
    seen: list[int] = []
    got = run_sweep(SquareJob(delay=0.05), seeds, workers=2, on_result=lambda r: seen.append(r.seed))
    assert [r.seed for r in got] == seeds
    assert sorted(seen) == sorted(seeds)
    by = {r.seed: r for r in got}
    assert "exited with code 3" in (by[66].error or "")
    assert "unlucky" in (by[13].error or "")
    for s in (3, 1, 7, 4, 9):
        assert by[s].value[0] == s * s
    pids = {by[s].value[1] for s in (3, 1, 7, 4, 9)}
    assert os.getpid() not in pids


def test_a_failing_setup_stops_the_sweep_with_the_reason() -> None:
    for workers in (1, 2):
        with pytest.raises(SweepError, match="no such skill directory"):
            run_sweep(BrokenSetup(), [1, 2, 3], workers=workers)


def test_until_stops_handing_out_seeds() -> None:
    got = run_sweep(SquareJob(), range(20), until=lambda done: sum(r.ok for r in done) >= 3)
    assert [r.seed for r in got] == [0, 1, 2]
    par = run_sweep(SquareJob(), range(20), workers=2, until=lambda done: sum(r.ok for r in done) >= 3)
    assert 3 <= len(par) <= 4 and [r.seed for r in par] == list(range(len(par)))


def test_workers_flag_values() -> None:
    assert parse_workers("3") == 3
    assert parse_workers("auto") >= 1
    for bad in ("0", "-2", "many"):
        with pytest.raises(ValueError, match="--workers"):
            parse_workers(bad)
    with pytest.raises(ValueError, match="distinct"):
        run_sweep(SquareJob(), [1, 1])


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (pip install ray)")
def test_a_local_ray_gives_the_same_results() -> None:
    seeds = [3, 13, 1, 7]
    got = run_sweep(SquareJob(die_on=-1), seeds, workers=2, ray="local")
    assert [r.seed for r in got] == seeds
    assert [r.value[0] if r.ok else None for r in got] == [9, None, 1, 49]
    assert "unlucky" in (got[1].error or "")
