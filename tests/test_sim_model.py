"""The RoboMatch MJCF matches FACTS.md: chain, ranges, masses, friction, gains, pads, sensors, cameras."""

from __future__ import annotations

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from hardware.interface import JOINT_NAMES  # noqa: E402
from hardware.sim import model as rm  # noqa: E402

# FACTS.md, ViperX-300 chain: body, pos in parent, joint, axis, range, mass.
CHAIN = [
    ("shoulder_link", (0, 0, 0.079), "waist", (0, 0, 1), (-3.14158, 3.14158), 0.7986),
    ("upper_arm_link", (0, 0, 0.04805), "shoulder", (0, 1, 0), (-1.85005, 1.25664), 0.7926),
    ("upper_forearm_link", (0.05955, 0, 0.3), "elbow", (0, 1, 0), (-1.76278, 1.6057), 0.3222),
    ("lower_forearm_link", (0.2, 0, 0), "forearm_roll", (1, 0, 0), (-3.14158, 3.14158), 0.4148),
    ("wrist_link", (0.1, 0, 0), "wrist_angle", (0, 1, 0), (-1.8675, 2.23402), 0.1154),
    ("gripper_link", (0.069744, 0, 0), "wrist_rotate", (1, 0, 0), (-3.14158, 3.14158), 0.2517),
    ("left_finger_link", (0.0687, 0, 0), "left_finger", (0, 1, 0), (0.021, 0.057), 0.0348),
    ("right_finger_link", (0.0687, 0, 0), "right_finger", (0, 1, 0), (-0.057, -0.021), 0.0348),
]
FRICTIONLOSS = {"waist": 50, "shoulder": 60, "elbow": 60, "forearm_roll": 30, "wrist_angle": 30, "wrist_rotate": 30}
KP = {"waist": 800, "shoulder": 1600, "elbow": 800, "forearm_roll": 10, "wrist_angle": 50, "wrist_rotate": 20}
FORCE = {"waist": 150, "shoulder": 300, "elbow": 100, "forearm_roll": 100}


@pytest.fixture(scope="module")
def model() -> object:
    return rm.build_model()


def test_compiles_with_radians_and_timestep(model: object) -> None:
    assert model.opt.timestep == pytest.approx(0.002)
    assert '<compiler angle="radian"' in rm.build_mjcf()
    # 3 base dofs + 2 x (6 arm joints + 2 finger slides)
    assert model.nq == 19 and model.nu == 16


@pytest.mark.parametrize("side", ["left", "right"])
def test_chain_matches_facts(model: object, side: str) -> None:
    parent = f"{side}_base_link"
    for body, pos, joint, axis, rng, mass in CHAIN:
        b = model.body(f"{side}_{body}")
        expected_parent = f"{side}_gripper_link" if "finger" in body else parent
        assert model.body(int(b.parentid[0])).name == expected_parent, body
        np.testing.assert_allclose(b.pos, pos, atol=1e-9, err_msg=body)
        assert b.mass[0] == pytest.approx(mass), body
        j = model.joint(f"{side}_{joint}")
        assert int(j.bodyid[0]) == b.id
        np.testing.assert_allclose(j.axis, axis, atol=1e-12, err_msg=joint)
        np.testing.assert_allclose(j.range, rng, atol=1e-9, err_msg=joint)
        assert bool(model.jnt_limited[j.id])
        expected_type = mujoco.mjtJoint.mjJNT_SLIDE if "finger" in joint else mujoco.mjtJoint.mjJNT_HINGE
        assert model.jnt_type[j.id] == expected_type
        assert j.frictionloss[0] == pytest.approx(FRICTIONLOSS.get(joint, 30)), joint
        parent = f"{side}_{body}" if "finger" not in body else parent


@pytest.mark.parametrize("side", ["left", "right"])
def test_actuators_are_position_servos_with_facts_gains(model: object, side: str) -> None:
    for _, _, joint, _, rng, _ in CHAIN:
        a = model.actuator(f"{side}_{joint}")
        kp = KP.get(joint, 200)
        assert a.gainprm[0] == pytest.approx(kp), joint
        assert a.biasprm[1] == pytest.approx(-kp), joint
        np.testing.assert_allclose(a.ctrlrange, rng, atol=1e-9)
        assert model.joint(int(a.trnid[0])).name == f"{side}_{joint}"
        if joint in FORCE:
            assert bool(model.actuator_forcelimited[a.id])
            np.testing.assert_allclose(a.forcerange, (-FORCE[joint], FORCE[joint]))


def test_finger_pads_contact_parameters(model: object) -> None:
    for side in rm.SIDES:
        for finger in ("left_finger_link", "right_finger_link"):
            g = model.geom(f"{side}_{finger}_pad")
            np.testing.assert_allclose(g.friction, (1, 0.005, 0.0001))
            assert int(g.condim[0]) == 4
            np.testing.assert_allclose(g.solref, (0.01, 1))
            assert g.solimp[1] == pytest.approx(1) and g.solimp[2] == pytest.approx(0.01)


def test_pads_close_below_and_open_above_a_4cm_cube(model: object) -> None:
    """Pad gap at the slide limits: a 4 cm cube fits when open and is squeezed when closed."""
    data = mujoco.MjData(model)
    gaps = []
    for q in (rm.FINGER_CLOSED, rm.FINGER_OPEN):
        data.joint("right_left_finger").qpos = q
        data.joint("right_right_finger").qpos = -q
        mujoco.mj_kinematics(model, data)
        a = data.geom("right_left_finger_link_pad")
        b = data.geom("right_right_finger_link_pad")
        half = model.geom("right_left_finger_link_pad").size[1]
        gaps.append(float(np.linalg.norm(a.xpos - b.xpos)) - 2 * half)
    assert gaps[0] < 0.01 and gaps[1] > 0.06


def test_sensors_cameras_and_sites(model: object) -> None:
    for side in rm.SIDES:
        for kind, typ in (("quat", "mjSENS_FRAMEQUAT"), ("gyro", "mjSENS_GYRO"), ("acc", "mjSENS_ACCELEROMETER")):
            s = model.sensor(f"{side}_imu_{kind}")
            assert s.type[0] == getattr(mujoco.mjtSensor, typ)
        site = model.site(f"{side}_imu")
        assert model.body(int(site.bodyid[0])).name == f"{side}_gripper_link"
        cam = model.camera(f"cam_{side}_wrist")
        assert model.body(int(cam.bodyid[0])).name == f"{side}_gripper_link"
    assert model.body(int(model.camera("cam_high").bodyid[0])).name == "base"


def test_arms_face_forward_600mm_apart_at_table_height(model: object) -> None:
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    left, right = data.body("left_base_link").xpos, data.body("right_base_link").xpos
    assert left[1] - right[1] == pytest.approx(0.6)
    assert left[2] == pytest.approx(rm.TABLE_HEIGHT) and right[2] == pytest.approx(rm.TABLE_HEIGHT)
    # waist at zero points the arm along +x (forward): the gripper lies ahead of the mount.
    assert data.body("left_gripper_link").xpos[0] > left[0] + 0.3


def test_gripper_mapping_is_one_invertible_function() -> None:
    assert float(rm.gripper_to_finger(0.0)) == pytest.approx(0.021)
    assert float(rm.gripper_to_finger(1.0)) == pytest.approx(0.057)
    assert float(rm.gripper_to_finger(2.0)) == pytest.approx(0.057)  # clipped to the slide range
    g = np.linspace(0, 1, 7)
    np.testing.assert_allclose(rm.finger_to_gripper(rm.gripper_to_finger(g)), g)


def test_aloha_layout_mapping_keeps_lateral_offsets() -> None:
    centre = rm.aloha_to_base(0.0, 0.5)
    assert centre[0] == pytest.approx(rm.ARM_MOUNT_X + rm.ALOHA_REACH) and centre[1] == pytest.approx(0)
    right_side = rm.aloha_to_base(0.2, 0.6)
    assert right_side[1] == pytest.approx(-0.2)  # ALOHA +x is the right arm's side
    assert right_side[0] - centre[0] == pytest.approx(0.1)
    assert right_side[2] == pytest.approx(rm.TABLE_HEIGHT)


def test_joint_order_matches_interface() -> None:
    names = [f"{s}_{j}" for s in rm.SIDES for j in (*rm.ARM_JOINT_NAMES, "gripper")]
    assert tuple(names) == JOINT_NAMES
