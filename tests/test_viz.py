"""RerunSink writes an .rrd that rerun-sdk's own reader reads back with the entities users look at."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hardware.interface import Action, Observation
from robomatch_bt.viz import RecordingRobot, RerunSink, read_entities


def _obs(t: int) -> Observation:
    return Observation(
        t=t * 0.02,
        qpos=np.full(14, 0.01 * t),
        qvel=np.zeros(14),
        effort=np.zeros(14),
        ee_quat=np.tile([1.0, 0.0, 0.0, 0.0], (2, 1)),
        ee_gyro=np.zeros((2, 3)),
        base_vel=np.array([0.1, 0.0]),
        base_pose=np.array([0.02 * t, 0.0, 0.0]),
        images={"cam_high": np.full((48, 64, 3), t % 255, np.uint8)},
    )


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


def test_rrd_reads_back_with_camera_joint_tree_and_transition_entities(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    sink = RerunSink(path)
    sink.log_plan("clean up the trash", "I see trash and a bin.", {"type": "skill", "name": "grasp_trash"})
    robot = RecordingRobot(_Robot(), sink)  # type: ignore[arg-type]
    for t in range(20):
        robot.observe()
        robot.act(Action(qpos=np.zeros(14)))
        if t in (0, 19):
            sink.log_transition(
                SimpleNamespace(
                    tick=t,
                    sim_time=t * 0.02,
                    node_path="root/0",
                    node_name="grasp_trash",
                    skill="grasp_trash",
                    from_status="INVALID" if t == 0 else "RUNNING",
                    to_status="RUNNING" if t == 0 else "SUCCESS",
                    reason="",
                )
            )
    sink.close()
    entities = read_entities(path)
    for expected in (
        "cameras/cam_high",
        "robot/qpos",
        "robot/action",
        "robot/ee_quat/left",
        "world/base_trajectory",
        "tree/nodes/root/0",
        "tree/subtasks",
        "tree/transitions",
        "plan/reasoning",
    ):
        assert expected in entities, f"{expected} missing from {sorted(entities)}"
    assert len(robot.robot.acted) == 20  # the decorator drives the robot exactly as before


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
