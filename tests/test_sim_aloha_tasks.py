"""The two ALOHA tasks on the simulated RoboMatch: layouts, stage predicates, scripted experts.

Everything runs on the real MuJoCo model with rendering off (a rollout takes about a second).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from hardware.interface import START_ARM_QPOS, Observation
from hardware.sim import model as rm
from hardware.sim.robot import SimRobot
from hardware.sim.rollout import rollout_expert
from hardware.sim.tasks import get_task
from hardware.sim.tasks.expert import ExpertController, quat_to_mat
from hardware.sim.tasks.insertion import PEG, SOCKET, Insertion
from hardware.sim.tasks.transfer_cube import CUBE, TransferCube

TASKS = ("transfer_cube", "insertion")
OBJECTS = {"transfer_cube": (CUBE,), "insertion": (PEG, SOCKET)}


def _run_controller(
    robot: SimRobot, controller: ExpertController, done_name: str, limit: int
) -> tuple[bool, int, Observation]:
    """Step one controller alone until its subtask's flag holds; (done, steps, last observation)."""
    controller.reset()
    obs = robot.observe()
    for step in range(limit):
        assert obs.sim is not None
        if obs.sim.stages[done_name]:
            return True, step, obs
        robot.act(controller.act(obs))
        obs = robot.observe()
    assert obs.sim is not None
    return bool(obs.sim.stages[done_name]), limit, obs


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("seed", [0, 7])
def test_expert_succeeds_with_stages_in_order(task: str, seed: int) -> None:
    robot = SimRobot(task, seed=seed, render=False)
    result = rollout_expert(robot)
    assert result.success, result.to_dict()
    assert result.steps <= robot.task.max_steps
    steps = [s.step for s in result.stages]
    assert all(s is not None for s in steps), result.to_dict()
    assert steps == sorted(steps), f"stages out of order: {result.to_dict()}"
    names = [s.name for s in result.subtasks]
    assert names == [s.name for s in robot.task.subtasks()]
    assert all(s.done for s in result.subtasks)
    # The expert switched controllers only after the first subtask's predicate held and its
    # controller finished the motion (the lift and the hold), not at the first step it held.
    assert result.subtasks[0].end > result.stages[1].step + 20


def test_a_demonstration_plays_the_last_subtask_out_not_just_to_its_first_success() -> None:
    """A hand-over demonstration must show the right gripper opening all the way and the arms
    retreating: cut at the first successful step it held 3-6 steps of the release, and a policy
    trained on it never let go."""
    cut = rollout_expert(SimRobot("transfer_cube", seed=3, render=False))
    robot = SimRobot("transfer_cube", seed=3, render=False)
    commands: list[float] = []
    full = rollout_expert(robot, finish_motion=True, on_step=lambda i, o, a, s: commands.append(float(a.qpos[13])))
    assert cut.success and full.success
    assert full.steps > cut.steps + 40  # the release and retreat
    assert full.steps <= robot.task.max_steps
    assert full.subtasks[-1].done and full.subtasks[-1].end == full.steps
    assert max(commands[cut.steps :]) == pytest.approx(1.0)  # the right gripper fully open
    assert commands[cut.steps - 1] < 0.9  # where the cut demonstration ended the release had only begun


@pytest.mark.parametrize("task", TASKS)
def test_the_first_subtask_ends_with_its_objects_lifted_clear_and_still(task: str) -> None:
    """A demonstration's grasp segment ends in a stable success state a policy can learn to
    reach and a checker can recognise: predicate true, objects well above the table, at rest."""
    robot = SimRobot(task, seed=2, render=False)
    boundary: dict[str, Observation] = {}
    names = [s.name for s in robot.task.subtasks()]

    def on_step(step: int, obs: Observation, action: object, active: str) -> None:
        if active == names[1] and "obs" not in boundary:
            boundary["obs"] = obs

    assert rollout_expert(robot, on_step=on_step).success
    sim = boundary["obs"].sim
    assert sim is not None
    assert robot.task.subtasks()[0].done(sim)
    for name in OBJECTS[task]:
        assert sim.object_poses[name][2] > rm.TABLE_HEIGHT + 0.05, (name, sim.object_poses[name])
    arm_joints = np.r_[0:6, 7:13]  # both arms' six joints (the grippers' own motion aside)
    assert float(np.max(np.abs(boundary["obs"].qvel[arm_joints]))) < 0.05


@pytest.mark.parametrize("task", TASKS)
def test_stage_predicates_false_at_reset(task: str) -> None:
    for seed in (0, 1, 2):
        obs = SimRobot(task, seed=seed, render=False).observe()
        assert obs.sim is not None
        assert not any(obs.sim.stages.values()), obs.sim.stages


@pytest.mark.parametrize("task", TASKS)
def test_reset_is_deterministic_per_seed(task: str) -> None:
    a = SimRobot(task, seed=3, render=False)
    b = SimRobot(task, seed=3, render=False)
    c = SimRobot(task, seed=4, render=False)
    for name in OBJECTS[task]:
        pa, pb, pc = (r.observe().sim.object_poses[name] for r in (a, b, c))  # type: ignore[union-attr]
        np.testing.assert_array_equal(pa, pb)
        assert np.linalg.norm(pa[:2] - pc[:2]) > 1e-4
    # A robot reset to a seed it has seen before is back to that layout (and stays deterministic).
    first = rollout_expert(a, max_steps=60)
    a.reset(3)
    again = rollout_expert(a, max_steps=60)
    assert first.to_dict() == again.to_dict()


def test_spawn_ranges_follow_the_aloha_layout() -> None:
    """ALOHA's spawn boxes mapped by aloha_to_base: cube and peg on the right, socket on the left."""
    low_x, high_x = rm.aloha_to_base(0, 0.4)[0], rm.aloha_to_base(0, 0.6)[0]
    for seed in range(12):
        cube = SimRobot("transfer_cube", seed=seed, render=False).observe().sim.object_poses[CUBE]  # type: ignore[union-attr]
        assert low_x <= cube[0] <= high_x and -0.2 <= cube[1] <= 0.0
        assert cube[2] == pytest.approx(rm.TABLE_HEIGHT + 0.02)
    for seed in range(6):
        poses = SimRobot("insertion", seed=seed, render=False).observe().sim.object_poses  # type: ignore[union-attr]
        assert low_x <= poses[PEG][0] <= high_x and -0.2 <= poses[PEG][1] <= -0.1
        assert low_x <= poses[SOCKET][0] <= high_x and 0.1 <= poses[SOCKET][1] <= 0.2


def test_registry_gives_the_aloha_tasks() -> None:
    assert isinstance(get_task("transfer_cube"), TransferCube)
    assert isinstance(get_task("insertion"), Insertion)


@pytest.mark.parametrize(
    ("task", "first", "second"),
    [("transfer_cube", "grasp_cube", "handover_cube"), ("insertion", "grasp_peg_and_socket", "insert_peg")],
)
def test_controllers_run_alone_as_skills(task: str, first: str, second: str) -> None:
    """The first controller alone reaches its done; then a fresh second controller alone finishes the task."""
    robot = SimRobot(task, seed=5, render=False)
    controllers = robot.task.controllers()
    c1, c2 = controllers[first], controllers[second]
    assert isinstance(c1, ExpertController) and isinstance(c2, ExpertController)
    done, steps1, _ = _run_controller(robot, c1, first, limit=250)
    assert done, f"{first} alone did not reach its done in 250 steps"
    fresh = robot.task.controllers()[second]
    assert isinstance(fresh, ExpertController)
    done, steps2, obs = _run_controller(robot, fresh, second, limit=300)
    assert done, f"{second} alone did not reach its done in 300 steps"
    assert obs.sim is not None and robot.task.success(obs.sim)


def test_grasp_controller_replans_from_the_state_it_finds() -> None:
    """Interrupted halfway and reset, the grasp controller plans afresh from where the arm now is."""
    robot = SimRobot("transfer_cube", seed=11, render=False)
    grasp = robot.task.controllers()["grasp_cube"]
    obs = robot.observe()
    for _ in range(50):
        robot.act(grasp.act(obs))
        obs = robot.observe()
    # Halfway to the cube: the right arm has left its start pose and has not touched anything yet.
    assert np.abs(obs.qpos[7:13] - START_ARM_QPOS[:6]).max() > 0.2
    assert obs.sim is not None and not obs.sim.stages["right_touch"]
    assert isinstance(grasp, ExpertController)
    done, _, _ = _run_controller(robot, grasp, "grasp_cube", limit=250)
    assert done


def test_controllers_refuse_observations_without_sim_state() -> None:
    robot = SimRobot("transfer_cube", seed=0, render=False)
    obs = robot.observe()
    obs.sim = None
    with pytest.raises(ValueError, match="privileged"):
        robot.task.controllers()["grasp_cube"].act(obs)


def test_grasp_controller_retries_after_losing_the_cube() -> None:
    """The cube is snatched from between the closed fingers: the controller plans again and grasps it where it lies."""
    import mujoco

    robot = SimRobot("transfer_cube", seed=2, render=False)
    grasp = robot.task.controllers()["grasp_cube"]
    assert isinstance(grasp, ExpertController)
    done, _, obs = _run_controller(robot, grasp, "right_touch", limit=200)
    assert done
    adr = int(robot.model.joint("cube_joint").qposadr[0])
    dadr = int(robot.model.joint("cube_joint").dofadr[0])
    moved = obs.sim.object_poses[CUBE][:3] + np.array([-0.08, 0.06, 0.0])  # type: ignore[union-attr]
    robot.data.qpos[adr : adr + 7] = (*moved, 1.0, 0.0, 0.0, 0.0)
    robot.data.qvel[dadr : dadr + 6] = 0.0
    mujoco.mj_forward(robot.model, robot.data)
    obs = robot.observe()
    for _ in range(400):
        assert obs.sim is not None
        if obs.sim.stages["grasp_cube"]:
            break
        robot.act(grasp.act(obs))
        obs = robot.observe()
    assert obs.sim is not None and obs.sim.stages["grasp_cube"]
    assert grasp.plans >= 2
    assert np.linalg.norm(obs.sim.object_poses[CUBE][:2] - moved[:2]) < 0.03


def test_handover_controller_holds_still_without_a_held_cube() -> None:
    robot = SimRobot("transfer_cube", seed=0, render=False)
    handover = robot.task.controllers()["handover_cube"]
    start = robot.observe().qpos.copy()
    obs = robot.observe()
    for _ in range(30):
        action = handover.act(obs)
        np.testing.assert_allclose(action.qpos[:6], start[:6])
        np.testing.assert_allclose(action.qpos[7:13], start[7:13])
        robot.act(action)
        obs = robot.observe()


def test_stage_predicates_on_hand_made_states() -> None:
    """The documented meaning of the stages, on states built by hand (no simulation)."""
    from hardware.interface import SimState
    from hardware.sim.tasks import insertion, transfer_cube

    air = np.array([0.6, 0.0, rm.TABLE_HEIGHT + 0.15, 1.0, 0.0, 0.0, 0.0])
    on_table = np.array([0.6, 0.0, rm.TABLE_HEIGHT + 0.02, 1.0, 0.0, 0.0, 0.0])
    both = {("cube", "left_left_finger_link"), ("cube", "right_right_finger_link")}
    assert not transfer_cube.handover(SimState(object_poses={CUBE: air}, contacts=both))  # the right still holds it
    left_only = {("cube", "left_left_finger_link")}
    assert transfer_cube.handover(SimState(object_poses={CUBE: air}, contacts=left_only))
    # Resting on the table (contact) or on the floor (low) is never "off the table".
    assert not transfer_cube.handover(SimState(object_poses={CUBE: on_table}, contacts=left_only | {("cube", "table")}))
    floor = np.array([0.6, 0.0, 0.02, 1.0, 0.0, 0.0, 0.0])
    assert not transfer_cube.handover(SimState(object_poses={CUBE: floor}, contacts=left_only))

    socket = np.array([0.56, 0.04, 0.9, 1.0, 0.0, 0.0, 0.0])
    inside = np.array([0.56, 0.04 - 0.06 - 0.06 + 0.01, 0.9, 1.0, 0.0, 0.0, 0.0])  # tip 1 cm past the mouth
    outside = inside - np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0])
    beside = inside + np.array([0.03, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    for peg, expected in ((inside, True), (outside, False), (beside, False)):
        state = SimState(object_poses={PEG: peg, SOCKET: socket})
        assert insertion.peg_in_socket(state) is expected
    assert insertion.pin_touched(SimState(extras={insertion.PIN_DISTANCE: -0.001}))
    assert not insertion.pin_touched(SimState(extras={insertion.PIN_DISTANCE: 0.01}))


@pytest.mark.parametrize("yaw_deg", [35.0, -60.0])
def test_grasp_follows_a_turned_cube(yaw_deg: float) -> None:
    """A cube turned on the table (not in ALOHA's layout, but where a dropped cube may lie) is pinched across two faces."""
    import mujoco

    robot = SimRobot("transfer_cube", seed=4, render=False)
    adr = int(robot.model.joint("cube_joint").qposadr[0])
    half = np.radians(yaw_deg) / 2
    robot.data.qpos[adr + 3 : adr + 7] = (np.cos(half), 0.0, 0.0, np.sin(half))
    mujoco.mj_forward(robot.model, robot.data)
    done, _, obs = _run_controller(robot, robot.task.controllers()["grasp_cube"], "grasp_cube", limit=250)  # type: ignore[arg-type]
    assert done
    assert obs.sim is not None
    assert all(obs.sim.touching(f, CUBE) for f in ("right_left_finger_link", "right_right_finger_link"))
    # The fingers close across two faces: the finger axis is square to the cube's faces, not on its edges.
    finger = quat_to_mat(obs.ee_quat[1])[:, 1]
    cube_yaw = 2.0 * np.arctan2(obs.sim.object_poses[CUBE][6], obs.sim.object_poses[CUBE][3])
    off = (np.arctan2(finger[1], finger[0]) - cube_yaw) % (np.pi / 2)
    assert min(off, np.pi / 2 - off) < np.radians(6.0)
