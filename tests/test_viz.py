"""RerunSink writes an .rrd that rerun-sdk's own reader reads back with the entities users look at.

The whole `robomatch run` recording is checked in test_viz_recording.py."""

from __future__ import annotations

import logging
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hardware.interface import JOINT_NAMES, Action, Observation
from robomatch_bt.viz import RecordingRobot, RerunSink, read_entities
from robomatch_bt.viz_cameras import ExtraCameras
from robomatch_bt.viz_reader import Recording
from robomatch_bt.viz_tree import STATUS_COLOURS, STATUSES, TreeView


def _obs(t: int) -> Observation:
    obs = Observation.at_rest(
        np.full(14, 0.01 * t), t=t * 0.02, images={"cam_high": np.full((48, 64, 3), t % 255, np.uint8)}
    )
    obs.base_vel[:] = [0.1, 0.0]
    obs.base_pose[:] = [0.02 * t, 0.0, 0.0]
    return obs


class _Robot:
    """The smallest robot that the decorator can wrap."""

    spec = None

    def __init__(self) -> None:
        self.acted: list[Action] = []
        self.stopped = 0
        self.t = 0

    def connect(self) -> None: ...

    def observe(self) -> Observation:
        return _obs(self.t)

    def act(self, action: Action) -> None:
        self.acted.append(action)
        self.t += 1

    def stop(self) -> None:
        self.stopped += 1

    def disconnect(self) -> None: ...


def _event(tick: int, path: str, name: str, skill: str | None, frm: str, to: str) -> SimpleNamespace:
    return SimpleNamespace(
        tick=tick,
        sim_time=tick * 0.02,
        node_path=path,
        node_name=name,
        skill=skill,
        from_status=frm,
        to_status=to,
        reason="",
    )


TREE = {
    "type": "sequence",
    "label": "clean_trash",
    "children": [
        {"type": "skill", "name": "grasp_trash"},
        {
            "type": "retry",
            "attempts": 2,
            "label": "retry move_to_bin",
            "child": {"type": "skill", "name": "move_to_bin"},
        },
    ],
}


def _record(path: Path, ticks: int = 20) -> _Robot:
    sink = RerunSink(path)
    sink.log_plan("clean up the trash", "I see trash and a bin.", TREE)
    inner = _Robot()
    robot = RecordingRobot(inner, sink)  # type: ignore[arg-type]
    for t in range(ticks):
        robot.observe()
        robot.act(Action(qpos=np.full(14, 0.5), base_vel=np.array([0.2, 0.1])))
        if t == 0:
            sink.log_transition(_event(t, "root/0", "grasp_trash", "grasp_trash", "INVALID", "RUNNING"))
            sink.log_transition(_event(t, "root", "clean_trash", None, "INVALID", "RUNNING"))
        if t == ticks - 1:
            sink.log_transition(_event(t, "root/0", "grasp_trash", "grasp_trash", "RUNNING", "SUCCESS"))
    sink.log_result(SimpleNamespace(status="FAILURE", ticks=ticks, sim_time=ticks * 0.02, reason="stopped early"))
    sink.close()
    return inner


def test_rrd_reads_back_with_every_entity_a_view_shows(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    inner = _record(path)
    rec = Recording(path)
    entities = rec.entities
    for expected in (
        "cameras/cam_high",
        "robot/qpos/left",
        "robot/qpos/right",
        "robot/action/left",
        "robot/action/right",
        "robot/base_vel/measured",
        "robot/base_vel/commanded",
        "robot/ee_quat/left",
        "world/base_trajectory",
        "tree/nodes/clean_trash/0_grasp_trash",
        "tree/subtasks",
        "tree/graph",
        "tree/transitions",
        "plan/document",
    ):
        assert expected in entities, f"{expected} missing from {sorted(entities)}"
    assert read_entities(path) == entities
    assert len(inner.acted) == 20  # the decorator drives the robot exactly as before
    views = {v.name: v for v in rec.views()}
    assert {"robot", "cam_high", "behaviour tree", "tree graph", "plan", "log", "base velocity"} <= set(views)
    # this fake robot has only cam_high: the wrist views are the only ones allowed to be empty
    empty = {name for name, v in views.items() if not rec.view_entities(v)}
    assert empty <= {"left wrist", "right wrist", "log"}, empty
    assert rec.view_entities(views["plan"]) == {"plan/document"}  # one document: the viewer shows it


def test_joint_series_are_named_per_arm_all_fourteen(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    _record(path)
    rec = Recording(path)
    names: list[str] = []
    for arm in ("left", "right"):
        (_, arm_names), *_ = rec.values(f"robot/qpos/{arm}", "SeriesLines:names")
        names += arm_names
        rows = rec.values(f"robot/qpos/{arm}", "Scalars:scalars")
        assert rows and all(len(v) == 7 for _, v in rows)
        targets = rec.values(f"robot/action/{arm}", "Scalars:scalars")
        assert targets and targets[-1][1] == [0.5] * 7
    assert tuple(names) == JOINT_NAMES
    assert rec.values("robot/base_vel/commanded", "Scalars:scalars")[-1][1] == pytest.approx([0.2, 0.1])


def test_lanes_are_named_by_skill_coloured_by_status_and_end_after_the_last_tick(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    _record(path, ticks=20)
    rec = Recording(path)
    lanes = sorted(e for e in rec.entities if e.startswith("tree/nodes/"))
    assert lanes == [
        "tree/nodes/clean_trash",
        "tree/nodes/clean_trash/0_grasp_trash",
        "tree/nodes/clean_trash/1_retry_move_to_bin",
        "tree/nodes/clean_trash/1_retry_move_to_bin/move_to_bin",
    ]
    finals = {}
    for lane in lanes:
        (_, values), *_ = rec.values(lane, "StateConfiguration:values")
        (_, colours), *_ = rec.values(lane, "StateConfiguration:colors")
        assert dict(zip(values, colours, strict=True)) == {
            s: int.from_bytes(bytes(STATUS_COLOURS[s]), "big") for s in STATUSES
        }
        tick, state = rec.values(lane, "StateChange:state")[-1]
        assert tick is not None and tick > 19, f"{lane}: final status at {tick}, not after the last tick"
        finals[lane.rsplit("/", 1)[-1]] = state[0]
    # the nodes that never ran end INVALID; the one that finished keeps its SUCCESS
    assert finals == {
        "clean_trash": "RUNNING",
        "0_grasp_trash": "SUCCESS",
        "1_retry_move_to_bin": "INVALID",
        "move_to_bin": "INVALID",
    }
    assert rec.values("tree/subtasks", "StateChange:state")[-1][1] == ["run FAILURE"]
    (_, ids), *_ = rec.values("tree/graph", "GraphNodes:node_ids")
    assert sorted(ids) == ["root", "root/0", "root/1", "root/1/child"]
    (_, edges), *_ = rec.values("tree/graph", "GraphEdges:edges")
    assert len(edges) == 3


def test_the_plan_is_one_markdown_document_with_what_was_heard(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    sink = RerunSink(path)
    sink.log_speech("clean up the trash (confidence 0.93)")
    sink.log_plan("clean up the trash", "I see trash and a bin.", TREE)
    sink.log_plan("clean up the trash", "Replan 1 after: move_to_bin timed out\n\ntry again", TREE)
    sink.close()
    rec = Recording(path)
    assert [e for e in rec.entities if e.startswith("plan")] == ["plan/document"]
    (_, text), *_ = rec.values("plan/document", "TextDocument:text")[-1:]
    doc = text[0]
    for expected in (
        "clean up the trash",
        "confidence 0.93",
        "Replan 1 after",
        "grasp_trash",
        "## Tree",
        "Earlier plans",
    ):
        assert expected in doc


def test_library_log_records_are_a_text_log_and_the_terminal_prints_as_before(tmp_path: Path) -> None:
    root = logging.getLogger()
    console = logging.StreamHandler()
    root.addHandler(console)
    before = (root.level, logging.getLogger("robomatch_bt").level, console.level)
    try:
        sink = RerunSink(tmp_path / "log.rrd")
        assert console.level == root.getEffectiveLevel() or root.getEffectiveLevel() <= logging.INFO
        sink.set_time(3)
        logging.getLogger("robomatch_bt.executive").info("starting %s", "the tree")
        logging.getLogger("skills.library").warning("a skill is slow")
        logging.getLogger("somebody.else").warning("not ours")
        sink.close()
        assert (root.level, logging.getLogger("robomatch_bt").level, console.level) == before
    finally:
        root.removeHandler(console)
    rec = Recording(tmp_path / "log.rrd")
    logs = {e for e in rec.entities if e.startswith("logs/")}
    assert logs == {"logs/robomatch_bt/executive", "logs/skills/library"}
    assert rec.values("logs/robomatch_bt/executive", "TextLog:text") == [(3, ["starting the tree"])]
    assert rec.values("logs/skills/library", "TextLog:level") == [(3, ["WARN"])]


def test_tree_view_names_lanes_by_labels_and_lays_the_graph_out_by_depth() -> None:
    view = TreeView()
    view.set_tree({"type": "sequence", "children": [{"type": "skill", "name": f"s{i}"} for i in range(11)] + [TREE]})
    assert view.lane("root") == "tree/nodes/sequence"
    assert view.lane("root/0") == "tree/nodes/sequence/00_s0"  # zero-padded: lanes sort in execution order
    assert view.lane("root/11/1/child") == "tree/nodes/sequence/11_clean_trash/1_retry_move_to_bin/move_to_bin"
    assert view.lane("root/99", "a node (new)") == "tree/nodes/root/99_a_node_new"  # outside the plan
    ids, labels, positions, _ = view.graph()
    ys = dict(zip(ids, (p[1] for p in positions), strict=True))
    assert ys["root"] < ys["root/0"] < ys["root/11/0"]
    assert labels[0] == "sequence"
    view.record("root/0", "s0", "SUCCESS")
    assert view.graph()[1][1] == "s0: SUCCESS"
    assert view.final_statuses()["tree/nodes/sequence/00_s0"] == "SUCCESS"
    assert view.final_statuses()["tree/nodes/sequence/01_s1"] == "INVALID"


def test_extra_cameras_render_only_what_the_observation_lacks() -> None:
    calls: list[list[str]] = []

    class FakeRenderer:
        def render(self, data: object, cameras: list[str]) -> dict[str, np.ndarray]:
            calls.append(list(cameras))
            return {c: np.zeros((12, 16, 3), np.uint8) for c in cameras}

        def close(self) -> None: ...

    extra = ExtraCameras(model=None, data=None, every=5, cameras=("cam_high", "cam_left_wrist"))
    extra._renderer = FakeRenderer()
    assert extra.frames(3, {"cam_high"}) == {}  # not a rendering tick
    assert set(extra.frames(5, {"cam_high"})) == {"cam_left_wrist"}
    assert extra.frames(10, {"cam_high", "cam_left_wrist"}) == {}
    assert calls == [["cam_left_wrist"]]


def test_sink_needs_somewhere_to_write() -> None:
    with pytest.raises(ValueError, match="path"):
        RerunSink(None, spawn=False)


def test_logging_failure_never_stops_the_robot(tmp_path: Path) -> None:
    sink = RerunSink(tmp_path / "x.rrd")
    inner = _Robot()
    robot = RecordingRobot(inner, sink)  # type: ignore[arg-type]

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("viewer gone")

    sink.log_observation = broken  # type: ignore[method-assign]
    obs = robot.observe()
    robot.act(Action(qpos=np.zeros(14)))
    assert obs.t == 0.0 and len(inner.acted) == 1
    sink.close()
