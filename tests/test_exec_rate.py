"""The rate keeper alone: lockstep or wall clock, chosen explicitly, and deadline accounting."""

from __future__ import annotations

import dataclasses

import pytest

from robomatch_bt.compose import skill
from robomatch_bt.executive import Executive
from robomatch_bt.rate import Lockstep, WallClock, rate_keeper
from robomatch_bt.testing import FAKE_SPEC, FakeRobot, after_steps, make_skill
from skills.library import SkillLibrary

WALL_SPEC = dataclasses.replace(FAKE_SPEC, lockstep=False)


class FakeTime:
    """A clock that only moves when told to, and a sleep that moves it."""

    def __init__(self) -> None:
        self.t = 100.0
        self.slept: list[float] = []

    def clock(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.t += s


def test_the_robots_spec_chooses_and_an_explicit_choice_overrides() -> None:
    assert isinstance(rate_keeper(FakeRobot(), 0.02), Lockstep)
    assert isinstance(rate_keeper(FakeRobot(spec=WALL_SPEC), 0.02), WallClock)
    assert isinstance(rate_keeper(FakeRobot(), 0.02, lockstep=False), WallClock)
    assert isinstance(rate_keeper(FakeRobot(spec=WALL_SPEC), 0.02, lockstep=True), Lockstep)


def test_a_step_counter_alone_no_longer_means_simulation() -> None:
    robot = FakeRobot(spec=WALL_SPEC)
    assert hasattr(robot, "step_count")
    ex = Executive(robot, SkillLibrary([make_skill("s", done=after_steps(2))]), watchdog_s=None)
    assert not ex.lockstep
    assert not ex.run(skill("s")).lockstep


def test_dt_must_be_positive() -> None:
    with pytest.raises(ValueError, match="dt must be positive"):
        rate_keeper(FakeRobot(), 0.0)


def test_lockstep_never_sleeps_or_misses() -> None:
    rate = Lockstep(0.02)
    rate.start()
    rate.pace(1e9)
    assert rate.lockstep and rate.missed_deadlines == 0


def test_wall_clock_sleeps_out_the_period() -> None:
    ft = FakeTime()
    rate = WallClock(0.02, clock=ft.clock, sleep=ft.sleep)
    rate.start()  # first deadline at 100.02
    ft.t += 0.005
    rate.pace(ft.t)
    assert ft.slept == [pytest.approx(0.015)] and ft.t == pytest.approx(100.02)
    ft.t += 0.01
    rate.pace(ft.t)  # next deadline 100.04: 0.01 left
    assert ft.slept[-1] == pytest.approx(0.01) and rate.missed_deadlines == 0


def test_wall_clock_counts_an_overrun_and_restarts_the_schedule() -> None:
    ft = FakeTime()
    rate = WallClock(0.02, clock=ft.clock, sleep=ft.sleep)
    rate.start()
    ft.t += 0.05  # this step overran its 100.02 deadline
    rate.pace(ft.t)
    assert rate.missed_deadlines == 1 and ft.slept == []
    ft.t += 0.005  # the next deadline is one period after the overrun, not a catch-up burst
    rate.pace(ft.t)
    assert ft.slept == [pytest.approx(0.015)] and rate.missed_deadlines == 1
    rate.start()
    assert rate.missed_deadlines == 0
