"""The ticker alone: one status-change signal for leaves and composites, changes inside a tick
seen in order, preemption and the run's end reported, subtask records and the failure record
taken from that one signal (nodes write none of it)."""

from __future__ import annotations

from typing import Any

import py_trees
from py_trees.common import Status

from hardware.interface import Action, Observation
from robomatch_bt.compose import build, condition, fallback, parallel, retry, sequence, skill
from robomatch_bt.context import TickContext
from robomatch_bt.testing import FakeRobot, after_steps, make_skill
from robomatch_bt.ticker import Ticker
from robomatch_bt.transitions import TransitionLog
from skills.base import Check
from skills.library import SkillLibrary


class Rig:
    """A tree ticked on a FakeRobot by a Ticker alone (no executive): observe, tick, act."""

    def __init__(self, tree: Any, library: SkillLibrary) -> None:
        self.robot = FakeRobot()
        self.ctx = TickContext(dt=0.02, lockstep=True)
        self.log = TransitionLog(None)
        self.ticker = Ticker(self.ctx, self.log, "run")
        self.root = tree if isinstance(tree, py_trees.behaviour.Behaviour) else build(tree, library)
        self.ticker.bind(self.root)

    def step(self) -> Status:
        self.ctx.obs = self.robot.observe()
        self.ctx.commands.clear()
        status = self.ticker.tick()
        self.robot.act(Action(qpos=self.robot.qpos.copy()))
        self.ctx.tick += 1
        return status

    def run(self, max_steps: int = 200) -> Status:
        for _ in range(max_steps):
            status = self.step()
            if status is not Status.RUNNING:
                return status
        return Status.RUNNING

    def changes(self, path: str) -> list[tuple[str, str]]:
        return [(e.from_status, e.to_status) for e in self.log.events if e.node_path == path]


def test_leaves_and_composites_report_through_one_stream_in_order() -> None:
    lib = SkillLibrary([make_skill("a", done=after_steps(3)), make_skill("b", done=after_steps(6))])
    rig = Rig(sequence(skill("a"), skill("b")), lib)
    assert rig.run() is Status.SUCCESS
    events = rig.log.events
    assert [e.seq for e in events] == list(range(1, len(events) + 1))
    assert rig.changes("root") == [("INVALID", "RUNNING"), ("RUNNING", "SUCCESS")]
    assert rig.changes("root/0") == [("INVALID", "RUNNING"), ("RUNNING", "SUCCESS")]
    assert rig.changes("root/1") == [("INVALID", "RUNNING"), ("RUNNING", "SUCCESS")]
    order = [(e.node_path, e.to_status) for e in events]
    # a child's change is reported before its parent's, as py_trees makes them
    assert order.index(("root/1", "SUCCESS")) < order.index(("root", "SUCCESS"))
    a_end = next(e for e in events if e.node_path == "root/0" and e.to_status == "SUCCESS")
    assert a_end.skill == "a" and a_end.tick == 3 and a_end.state is not None and a_end.action is not None
    root_end = events[-1]
    assert root_end.node_type == "Sequence" and root_end.duration_s is not None and root_end.duration_s > 0.1
    assert [(s.skill, s.status, s.end_tick) for s in rig.ticker.subtasks] == [("a", "SUCCESS", 3), ("b", "SUCCESS", 6)]


def test_a_retried_child_fails_and_restarts_inside_one_tick() -> None:
    lib = SkillLibrary([make_skill("slippery", timeout_s=0.1)])
    rig = Rig(retry(skill("slippery"), attempts=2), lib)
    assert rig.run() is Status.FAILURE
    child = [e for e in rig.log.events if e.node_path == "root/child"]
    assert [(e.from_status, e.to_status) for e in child] == [
        ("INVALID", "RUNNING"),
        ("RUNNING", "FAILURE"),
        ("FAILURE", "RUNNING"),
        ("RUNNING", "FAILURE"),
    ]
    assert child[1].tick == child[2].tick, "the restart is in the tick of the failure"
    assert [s.status for s in rig.ticker.subtasks] == ["FAILURE", "FAILURE"]


def test_a_preempted_skill_is_reported_interrupted() -> None:
    lib = SkillLibrary([make_skill("quick", done=after_steps(4), arms="left"), make_skill("slow", arms="right")])
    rig = Rig(parallel(skill("quick"), skill("slow"), policy="one"), lib)
    rig.step()
    # the watchdog's per-tick pass reads only the running skill leaves, never the parallel above them
    assert sorted(n.skill.name for n in rig.ticker.running_skills) == ["quick", "slow"]
    assert len(list(rig.ticker.running)) == 3
    assert rig.run() is Status.SUCCESS
    assert list(rig.ticker.running_skills) == []
    assert rig.changes("root/1") == [("INVALID", "RUNNING"), ("RUNNING", "INVALID")]
    slow = next(s for s in rig.ticker.subtasks if s.skill == "slow")
    assert slow.status == "INTERRUPTED" and slow.reason == "preempted" and slow.end_tick == 4


def test_stop_ends_every_running_node_with_the_reason() -> None:
    lib = SkillLibrary([make_skill("forever")])
    rig = Rig(sequence(skill("forever")), lib)
    for _ in range(5):
        rig.step()
    rig.ticker.stop("run ended: time limit")
    ends = {e.node_path: e for e in rig.log.events if e.to_status == "INVALID"}
    assert set(ends) == {"root", "root/0"}
    assert all(e.reason == "run ended: time limit" for e in ends.values())
    assert ends["root/0"].duration_s is not None and ends["root/0"].duration_s > 0.0
    assert [(s.status, s.reason) for s in rig.ticker.subtasks] == [("INTERRUPTED", "run ended: time limit")]
    rig.ticker.stop("again")  # nothing is running any more: nothing to add
    assert len([e for e in rig.log.events if e.to_status == "INVALID"]) == 2


def test_the_last_failed_leaf_is_the_failure_record() -> None:
    lib = SkillLibrary([make_skill("flaky", timeout_s=0.06), make_skill("backup", done=after_steps(8))])
    rig = Rig(fallback(skill("flaky"), skill("backup")), lib)
    assert rig.run() is Status.SUCCESS
    failure = rig.ticker.failure
    assert failure is not None and failure.node_path == "root/0" and failure.skill == "flaky"
    assert "timed out" in failure.reason

    def never(obs: Observation) -> Check:
        return Check(False, 0.0, "the cube is not there")

    lib2 = SkillLibrary([make_skill("look", done=never)])
    rig2 = Rig(sequence(condition("look")), lib2)
    assert rig2.run() is Status.FAILURE
    assert rig2.ticker.failure is not None
    assert (rig2.ticker.failure.node_path, rig2.ticker.failure.skill) == ("root/0", None)
    assert rig2.ticker.tree_failure().reason == "the cube is not there"


def test_a_rechecked_condition_logs_only_when_its_verdict_changes() -> None:
    calls = {"n": 0}

    def flips(obs: Observation) -> bool:
        calls["n"] += 1
        return obs.t >= 0.1 - 1e-9

    cond = build(condition("c"), SkillLibrary([make_skill("c", done=flips)]))
    waiter = py_trees.behaviours.Running("wait")
    root = py_trees.composites.Sequence("memoryless", memory=False, children=[cond, waiter])
    rig = Rig(root, SkillLibrary())
    for _ in range(12):
        rig.step()
    assert calls["n"] >= 7  # re-checked on every tick it ran
    assert rig.changes("root/0") == [("INVALID", "FAILURE"), ("FAILURE", "SUCCESS")]
    assert rig.changes("root/1") == [("INVALID", "RUNNING")]  # a raw behaviour reports like the others


def test_nodes_write_nothing_into_the_context_but_their_commands() -> None:
    lib = SkillLibrary([make_skill("a", done=after_steps(3)), make_skill("b", timeout_s=0.04)])
    rig = Rig(fallback(sequence(skill("a"), skill("b")), condition("a")), lib)
    before = set(vars(rig.ctx))
    rig.run()
    assert set(vars(rig.ctx)) == before
    assert not any(hasattr(rig.ctx, name) for name in ("stale_reason", "roster_changed", "last_failure"))


def test_without_a_log_the_records_are_still_kept() -> None:
    ctx = TickContext()
    ticker = Ticker(ctx, None)
    ticker.bind(build(skill("a"), SkillLibrary([make_skill("a", done=after_steps(2))])))
    robot = FakeRobot()
    for _ in range(5):
        ctx.obs = robot.observe()
        if ticker.tick() is not Status.RUNNING:
            break
        robot.act(Action(qpos=robot.qpos.copy()))
        ctx.tick += 1
    assert [s.status for s in ticker.subtasks] == ["SUCCESS"] and ticker.failure is None
