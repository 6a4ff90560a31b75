"""wipe_table, sort_workpiece, deliver_tool: seeded layouts, stage predicates, the scripted experts."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from hardware.interface import DT
from hardware.sim import model as rm
from hardware.sim.robot import SimRobot, SimSnapshot
from hardware.sim.rollout import rollout_expert
from hardware.sim.tasks import get_task
from hardware.sim.tasks.sort_workpiece import MAX_PIECES, MIN_PIECES, piece_name
from hardware.sim.tasks.wipe_table import CLEAN_GOAL, REST_Z, SPONGE, SPONGE_RADIUS, cell_centers

TASKS = ("wipe_table", "sort_workpiece", "deliver_tool")
SKILLS = {
    "wipe_table": ["grasp_sponge", "wipe_patch", "place_sponge"],
    "deliver_tool": [
        "move_to_tool_table",
        "grasp_screw",
        "grasp_pouch",
        "move_to_workbench",
        "put_tools",
        "return_to_start",
    ],
}


@pytest.fixture(scope="module")
def robots() -> dict[str, SimRobot]:
    return {t: SimRobot(t, seed=0, render=False) for t in TASKS}


def _layout(state: object) -> dict[str, np.ndarray]:
    sim = state.sim  # type: ignore[attr-defined]
    out = {k: np.asarray(v).copy() for k, v in sim.object_poses.items()}
    for key in ("patch_center", "sponge_home", "tool_park", "bench_park", "tray_pose"):
        if key in sim.extras:
            out[key] = np.asarray(sim.extras[key]).copy()
    if "sort_layout" in sim.extras:
        lay = sim.extras["sort_layout"]
        out["colours"] = np.array([hash(c) for c in lay["pieces"]])
    return out


@pytest.mark.parametrize("task", TASKS)
def test_reset_is_deterministic_per_seed_and_differs_across_seeds(robots: dict[str, SimRobot], task: str) -> None:
    robot = robots[task]
    first = _layout(robot.reset(4))
    rollout_expert(robot, max_steps=40)  # disturb the scene, then reset again
    again = _layout(robot.reset(4))
    assert first.keys() == again.keys()
    for key in first:
        np.testing.assert_array_equal(first[key], again[key], err_msg=key)
    other = _layout(robot.reset(5))
    assert any(first[k].shape != other[k].shape or not np.array_equal(first[k], other[k]) for k in first if k in other)


@pytest.mark.parametrize("task", TASKS)
def test_stage_predicates_false_at_reset(robots: dict[str, SimRobot], task: str) -> None:
    robot = robots[task]
    for seed in range(3):
        state = robot.reset(seed).sim
        assert state is not None
        for stage in robot.task.stages():
            assert not stage.predicate(state), f"{task} seed {seed}: stage {stage.name} holds at reset"
        assert not robot.task.success(state)
        subs = robot.task.subtasks()
        assert not subs[0].done(state)


@pytest.mark.parametrize(("task", "seed"), [("wipe_table", 1), ("sort_workpiece", 0), ("deliver_tool", 2)])
def test_expert_succeeds_with_stages_in_order(robots: dict[str, SimRobot], task: str, seed: int) -> None:
    robot = robots[task]
    robot.reset(seed)
    result = rollout_expert(robot)
    assert result.success, result.to_dict()
    steps = [s.step for s in result.stages]
    assert all(s.success for s in result.stages), result.to_dict()
    assert steps == sorted(steps) and steps[0] > 0
    names = [s.name for s in result.subtasks]
    assert names == [s.name for s in robot.task.subtasks()] and all(s.done for s in result.subtasks)
    if task in SKILLS:
        assert names == SKILLS[task]
    assert result.steps <= robot.task.max_steps


def test_wipe_cleans_only_under_the_sponge_and_only_with_contact(robots: dict[str, SimRobot]) -> None:
    robot = robots["wipe_table"]
    obs = robot.reset(2)
    assert obs.sim is not None and obs.sim.extras["cleaned_fraction"] == 0.0
    m, d = robot.model, robot.data
    adr = int(m.joint(f"{SPONGE}_joint").qposadr[0])
    center = np.asarray(obs.sim.extras["patch_center"])
    spot = center + np.array([-0.03, 0.02])

    # Hovering 1 cm over the patch: no contact, nothing cleaned.
    d.qpos[adr : adr + 7] = [spot[0], spot[1], REST_Z + 0.01, 1, 0, 0, 0]
    mujoco.mj_forward(m, d)
    state = robot.observe().sim
    assert state is not None and not state.touching(SPONGE, "wipe_table")
    assert state.extras["cleaned_fraction"] == 0.0

    # Resting on the patch: exactly the cells within the sponge's radius are cleaned.
    d.qpos[adr : adr + 7] = [spot[0], spot[1], REST_Z - 0.0005, 1, 0, 0, 0]
    mujoco.mj_forward(m, d)
    state = robot.observe().sim
    assert state is not None and state.touching(SPONGE, "wipe_table")
    rel = cell_centers(center) - spot
    expected = np.hypot(rel[..., 0], rel[..., 1]) <= SPONGE_RADIUS
    assert 0 < expected.sum() < expected.size
    np.testing.assert_array_equal(state.extras["cleaned_cells"], expected)
    assert state.extras["cleaned_fraction"] == pytest.approx(expected.mean())

    # Lifted away again: the cleaned cells stay cleaned, no new ones appear.
    d.qpos[adr : adr + 7] = [center[0] + 0.05, center[1] - 0.05, REST_Z + 0.05, 1, 0, 0, 0]
    mujoco.mj_forward(m, d)
    state = robot.observe().sim
    assert state is not None
    np.testing.assert_array_equal(state.extras["cleaned_cells"], expected)

    # The memory lives in the simulator state: snapshot / restore carries it, a reset clears it.
    snap = robot.snapshot()
    assert robot.reset(2).sim.extras["cleaned_fraction"] == 0.0  # type: ignore[union-attr]
    restored = robot.restore(snap).sim
    assert restored is not None
    np.testing.assert_array_equal(restored.extras["cleaned_cells"], expected)


def test_wipe_expert_cleaned_fraction_is_monotone_and_reaches_the_goal(robots: dict[str, SimRobot]) -> None:
    robot = robots["wipe_table"]
    robot.reset(3)
    fractions: list[float] = []

    def record(step: int, obs: object, action: object, name: str) -> None:
        fractions.append(float(obs.sim.extras["cleaned_fraction"]))  # type: ignore[attr-defined]

    result = rollout_expert(robot, on_step=record)
    assert result.success
    assert fractions == sorted(fractions) and fractions[0] == 0.0
    grasped_at = result.stages[0].step
    assert grasped_at is not None and max(fractions[:grasped_at]) == 0.0  # nothing cleaned before the sponge is held
    assert robot.observe().sim.extras["cleaned_fraction"] >= CLEAN_GOAL  # type: ignore[union-attr]


def test_sort_number_of_pieces_and_colours_vary_with_seed(robots: dict[str, SimRobot]) -> None:
    robot = robots["sort_workpiece"]
    counts, colour_sets = set(), set()
    for seed in range(12):
        state = robot.reset(seed).sim
        assert state is not None
        layout = state.extras["sort_layout"]
        n = len(layout["pieces"])
        assert MIN_PIECES <= n <= MAX_PIECES
        assert set(layout["pieces"]) == set(layout["bins"])  # every colour in play has a bin, and a piece
        assert [s.name for s in robot.task.subtasks()] == [f"sort_piece_{k + 1}" for k in range(n)]
        for i in range(MAX_PIECES):
            p = state.object_poses[piece_name(i)]
            on_table = abs(p[2] - (rm.TABLE_HEIGHT + 0.02)) < 1e-6 and p[0] > rm.TABLE_EDGE_X
            assert on_table == (i < n)
        counts.add(n)
        colour_sets.add(tuple(sorted(layout["bins"])))
    assert len(counts) >= 2 and len(colour_sets) >= 2
    assert {len(c) for c in colour_sets} == {2, 3}


def test_fresh_task_lists_every_sort_skill() -> None:
    """Before any reset (what SkillLibrary.sim_experts sees) every possible piece skill is listed."""
    task = get_task("sort_workpiece")
    names = [s.name for s in task.subtasks()]
    assert names == [f"sort_piece_{k + 1}" for k in range(MAX_PIECES)]
    assert set(names) <= set(task.controllers())


def test_deliver_tool_controllers_run_alone_from_boundary_states(robots: dict[str, SimRobot]) -> None:
    """Snapshot at two subtask boundaries, then a fresh controller finishes its subtask alone from there."""
    robot = robots["deliver_tool"]
    snaps: dict[str, SimSnapshot] = {}

    def mark(step: int, obs: object, action: object, name: str) -> None:
        if name not in snaps:
            snaps[name] = robot.snapshot()

    robot.reset(6)
    assert rollout_expert(robot, on_step=mark).success
    for name in ("grasp_pouch", "put_tools"):
        obs = robot.restore(snaps[name])
        sub = next(s for s in robot.task.subtasks() if s.name == name)
        assert obs.sim is not None and not sub.done(obs.sim)
        controller = get_task("deliver_tool").controllers()[name]
        for _ in range(int(sub.timeout_s / DT)):
            robot.act(controller.act(obs))
            obs = robot.observe()
            assert obs.sim is not None
            if sub.done(obs.sim):
                break
        assert sub.done(obs.sim), f"{name} did not finish alone"


def test_deliver_tool_layout_needs_driving(robots: dict[str, SimRobot]) -> None:
    robot = robots["deliver_tool"]
    for seed in range(3):
        state = robot.reset(seed).sim
        assert state is not None
        tool, bench = state.extras["tool_park"], state.extras["bench_park"]
        assert math.hypot(tool[0], tool[1]) > 1.2 and math.hypot(bench[0], bench[1]) > 1.2
        assert tool[1] > 0 > bench[1]  # tool table ahead left, workbench ahead right


@pytest.mark.parametrize(
    ("task", "skill", "seed"), [("wipe_table", "wipe_patch", 4), ("sort_workpiece", "sort_piece_2", 3)]
)
def test_a_later_skill_runs_alone_from_the_reset_state(
    robots: dict[str, SimRobot], task: str, skill: str, seed: int
) -> None:
    """Skills plan from what they find: wipe_patch picks the sponge up first, sort_piece_2 skips piece 1."""
    robot = robots[task]
    obs = robot.reset(seed)
    sub = next(s for s in robot.task.subtasks() if s.name == skill)
    controller = get_task(task).controllers()[skill]
    for _ in range(int(sub.timeout_s / DT)):
        robot.act(controller.act(obs))
        obs = robot.observe()
        assert obs.sim is not None
        if sub.done(obs.sim):
            break
    assert sub.done(obs.sim), f"{skill} did not finish alone from the reset state"
    if task == "sort_workpiece":
        first = robot.task.subtasks()[0]
        assert not first.done(obs.sim)  # piece 1 was left where it was
