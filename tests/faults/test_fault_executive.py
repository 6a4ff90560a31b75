"""Faults inside a run, as a user's code and a user's robot produce them: each run ends, the robot
is stopped before it is commanded again, every node that was running has a terminal event, and
the log reads back with the library's own reader."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import BaseModel

from hardware.interface import Action, Observation
from robomatch_bt.cli._signals import Terminated
from robomatch_bt.compose import fallback, retry, sequence, skill
from robomatch_bt.executive import Executive, RunResult
from robomatch_bt.testing import FakeRobot, after_steps, make_skill
from robomatch_bt.transitions import read_transitions
from skills.base import Check, Skill, SkillSpec, SuccessChecker
from skills.library import SkillLibrary

TERMINAL = {"SUCCESS", "FAILURE", "INVALID"}


class TimelineRobot(FakeRobot):
    """A fake robot that writes down, in order, every command and every stop (with the time)."""

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.timeline: list[tuple[str, int, float]] = []

    def act(self, action: Action) -> None:
        self.timeline.append(("act", self.step_count, time.monotonic()))
        super().act(action)

    def stop(self) -> None:
        self.timeline.append(("stop", self.step_count, time.monotonic()))
        super().stop()


def run_logged(tmp_path: Path, robot: FakeRobot, skills: list[Skill], tree: Any, **kw: Any) -> RunResult:
    ex = Executive(robot, SkillLibrary(skills), log_dir=tmp_path, **kw)
    return ex.run(tree)


def assert_clean_end(result: RunResult, robot: TimelineRobot) -> None:
    """Stopped, not commanded after the stop; every node's last event terminal; log readable."""
    assert robot.timeline and robot.timeline[-1][0] == "stop"
    first_stop = next(i for i, e in enumerate(robot.timeline) if e[0] == "stop")
    assert all(e[0] == "stop" for e in robot.timeline[first_stop:]), "commanded after being stopped"
    assert result.transitions_file is not None
    events = read_transitions(result.transitions_file)
    assert events, "the log is empty"
    last: dict[str, str] = {}
    for e in events:
        last[e.node_path] = e.to_status
    running = {p: s for p, s in last.items() if s not in TERMINAL}
    assert not running, f"nodes left without a terminal event: {running}"


def moving(obs: Observation) -> Action:
    """Drives the base forward: a command that is visibly not a hold."""
    return Action(qpos=obs.qpos.copy(), base_vel=np.array([0.1, 0.0]))


# -- aborts outside any skill: every composite gets its final event ---------------------------------


def test_observe_raising_mid_run(tmp_path: Path) -> None:
    robot = TimelineRobot(fail_observe_at=5)
    tree = sequence(skill("a"), sequence(skill("b")))
    result = run_logged(tmp_path, robot, [make_skill("a", moving, after_steps(2)), make_skill("b", moving)], tree)
    assert result.status == "FAILURE" and "ConnectionError" in result.reason
    assert_clean_end(result, robot)
    assert sum(e[0] == "act" for e in robot.timeline) == 5  # no command after the failing observe


def test_watchdog_on_a_frozen_clock(tmp_path: Path) -> None:
    robot = TimelineRobot(freeze_clock_at=3)
    result = run_logged(tmp_path, robot, [make_skill("a", moving)], sequence(skill("a")), watchdog_s=0.1)
    assert result.status == "FAILURE" and result.reason.startswith("watchdog")
    assert_clean_end(result, robot)


def test_time_limit(tmp_path: Path) -> None:
    robot = TimelineRobot()
    ex = Executive(robot, SkillLibrary([make_skill("a", moving)]), log_dir=tmp_path)
    result = ex.run(sequence(skill("a")), max_seconds=0.2)
    assert result.status == "FAILURE" and "time limit" in result.reason
    assert_clean_end(result, robot)


@pytest.mark.parametrize(("exc", "name", "code"), [(KeyboardInterrupt, "SIGINT", 130), (Terminated, "SIGTERM", 143)])
def test_a_signal_mid_run(tmp_path: Path, exc: type[BaseException], name: str, code: int) -> None:
    calls = {"n": 0}

    def interrupted(obs: Observation) -> Action:
        calls["n"] += 1
        if calls["n"] == 4:
            raise exc()
        return moving(obs)

    robot = TimelineRobot()
    result = run_logged(tmp_path, robot, [make_skill("a", interrupted)], sequence(skill("a")))
    assert result.status == "INTERRUPTED" and result.interrupted_by == name and result.exit_code() == code
    assert name in result.reason
    assert_clean_end(result, robot)


# -- a stall: the watchdog runs while it lasts -------------------------------------------------------


def test_a_policy_stalling_for_two_seconds_in_real_time_is_stopped_during_the_stall(tmp_path: Path) -> None:
    stall: dict[str, float] = {}

    def stalls(obs: Observation) -> Action:
        if obs.t >= 0.1 and "start" not in stall:
            stall["start"] = time.monotonic()
            time.sleep(2.0)
            stall["end"] = time.monotonic()
        return moving(obs)

    robot = TimelineRobot()
    result = run_logged(
        tmp_path, robot, [make_skill("a", stalls)], sequence(skill("a")), lockstep=False, watchdog_s=0.2
    )
    assert result.status == "FAILURE" and "watchdog" in result.reason
    stops = [t for kind, _, t in robot.timeline if kind == "stop"]
    assert stops[0] < stall["end"], "the robot was stopped only after the stall ended"
    assert stops[0] - stall["start"] < 0.2 + 0.15  # within watchdog_s (plus scheduling slack)
    assert_clean_end(result, robot)


# -- faults inside a skill fail that skill, so a fallback gets its chance ----------------------------


class _BoolChecker(SuccessChecker):
    def reset(self, args: BaseModel) -> None:
        pass

    def check(self, obs: Observation) -> Any:
        return True  # a bool, not a Check


def _skill(name: str, policy_act: Any, checker: SuccessChecker | None = None) -> Skill:
    base = make_skill(name, policy_act)
    return Skill(spec=SkillSpec(name=name, description=name), policy=base.policy, checker=checker or base.checker)


def _nan_after_construction(obs: Observation) -> Action:
    a = moving(obs)
    a.qpos[3] = np.nan  # numpy arrays stay writable after the Action validated them
    return a


@pytest.mark.parametrize(
    ("bad", "words"),
    [
        (_skill("bad", moving, _BoolChecker()), "returned bool"),
        (make_skill("bad", _nan_after_construction), "non-finite"),
        (make_skill("bad", lambda obs: "forward please"), "got str"),
        (make_skill("bad", lambda obs: {"qpos": [0.0] * 14}), "got dict"),
        (make_skill("bad", lambda obs: np.zeros(9)), "shape (16,)"),
        (make_skill("bad", lambda obs: 1 / 0), "ZeroDivisionError"),
    ],
    ids=[
        "checker-returns-bool",
        "nan-after-construction",
        "policy-returns-str",
        "policy-returns-dict",
        "wrong-shape",
        "policy-raises",
    ],
)
def test_a_fault_in_a_skill_fails_that_skill_and_the_fallback_runs(tmp_path: Path, bad: Skill, words: str) -> None:
    robot = TimelineRobot()
    good = make_skill("good", moving, after_steps(3))
    result = run_logged(tmp_path, robot, [bad, good], fallback(skill("bad"), skill("good")))
    assert result.status == "SUCCESS", result.reason
    [failed] = [s for s in result.subtasks if s.skill == "bad"]
    assert failed.status == "FAILURE" and words in failed.reason
    assert_clean_end(result, robot)


def test_a_checker_that_raises_fails_its_skill(tmp_path: Path) -> None:
    def broken(obs: Observation) -> bool:
        raise KeyError("cam_high")

    robot = TimelineRobot()
    result = run_logged(tmp_path, robot, [make_skill("a", moving, broken)], sequence(skill("a")))
    assert result.status == "FAILURE" and "KeyError" in result.subtasks[0].reason
    assert_clean_end(result, robot)


def test_nan_scores_and_nan_joints_read_back_from_the_log(tmp_path: Path) -> None:
    qpos = FakeRobot().qpos.copy()
    qpos[2] = np.nan
    robot = TimelineRobot(qpos=qpos)
    nan_check = make_skill("a", moving, lambda obs: Check(done=True, score=float("nan"), reason="done"))
    result = run_logged(tmp_path, robot, [nan_check], sequence(skill("a")))
    assert result.status == "SUCCESS"
    events = read_transitions(result.transitions_file or "")
    [done] = [e for e in events if e.skill == "a" and e.to_status == "SUCCESS"]
    assert done.check is not None and np.isnan(done.check.score)
    assert done.state is not None and np.isnan(done.state.qpos[2]) and done.state.qpos[0] == qpos[0]


def test_retry_commands_the_robot_in_every_tick_between_attempts(tmp_path: Path) -> None:
    attempt = {"calls": 0}

    def fails_on_third(obs: Observation) -> Action:
        attempt["calls"] += 1
        if attempt["calls"] == 3:
            raise RuntimeError("slipped")
        return moving(obs)

    robot = TimelineRobot()
    flaky = make_skill("flaky", fails_on_third, lambda obs: attempt["calls"] >= 6, arms="all")  # it drives
    result = run_logged(tmp_path, robot, [flaky], retry(skill("flaky"), attempts=2))
    assert result.status == "SUCCESS"
    assert [s.status for s in result.subtasks] == ["FAILURE", "SUCCESS"]
    # every command the robot got drove the base: no tick fell back to a hold between attempts
    assert len(robot.actions) == result.ticks - 1 and all(a.base_vel[0] == 0.1 for a in robot.actions)


def test_stop_from_the_guard_thread_never_races_a_command() -> None:
    """The guard only trips while the loop is stuck, and the loop checks it before every act."""
    robot = TimelineRobot()
    gate = threading.Event()

    def slow_once(obs: Observation) -> Action:
        if obs.t >= 0.06 and not gate.is_set():
            gate.set()
            time.sleep(0.5)
        return moving(obs)

    ex = Executive(robot, SkillLibrary([make_skill("a", slow_once)]), lockstep=False, watchdog_s=0.1)
    result = ex.run(sequence(skill("a")), max_seconds=2.0)
    assert result.status == "FAILURE"
    kinds = [k for k, _, _ in robot.timeline]
    assert "act" not in kinds[kinds.index("stop") :]
