"""A whole `robomatch run --rerun` recording, read back with the installed rerun-sdk: every camera
has frames, every view of its blueprint has data, all 14 joints are plotted, the plan is one
document, every node's final status comes after the last tick, and the library's log is in it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hardware.interface import CAMERA_NAMES, JOINT_NAMES
from robomatch_bt.viz_reader import Recording
from robomatch_bt.viz_tree import STATUS_COLOURS, STATUSES

ROOT = Path(__file__).resolve().parents[1]
SKILLS = ["grasp_trash", "move_to_bin", "throw_trash", "return_to_start"]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, object], Recording]:
    out = tmp_path_factory.mktemp("viz_run")
    rrd = out / "run.rrd"
    cmd = [sys.executable, "-m", "robomatch_bt", "run", "please clean up the trash", "--task", "clean_trash"]
    cmd += ["--seed", "3", "--skills", "sim-experts", "--max-seconds", "25"]
    cmd += ["--rerun", str(rrd), "--log-dir", str(out / "logs"), "--json"]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode in (0, 1), proc.stderr
    summary: dict[str, object] = json.loads(proc.stdout.strip().splitlines()[-1])
    return summary, Recording(rrd)


def test_every_camera_has_frames(run: tuple[dict[str, object], Recording]) -> None:
    summary, rec = run
    ticks = int(summary["ticks"])  # type: ignore[call-overload]
    for cam in CAMERA_NAMES:
        frames = rec.rows(f"cameras/{cam}", "EncodedImage:blob")
        assert frames >= ticks // 20, f"{cam}: {frames} frames in {ticks} ticks"


def test_every_view_of_the_blueprint_has_data(run: tuple[dict[str, object], Recording]) -> None:
    _, rec = run
    views = rec.views()
    assert len(views) >= 14, [v.name for v in views]
    for view in views:
        assert rec.has_data_under(view.origin), f"view {view.name!r} ({view.kind}) shows {view.origin}: no data"
        assert rec.view_entities(view), f"view {view.name!r} ({view.kind}) has nothing to show"
    kinds = {v.kind for v in views}
    assert {"3D", "2D", "TimeSeries", "StateTimeline", "Graph", "TextLog", "TextDocument"} <= kinds
    # the views a user asked for: action and base velocity
    shown = set().union(*(rec.view_entities(v) for v in views))
    assert {"robot/action/left", "robot/action/right", "robot/base_vel/commanded", "robot/base_vel/measured"} <= shown


def test_all_fourteen_joints_are_plotted(run: tuple[dict[str, object], Recording]) -> None:
    _, rec = run
    names: list[str] = []
    for arm in ("left", "right"):
        names += rec.values(f"robot/qpos/{arm}", "SeriesLines:names")[0][1]
        assert rec.rows(f"robot/qpos/{arm}", "Scalars:scalars") > 100
    assert tuple(names) == JOINT_NAMES


def test_the_plan_is_one_document(run: tuple[dict[str, object], Recording]) -> None:
    _, rec = run
    (plan,) = [v for v in rec.views() if v.kind == "TextDocument"]
    assert rec.view_entities(plan) == {"plan/document"}
    doc = rec.values("plan/document", "TextDocument:text")[-1][1][0]
    assert "please clean up the trash" in doc and "## Reasoning" in doc
    assert all(skill in doc for skill in SKILLS)


def test_every_node_ends_with_its_final_status_after_the_last_tick(
    run: tuple[dict[str, object], Recording],
) -> None:
    summary, rec = run
    ticks = int(summary["ticks"])  # type: ignore[call-overload]
    lanes = sorted(e for e in rec.entities if e.startswith("tree/nodes/"))
    assert len(lanes) >= 5  # the root and its four skills, named by what they do
    for skill in SKILLS:
        assert any(lane.endswith(f"_{skill}") for lane in lanes), f"no lane named {skill}: {lanes}"
    colours = {s: int.from_bytes(bytes(STATUS_COLOURS[s]), "big") for s in STATUSES}
    for lane in lanes:
        config = dict(
            zip(
                rec.values(lane, "StateConfiguration:values")[0][1],
                rec.values(lane, "StateConfiguration:colors")[0][1],
                strict=True,
            )
        )
        assert config == colours, lane
        tick, state = rec.values(lane, "StateChange:state")[-1]
        assert tick is not None and tick > ticks - 1, f"{lane}: last status at tick {tick} of {ticks}"
        assert state[0] in STATUSES
    root = min(lanes, key=len)
    final = rec.values(root, "StateChange:state")[-1][1][0]
    # a failed run's root failed, or was stopped (INVALID) when the run hit its time limit
    assert final == "SUCCESS" if summary["status"] == "SUCCESS" else final in ("FAILURE", "INVALID")
    assert rec.values("tree/subtasks", "StateChange:state")[-1][1] == [f"run {summary['status']}"]
    if summary["status"] == "SUCCESS":
        assert {rec.values(lane, "StateChange:state")[-1][1][0] for lane in lanes} == {"SUCCESS"}


def test_the_library_log_records_are_in_the_recording(run: tuple[dict[str, object], Recording]) -> None:
    _, rec = run
    logs = [e for e in rec.entities if e.startswith("logs/")]
    assert "logs/robomatch_bt/command" in logs, logs
    texts = [t[0] for _, t in rec.values("logs/robomatch_bt/command", "TextLog:text")]
    assert any(t.startswith("plan (offline") for t in texts), texts


def test_the_tree_graph_follows_the_run(run: tuple[dict[str, object], Recording]) -> None:
    summary, rec = run
    ids = rec.values("tree/graph", "GraphNodes:node_ids")[-1][1]
    assert ids[0] == "root" and len(ids) == 5
    assert len(rec.values("tree/graph", "GraphEdges:edges")[-1][1]) == 4
    assert len(rec.values("tree/graph", "GraphNodes:colors")) > 2  # re-coloured as the run goes
