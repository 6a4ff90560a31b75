"""The executive's run loop: every exit path stops the robot, the watchdog, replanning, real-time
pacing, the safety filter, and the transition log on disk (also after a hard crash)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import py_trees
import pytest

from hardware.interface import Action, ActionError, Observation, RobotSpec
from hardware.safety import SafetyFilter
from planners.spec import AnyNode
from robomatch_bt.compose import build, sequence, skill
from robomatch_bt.executive import Executive, FailureContext
from robomatch_bt.testing import FAKE_SPEC, FakeRobot, after_steps, hold, make_skill
from robomatch_bt.transitions import TransitionEvent, TransitionLog, read_transitions
from skills.library import SkillLibrary

ROOT = Path(__file__).resolve().parents[1]


def lib_ab() -> SkillLibrary:
    return SkillLibrary([make_skill("a", done=after_steps(5)), make_skill("b", done=after_steps(15))])


def test_observe_raising_mid_run_stops_the_robot_and_reports() -> None:
    robot = FakeRobot(fail_observe_at=8)
    res = Executive(robot, lib_ab()).run(sequence(skill("a"), skill("b")))
    assert res.status == "FAILURE"
    assert "ConnectionError" in res.reason and "step 8" in res.reason
    assert robot.stop_calls == 1
    assert res.ticks == 8
    assert [(s.skill, s.status) for s in res.subtasks] == [("a", "SUCCESS"), ("b", "INTERRUPTED")]
    assert res.subtasks[1].reason.startswith("run ended: ConnectionError")


def test_a_crash_after_a_replan_stops_the_new_tree() -> None:
    lib = SkillLibrary([make_skill("fails", timeout_s=0.1), make_skill("long")])
    robot = FakeRobot(fail_observe_at=20)
    res = Executive(robot, lib, replan=lambda fc: skill("long")).run(skill("fails"))
    assert res.status == "FAILURE" and res.replans == 1 and robot.stop_calls == 1
    assert [(s.skill, s.status) for s in res.subtasks] == [("fails", "FAILURE"), ("long", "INTERRUPTED")]


def test_keyboard_interrupt_is_interrupted_and_stops() -> None:
    def ctrl_c(obs: Observation) -> Action:
        if obs.t > 0.1:
            raise KeyboardInterrupt
        return hold(obs)

    robot = FakeRobot()
    res = Executive(robot, SkillLibrary([make_skill("k", act=ctrl_c)])).run(skill("k"))
    assert res.status == "INTERRUPTED" and robot.stop_calls == 1
    assert res.subtasks[-1].status == "INTERRUPTED"


def test_success_and_time_limit_also_stop_the_robot() -> None:
    robot = FakeRobot()
    assert Executive(robot, lib_ab()).run(skill("a")).status == "SUCCESS"
    assert robot.stop_calls == 1
    res = Executive(robot, SkillLibrary([make_skill("forever", timeout_s=100)])).run(skill("forever"), max_seconds=0.5)
    assert res.status == "FAILURE" and "time limit of 0.5 s" in res.reason and res.ticks == 25
    assert robot.stop_calls == 2


def test_watchdog_trips_on_a_frozen_clock() -> None:
    robot = FakeRobot(freeze_clock_at=10)
    res = Executive(robot, SkillLibrary([make_skill("s")]), watchdog_s=0.2).run(skill("s"))
    assert res.status == "FAILURE" and res.reason.startswith("watchdog: observation timestamp stuck")
    assert robot.stop_calls == 1
    assert 18 <= res.ticks <= 22  # frozen from step 10 (t = 0.18 s), tripped ~0.2 s of ticks later


def test_watchdog_trips_on_stale_policy_output() -> None:
    def silent(obs: Observation) -> Action | None:
        return hold(obs) if obs.t < 0.1 else None

    robot = FakeRobot()
    res = Executive(robot, SkillLibrary([make_skill("quiet", act=silent)]), watchdog_s=0.3).run(skill("quiet"))
    assert res.status == "FAILURE" and "gave no action" in res.reason and robot.stop_calls == 1


def test_watchdog_trips_on_slow_observe_in_real_time() -> None:
    robot = FakeRobot(observe_delay_s=0.06)
    ex = Executive(robot, SkillLibrary([make_skill("s")]), lockstep=False, watchdog_s=0.04)
    res = ex.run(skill("s"))
    # stopped on the way out (and, load permitting, by the stall guard while observe() hung)
    assert res.status == "FAILURE" and "observe() took" in res.reason and robot.stop_calls >= 1


def test_real_time_mode_paces_and_counts_missed_deadlines() -> None:
    lib = SkillLibrary([make_skill("s", done=after_steps(10))])
    t0 = time.monotonic()
    res = Executive(FakeRobot(), lib, lockstep=False).run(skill("s"))
    elapsed = time.monotonic() - t0
    assert res.status == "SUCCESS" and not res.lockstep
    assert elapsed >= 9 * 0.02 * 0.95, "ten ticks at 50 Hz take about 0.2 s"
    assert set(res.tick_ms) == {"p50", "p95", "p99", "max"}
    slow = Executive(FakeRobot(observe_delay_s=0.03), lib, lockstep=False, watchdog_s=None).run(skill("s"))
    assert slow.status == "SUCCESS" and slow.missed_deadlines >= 9
    assert slow.tick_ms["p50"] >= 30.0


def test_safety_clamps_are_counted_per_run() -> None:
    def jump(obs: Observation) -> Action:
        return Action(qpos=obs.qpos + 1.0)

    ex = Executive(FakeRobot(), SkillLibrary([make_skill("jump", act=jump, done=after_steps(4))]))
    assert ex.run(skill("jump")).safety_clamped_steps == 4
    assert ex.run(skill("jump")).safety_clamped_steps == 0  # already done: no action, nothing clamped


def test_lockstep_is_automatic_for_sim_like_robots_and_deterministic() -> None:
    robot = FakeRobot()
    ex = Executive(robot, lib_ab())
    assert ex.lockstep
    r1 = ex.run(sequence(skill("a"), skill("b")))
    r2 = Executive(FakeRobot(), lib_ab()).run(sequence(skill("a"), skill("b")))
    assert [s.model_dump() for s in r1.subtasks] == [s.model_dump() for s in r2.subtasks]


def test_replan_hook_is_called_a_bounded_number_of_times() -> None:
    lib = SkillLibrary([make_skill("a", done=after_steps(3)), make_skill("fails", timeout_s=0.1)])
    seen: list[FailureContext] = []

    def replan(fc: FailureContext) -> AnyNode | None:
        seen.append(fc)
        return skill("fails")

    tree = sequence(skill("a"), skill("fails"))
    res = Executive(FakeRobot(), lib, replan=replan, max_replans=2).run(tree, instruction="do a then fail")
    assert res.status == "FAILURE" and res.replans == 2 and len(seen) == 2
    first = seen[0]
    assert first.skill == "fails" and first.failed_node_path == "root/1" and "timed out" in first.reason
    assert [s.skill for s in first.completed_subtasks] == ["a"]
    assert first.tree == tree and first.instruction == "do a then fail" and first.attempt == 1
    assert seen[1].failed_node_path == "root" and seen[1].attempt == 2 and seen[1].current_tree == skill("fails")
    pc = seen[0].to_plan_context()
    assert pc.failed_skill == "fails" and pc.failed_path == "root/1" and pc.completed == ["a"]


def test_replan_can_recover_and_none_gives_up() -> None:
    lib = SkillLibrary([make_skill("fails", timeout_s=0.1), make_skill("works", done=after_steps(12))])
    res = Executive(FakeRobot(), lib, replan=lambda fc: skill("works")).run(skill("fails"))
    assert res.status == "SUCCESS" and res.replans == 1
    assert [(s.skill, s.status) for s in res.subtasks] == [("fails", "FAILURE"), ("works", "SUCCESS")]
    res2 = Executive(FakeRobot(), lib, replan=lambda fc: None).run(skill("fails"))
    assert res2.status == "FAILURE" and res2.replans == 1


def test_raw_py_trees_behaviours_mix_with_built_ones() -> None:
    lib = lib_ab()
    root = py_trees.composites.Sequence(
        "mixed", memory=True, children=[py_trees.behaviours.Success("raw_ok"), build(skill("a"), lib)]
    )
    res = Executive(FakeRobot(), lib).run(root)
    assert res.status == "SUCCESS"
    raw = [e for e in res.transitions if e.node_name == "raw_ok"]
    assert raw and raw[0].to_status == "SUCCESS" and raw[0].node_path == "root/0"
    assert [s.node_path for s in res.subtasks] == ["root/1"]


def test_safety_filter_clamps_limits_steps_and_base() -> None:
    f = SafetyFilter(FAKE_SPEC, max_joint_step=0.1)
    f.reset(np.zeros(14))
    q = np.zeros(14)
    q[0] = 1.0  # a jump: limited to one step
    q[1] = -0.05
    q[6] = 2.0  # gripper above 1: clamped to [0, 1] and by its own step limit
    out = f(Action(qpos=q, base_vel=np.array([3.0, -7.0])))
    assert out.qpos[0] == pytest.approx(0.1) and out.qpos[1] == pytest.approx(-0.05)
    assert out.qpos[6] == pytest.approx(0.25)
    np.testing.assert_allclose(out.base_vel, [FAKE_SPEC.max_base_linear, -FAKE_SPEC.max_base_angular])
    assert f.clamped_steps == 1
    for _ in range(40):
        out = f(Action(qpos=np.full(14, 10.0)))
    np.testing.assert_allclose(out.qpos, FAKE_SPEC.upper())  # never beyond the joint limits
    with pytest.raises(ActionError, match="non-finite"):
        f.filter_arrays(np.full(14, np.nan), np.zeros(2))


def test_safety_filter_without_limits_in_the_spec_still_limits_steps() -> None:
    f = SafetyFilter(RobotSpec())
    f.reset(np.zeros(14))
    out = f(Action(qpos=np.full(14, 1.0)))
    assert out.qpos[0] == pytest.approx(np.radians(5.0))


def test_transition_log_jsonl_memory_and_listeners(tmp_path: Path) -> None:
    got: list[TransitionEvent] = []
    path = tmp_path / "logs" / "run.jsonl"
    tlog = TransitionLog(path, listeners=[got.append])
    res = Executive(FakeRobot(), lib_ab(), log=tlog).run(sequence(skill("a"), skill("b")))
    tlog.close()
    assert res.transitions_file == str(path)
    lines = path.read_text().splitlines()
    assert all(json.loads(line)["version"] == 1 for line in lines)
    back = read_transitions(path)
    assert [e.seq for e in back] == list(range(1, len(back) + 1)) == [e.seq for e in got]
    ends = [e for e in back if e.skill and e.to_status == "SUCCESS"]
    assert [e.skill for e in ends] == ["a", "b"]
    assert all(e.state is not None and e.action is not None for e in ends)
    assert ends[0].duration_s == pytest.approx(0.1)


def test_background_fsync_is_a_group_commit_bounded_in_time(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A burst of events shares few fsyncs; a lone event is fsynced within the interval without a
    close; close leaves every event on disk."""
    import robomatch_bt.transitions as transitions

    synced: list[int] = []
    real_fsync = os.fsync

    def counting_fsync(fd: int) -> None:
        synced.append(len(path.read_text().splitlines()))  # lines in the file when this fsync ran
        real_fsync(fd)

    monkeypatch.setattr(transitions.os, "fsync", counting_fsync)
    path = tmp_path / "run.jsonl"
    tlog = TransitionLog(path, fsync="background", fsync_interval_s=0.2, keep_in_memory=False)
    event = TransitionEvent(
        run_id="r",
        seq=1,
        tick=0,
        sim_time=0.0,
        wall_time=0.0,
        node_path="/a",
        node_name="a",
        node_type="SkillNode",
        from_status="INVALID",
        to_status="RUNNING",
    )
    t0 = time.monotonic()
    for _ in range(20):  # 20 events 5 ms apart: about half an interval (per-event fsyncs: 20)
        tlog.emit(event)
        time.sleep(0.005)
    burst_s = time.monotonic() - t0
    deadline = time.monotonic() + 2.0
    while (not synced or synced[-1] < 20) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert synced and synced[-1] == 20, f"the burst was not fsynced without a close: {synced}"
    assert len(synced) <= 2 + burst_s / 0.2, f"20 events over {burst_s:.2f} s took {len(synced)} fsyncs"
    n = len(synced)
    tlog.emit(event)  # a lone event later: on disk within the interval, no close needed
    deadline = time.monotonic() + 2.0
    while len(synced) == n and time.monotonic() < deadline:
        time.sleep(0.01)
    assert synced[-1] == 21
    tlog.emit(event)
    tlog.close()
    assert synced[-1] == 22 and len(path.read_text().splitlines()) == 22
    with pytest.raises(ValueError, match="fsync_interval_s"):
        TransitionLog(None, fsync_interval_s=-1.0)


def test_a_broken_listener_does_not_stop_the_run() -> None:
    def broken(event: TransitionEvent) -> None:
        raise ValueError("listener bug")

    res = Executive(FakeRobot(), lib_ab(), listeners=[broken]).run(skill("a"))
    assert res.status == "SUCCESS"


def test_listeners_on_a_shared_log_are_not_registered_twice() -> None:
    got: list[TransitionEvent] = []
    tlog = TransitionLog(None)
    ex = Executive(FakeRobot(), lib_ab(), log=tlog, listeners=[got.append])
    ex.run(skill("a"))
    ex.run(skill("a"))
    ex.run(skill("a"))
    assert len(tlog.events) >= 3 and [e.seq for e in got] == [e.seq for e in tlog.events]  # each event once


def test_log_dir_gives_one_file_per_run(tmp_path: Path) -> None:
    ex = Executive(FakeRobot(), lib_ab(), log_dir=tmp_path)
    r1, r2 = ex.run(skill("a")), ex.run(skill("a"))
    assert r1.transitions_file != r2.transitions_file
    assert all(Path(str(r.transitions_file)).exists() for r in (r1, r2))


CRASHING_RUN = textwrap.dedent(
    """
    import os, signal, sys
    from hardware.interface import Action
    from robomatch_bt.compose import sequence, skill
    from robomatch_bt.executive import Executive
    from robomatch_bt.testing import FakeRobot, after_steps, hold, make_skill
    from robomatch_bt.transitions import TransitionLog
    from skills.library import SkillLibrary

    def die(obs):
        if obs.t > 0.3:
            os.kill(os.getpid(), signal.SIGKILL)  # no cleanup, no flush, no atexit
        return hold(obs)

    lib = SkillLibrary([make_skill("a", done=after_steps(5)), make_skill("b", done=after_steps(9)),
                        make_skill("crash", act=die)])
    Executive(FakeRobot(), lib, log=TransitionLog(sys.argv[1])).run(sequence(skill("a"), skill("b"), skill("crash")))
    """
)


def test_every_event_before_a_hard_crash_is_on_disk(tmp_path: Path) -> None:
    path = tmp_path / "crash.jsonl"
    proc = subprocess.run(
        [sys.executable, "-c", CRASHING_RUN, str(path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert proc.returncode == -9, proc.stderr
    events = read_transitions(path)
    seen = [(e.node_name, e.to_status) for e in events]
    assert ("a", "SUCCESS") in seen and ("b", "SUCCESS") in seen and ("crash", "RUNNING") in seen
    assert seen[-1] == ("crash", "RUNNING")
