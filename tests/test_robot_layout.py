"""Robot-declared layouts: every layer takes the joint, arm and base layout from the robot's
``RobotSpec``. A one-arm robot without a base (six joints and a gripper, 7 entries) runs a tree to
SUCCESS through the same arbiter and safety filter as RoboMatch, and records, exports and sizes
policies for its own layout; the RoboMatch spec keeps today's layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hardware.episodes import EpisodeReader, EpisodeWriter, spec_from_dict
from hardware.interface import (
    ARM_JOINTS,
    ROBOMATCH,
    START_ARM_QPOS,
    Action,
    ActionError,
    ArmGroup,
    Observation,
    RobotDims,
    RobotSpec,
)
from hardware.lerobot import export_lerobot
from hardware.safety import DEFAULT_MAX_GRIPPER_STEP, DEFAULT_MAX_JOINT_STEP, SafetyFilter
from robomatch_bt.arbiter import Arbiter
from robomatch_bt.compose import sequence, skill
from robomatch_bt.context import Command
from robomatch_bt.executive import Executive
from robomatch_bt.testing import ARM_LOWER, ARM_UPPER, FAKE_SPEC, FakeRobot, make_skill
from skills.arms import restrict_to_arms
from skills.library import SkillLibrary

ONE_ARM = RobotSpec(
    joint_names=ARM_JOINTS,
    arms=(ArmGroup("right", tuple(range(7)), gripper=6),),
    base_command=(),
    joint_lower=ARM_LOWER,
    joint_upper=ARM_UPPER,
    camera_names=(),
    lockstep=True,
)
"""One ViperX arm (six joints, then the gripper) on a fixed table: no base."""

REACH = START_ARM_QPOS + np.array([0.5, 0.3, 0.0, 0.0, -0.2, 0.0, 0.0])


def one_arm_action(qpos: np.ndarray) -> Action:
    return Action(qpos=qpos, spec=ONE_ARM)


# -- the spec ------------------------------------------------------------------------------------


def test_the_robomatch_spec_keeps_todays_layout() -> None:
    spec = RobotSpec()
    assert spec == ROBOMATCH
    assert spec.n_joints == 14 and spec.action_dim == 16 and spec.base_command == ("v", "omega")
    assert [(a.name, a.joints, a.gripper) for a in spec.arms] == [
        ("left", tuple(range(0, 7)), 6),
        ("right", tuple(range(7, 14)), 13),
    ]
    assert spec.gripper_indices == (6, 13) and spec.gripper_of("right") == 13
    assert spec.dims() == RobotDims() == RobotDims(n_joints=14, n_arms=2, base_dim=2)
    np.testing.assert_array_equal(spec.base_limits(), [spec.max_base_linear, spec.max_base_angular])


@pytest.mark.parametrize("spec", [FAKE_SPEC, ONE_ARM, RobotSpec(lockstep=False)], ids=["robomatch", "one_arm", "real"])
def test_to_dict_round_trips_including_lockstep(spec: RobotSpec) -> None:
    d = json.loads(json.dumps(spec.to_dict()))
    assert d["lockstep"] == spec.lockstep
    assert spec_from_dict(d) == spec == RobotSpec.from_dict(d)


def test_a_spec_saved_before_layouts_loads_as_robomatch() -> None:
    old = RobotSpec(joint_lower=ARM_LOWER * 2, joint_upper=ARM_UPPER * 2).to_dict()
    for key in ("lockstep", "arms", "base_command"):
        del old[key]
    spec = spec_from_dict(old)
    assert spec.arms == ROBOMATCH.arms and spec.base_command == ROBOMATCH.base_command and not spec.lockstep
    assert spec.joint_lower == ARM_LOWER * 2


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"arms": (ArmGroup("left", (0, 1)), ArmGroup("right", (1, 2)))}, "a joint belongs to one arm"),
        ({"arms": (ArmGroup("right", (0, 1), gripper=5),)}, "gripper 5 is not one of its joints"),
        ({"arms": (ArmGroup("right", (0, 20)),)}, "joint 20"),
        ({"arms": (ArmGroup("right", (0,)), ArmGroup("right", (1,)))}, "distinct names"),
        ({"joint_lower": (0.0,) * 3}, "3 entries for 14 joints"),
    ],
)
def test_an_inconsistent_spec_says_what_is_wrong(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RobotSpec(**kwargs)  # type: ignore[arg-type]


def test_actions_are_checked_against_the_spec_they_are_for() -> None:
    a = one_arm_action(REACH)
    assert a.qpos.shape == (7,) and a.base_vel.shape == (0,) and a.vector().shape == (7,)
    assert Action.from_vector(a.vector(), ONE_ARM.dims()).qpos.tolist() == REACH.tolist()
    with pytest.raises(ActionError, match=r"qpos must have shape \(14,\)"):
        Action(qpos=REACH)  # no spec: the RoboMatch layout
    with pytest.raises(ActionError, match=r"base_vel must have shape \(0,\)"):
        Action(qpos=REACH, base_vel=np.zeros(2), spec=ONE_ARM)
    with pytest.raises(ActionError, match=r"shape \(7,\)"):
        Action.from_vector(np.zeros(16), ONE_ARM)


# -- arbiter and safety filter on 7 entries ------------------------------------------------------


def test_the_arbiter_merges_by_arms_on_a_one_arm_robot() -> None:
    arbiter = Arbiter(ONE_ARM)
    arbiter.reset(START_ARM_QPOS)
    for arms in ("right", "both", "all"):
        out = np.asarray(arbiter.merge([Command(arms, one_arm_action(REACH), "root/0")]))
        assert out.shape == (7,)
        np.testing.assert_array_equal(out, REACH)
    np.testing.assert_array_equal(arbiter.merge([]), START_ARM_QPOS)  # nothing posted: hold
    for arms in ("left", "base"):
        with pytest.raises(ValueError, match=rf"arms='{arms}', which this robot does not have; it takes \['right'"):
            arbiter.merge([Command(arms, one_arm_action(REACH), f"root/{arms}")])
    alone = restrict_to_arms(one_arm_action(REACH), "right", one_arm_action(START_ARM_QPOS), ONE_ARM)
    np.testing.assert_array_equal(alone.qpos, REACH)
    with pytest.raises(ValueError, match="the robot reports"):
        Arbiter(ONE_ARM).reset(np.zeros(14))


def test_the_safety_filter_works_on_the_seven_entry_layout() -> None:
    f = SafetyFilter(ONE_ARM)
    f.reset(START_ARM_QPOS)
    wild = START_ARM_QPOS + np.array([2.0, 0.0, 0.0, 0.0, 0.0, 0.0, -3.0])
    out = f(one_arm_action(wild))
    assert out.qpos.shape == (7,) and out.base_vel.shape == (0,)
    assert out.qpos[0] == pytest.approx(START_ARM_QPOS[0] + DEFAULT_MAX_JOINT_STEP)
    assert out.qpos[6] == pytest.approx(1.0 - DEFAULT_MAX_GRIPPER_STEP)
    for _ in range(10):
        out = f(one_arm_action(wild))
    assert out.qpos[6] == 0.0  # the gripper stops at closed
    assert out.qpos[1] == START_ARM_QPOS[1] and f.clamped_steps == 11
    with pytest.raises(ActionError, match="non-finite"):
        f.filter_vector(np.full(7, np.nan))
    with pytest.raises(ActionError, match="7 joint targets and 0 base entries"):
        f(Action(qpos=np.zeros(14)))


# -- a tree on a one-arm robot -------------------------------------------------------------------


def near(target: np.ndarray, tol: float = 0.01) -> object:
    return lambda obs: bool(np.max(np.abs(obs.qpos - target)) < tol)


def one_arm_library() -> SkillLibrary:
    closed = REACH.copy()
    closed[6] = 0.0
    squeeze = REACH.copy()
    squeeze[6] = -0.5  # past closed: the safety filter keeps the gripper at 0

    def reach(obs: Observation) -> Action:
        return one_arm_action(REACH)  # one big jump: the safety filter spreads it over steps

    def close(obs: Observation) -> Action:
        return one_arm_action(squeeze)

    return SkillLibrary(
        [
            make_skill("reach", act=reach, done=near(REACH), arms="right", timeout_s=5.0),
            make_skill("close_gripper", act=close, done=near(closed), arms="both", timeout_s=5.0),
            make_skill("wave_left", act=reach, arms="left", timeout_s=5.0),
        ]
    )


def test_a_tree_runs_to_success_on_a_one_arm_robot() -> None:
    robot = FakeRobot(ONE_ARM)
    result = Executive(robot, one_arm_library()).run(sequence(skill("reach"), skill("close_gripper")))
    assert result.status == "SUCCESS", result.reason
    assert [(s.skill, s.status) for s in result.subtasks] == [("reach", "SUCCESS"), ("close_gripper", "SUCCESS")]
    assert robot.actions and all(a.qpos.shape == (7,) and a.base_vel.shape == (0,) for a in robot.actions)
    sent = np.array([START_ARM_QPOS] + [a.qpos for a in robot.actions])
    steps = np.abs(np.diff(sent, axis=0))
    assert steps[:, :6].max() <= DEFAULT_MAX_JOINT_STEP + 1e-12 and steps[:, 6].max() <= DEFAULT_MAX_GRIPPER_STEP
    assert sent[:, 6].min() == 0.0 and result.safety_clamped_steps > 0
    assert robot.qpos[6] == pytest.approx(0.0) and robot.qpos[0] == pytest.approx(REACH[0])
    assert robot.stop_calls == 1


def test_a_skill_for_an_arm_the_robot_lacks_fails_with_the_reason() -> None:
    robot = FakeRobot(ONE_ARM)
    result = Executive(robot, one_arm_library()).run(skill("wave_left"))
    assert result.status == "FAILURE"
    assert "arms='left', which this robot does not have" in result.reason and robot.actions == []


def test_the_robomatch_fake_robot_is_unchanged() -> None:
    robot = FakeRobot()
    obs = robot.observe()
    assert obs.qpos.tolist() == np.tile(START_ARM_QPOS, 2).tolist()
    assert obs.ee_quat.shape == (2, 4) and obs.base_vel.shape == (2,)


# -- episodes, export and policy configs ---------------------------------------------------------


def record_one_arm(directory: Path, steps: int = 6) -> Path:
    robot = FakeRobot(ONE_ARM)
    with EpisodeWriter(directory, task="reach", spec=ONE_ARM) as w:
        for i in range(steps):
            obs = robot.observe()
            action = one_arm_action(obs.qpos + 0.01 * i)
            w.add(obs, action)
            robot.act(action)
            if i == 2:
                w.mark_subtask_end("reach")
        w.mark_subtask_end("close_gripper")
    return w.path


def test_episodes_record_and_read_the_robots_own_layout(tmp_path: Path) -> None:
    path = record_one_arm(tmp_path / "eps")
    with EpisodeReader(path) as r:
        assert r.meta["spec"] == ONE_ARM and r.layout == ONE_ARM
        assert r.qpos.shape == (6, 7) and r.action.shape == (6, 7) and r.base_action.shape == (6, 0)
        assert r.ee_quat.shape == (6, 1, 4) and r.base_vel.shape == (6, 0)
        a = r.action_at(3)
        assert a.qpos.shape == (7,) and a.base_vel.shape == (0,)
        assert r.observation(3).proprio().shape == (ONE_ARM.dims().state_dim(quat=True),)


def test_the_lerobot_export_names_the_robots_features(tmp_path: Path) -> None:
    record_one_arm(tmp_path / "eps")
    out = export_lerobot(tmp_path / "eps", tmp_path / "lerobot", robot_type="one_arm")
    features = json.loads((out / "meta" / "info.json").read_text())["features"]
    assert features["observation.state"]["names"] == list(ARM_JOINTS)
    assert features["action"]["names"] == list(ARM_JOINTS) and features["action"]["shape"] == [7]
    assert features["observation.ee_quat"]["names"] == ["right_qw", "right_qx", "right_qy", "right_qz"]
    assert "observation.base_vel" not in features and "observation.base_pose" not in features


def test_policy_configs_are_sized_by_the_spec() -> None:
    from skills.act.config import ACTConfig
    from skills.families import get_family
    from skills.learned_checker import CheckerConfig
    from skills.pvedp.config import PVEDPConfig

    assert (PVEDPConfig().state_dim, PVEDPConfig().action_dim) == (22, 16)  # RoboMatch: 14 + 2 x 4, 14 + 2
    assert (ACTConfig().state_dim, ACTConfig().action_dim) == (14, 16)
    dims = ONE_ARM.dims()
    pvedp = get_family("pvedp").function("configure")("tiny", {"robot": dims})
    act = get_family("act").function("configure")("tiny", {"robot": dims, "quat": True})
    assert (pvedp.state_dim, pvedp.action_dim) == (11, 7) and (act.state_dim, act.action_dim) == (11, 7)
    assert CheckerConfig(robot=dims).robot.state_dim(quat=False) == 7
    saved = PVEDPConfig.model_validate(pvedp.model_dump(mode="json"))
    assert saved.robot == dims
    old = pvedp.model_dump(mode="json")
    del old["robot"]  # a config written before layouts: the RoboMatch robot
    assert PVEDPConfig.model_validate(old).robot == RobotDims()


def test_an_observation_at_rest_takes_its_shapes_from_the_spec() -> None:
    obs = Observation.at_rest(START_ARM_QPOS, ONE_ARM, t=0.5)
    assert obs.qpos.shape == obs.qvel.shape == obs.effort.shape == (7,)
    assert obs.ee_quat.tolist() == [[1.0, 0.0, 0.0, 0.0]] and obs.ee_gyro.shape == (1, 3)
    assert obs.base_vel.shape == (0,) and obs.t == 0.5 and obs.images == {}
    assert Observation.at_rest(np.zeros(14)).ee_quat.shape == (2, 4)  # default: RoboMatch
    with pytest.raises(ValueError, match="this robot has 7 joints"):
        Observation.at_rest(np.zeros(14), ONE_ARM)
