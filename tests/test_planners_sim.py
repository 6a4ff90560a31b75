"""Both planners against the real simulated-expert library and real MuJoCo cam_high renders."""

from __future__ import annotations

import json
from collections.abc import Iterator

import numpy as np
import pytest
from planners_support import ChatServer, Reply

from hardware.sim.robot import SimRobot
from hardware.sim.tasks import available_task_names, get_task
from planners import OfflinePlanner, PlanError, VLMPlanner
from planners.scene import parse_scene
from planners.spec import ConditionSpec, iter_nodes, problems, skill_names
from skills.library import SkillLibrary
from skills.sim_experts import sim_expert_library

TASKS = available_task_names()
OBJECTS = {
    "clean_trash": ["trash"],
    "transfer_cube": ["cube"],
    "insertion": ["peg", "socket"],
    "wipe_table": ["sponge", "stain"],
    "sort_workpiece": ["piece"],
    "deliver_tool": [],
}


@pytest.fixture(scope="module")
def library() -> SkillLibrary:
    return sim_expert_library()


@pytest.fixture(scope="module")
def renders() -> dict[str, np.ndarray]:
    out = {}
    for task in TASKS:
        robot = SimRobot(task, seed=1, cameras=("cam_high",))
        try:
            out[task] = robot.observe().images["cam_high"]
        finally:
            robot.disconnect()
    return out


def expected(task: str, library: SkillLibrary) -> list[str]:
    names = [s.name for s in get_task(task).subtasks()]
    return [n if n in library and library.get(n).spec.task == task else f"{task}.{n}" for n in names]


@pytest.mark.parametrize("task", TASKS)
def test_the_scene_parser_finds_each_tasks_objects(task: str, renders: dict[str, np.ndarray]) -> None:
    scene = parse_scene(renders[task])
    if OBJECTS.get(task):  # deliver_tool starts away from its tables: nothing to look for
        assert scene.table is not None
    for name in OBJECTS.get(task, []):
        assert scene.has(name), f"{task}: no {name} in {scene.describe()}"


def test_objects_of_other_tasks_are_not_seen(renders: dict[str, np.ndarray]) -> None:
    if "wipe_table" in renders:
        assert not parse_scene(renders["wipe_table"]).has("trash")
    if "insertion" in renders:
        s = parse_scene(renders["insertion"])
        assert s.has("peg") and not s.has("cube")  # the long red peg is no cube
    if "clean_trash" in renders:
        s = parse_scene(renders["clean_trash"])
        assert not s.has("sponge") and not s.has("stain") and not s.has("cube")


@pytest.mark.parametrize("task", TASKS)
def test_offline_plans_each_tasks_own_instruction_from_its_scene(
    task: str, renders: dict[str, np.ndarray], library: SkillLibrary
) -> None:
    instruction = get_task(task).instruction
    plan = OfflinePlanner().plan(instruction, renders[task], library)
    assert problems(plan.tree, library) == []
    want = expected(task, library)
    if task == "sort_workpiece":
        assert skill_names(plan.tree) == [n for n in library.names() if n.startswith("sort_piece_")]
        guards = [n for _, n, _ in iter_nodes(plan.tree) if isinstance(n, ConditionSpec)]
        assert guards and all(g.checker == "sort_workpiece_success" for g in guards)
    else:
        assert skill_names(plan.tree) == want, plan.reasoning


def test_a_task_asked_for_in_the_wrong_scene_is_refused(renders: dict[str, np.ndarray], library: SkillLibrary) -> None:
    if "wipe_table" not in renders or "clean_trash" not in renders:
        pytest.skip("needs the wipe_table and clean_trash tasks")
    with pytest.raises(PlanError, match="the scene shows no sponge or stain"):
        OfflinePlanner().plan("wipe the table with the sponge", renders["clean_trash"], library)


@pytest.fixture
def server() -> Iterator[ChatServer]:
    s = ChatServer().start()
    yield s
    s.close()


@pytest.mark.parametrize("task", TASKS)
def test_the_vlm_planner_with_the_real_catalogue_and_image(
    task: str, renders: dict[str, np.ndarray], library: SkillLibrary, server: ChatServer
) -> None:
    want = expected(task, library)
    tree = {"type": "sequence", "label": task, "children": [{"type": "skill", "name": n} for n in want]}
    server.push(Reply(json.dumps({"reasoning": f"the scene is {task}", "tree": tree})))
    plan = VLMPlanner(base_url=server.url, model="m").plan(get_task(task).instruction, renders[task], library)
    assert skill_names(plan.tree) == want
    system = server.requests[0]["body"]["messages"][0]["content"]
    assert all(n in system for n in want) and f"{task}_success" in system


@pytest.mark.parametrize("task", [t for t in ("transfer_cube", "sort_workpiece") if t in TASKS])
def test_an_offline_plan_from_the_scene_runs_to_success(task: str, library: SkillLibrary, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from robomatch_bt.executive import Executive

    seen = SimRobot(task, seed=0, cameras=("cam_high",))
    try:
        image = seen.observe().images["cam_high"]
    finally:
        seen.disconnect()
    instruction = get_task(task).instruction
    plan = OfflinePlanner().plan(instruction, image, library)
    robot = SimRobot(task, seed=0, render=False)
    with robot:
        ex = Executive(robot, library, dt=robot.spec.dt, lockstep=True, log_dir=tmp_path)
        result = ex.run(plan.tree, instruction=instruction, max_seconds=1.5 * robot.task.max_steps * robot.spec.dt)
    assert result.status == "SUCCESS", result.reason
    assert robot.task.success(robot.observe().sim)  # type: ignore[arg-type]


class _StallsFirst:
    """A policy wrapper that holds still on its first episode (so the skill times out), then works."""

    def __init__(self, inner) -> None:  # type: ignore[no-untyped-def]
        self.inner = inner
        self.episodes = 0

    def reset(self, args) -> None:  # type: ignore[no-untyped-def]
        self.episodes += 1
        self.inner.reset(args)

    def act(self, obs):  # type: ignore[no-untyped-def]
        from hardware.interface import Action

        return Action(qpos=obs.qpos.copy()) if self.episodes == 1 else self.inner.act(obs)

    def close(self) -> None:
        self.inner.close()


@pytest.mark.skipif("transfer_cube" not in TASKS, reason="needs the transfer_cube task")
def test_a_failed_skill_is_replanned_and_the_run_recovers(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import dataclasses

    from robomatch_bt.command import run_command

    library = sim_expert_library(["transfer_cube"])
    grasp = library.get("grasp_cube")
    grasp.spec = dataclasses.replace(grasp.spec, timeout_s=3.0)
    grasp.policy = _StallsFirst(grasp.policy)  # type: ignore[assignment]
    robot = SimRobot("transfer_cube", seed=0, render=False)  # no image: this test is about the replan
    with robot:
        out = run_command("hand the cube over", robot, library, OfflinePlanner(), log_dir=tmp_path, max_seconds=30.0)
    assert out.run.status == "SUCCESS", out.run.reason
    assert len(out.replans) == 1 and "timed out" in out.replans[0]["after"]
    replanned = out.replans[0]["tree"]
    assert replanned["children"][0]["type"] == "retry"
    grasps = [s.status for s in out.run.subtasks if s.skill == "grasp_cube"]
    assert grasps[0] == "FAILURE" and grasps[-1] == "SUCCESS" and len(grasps) <= 3
