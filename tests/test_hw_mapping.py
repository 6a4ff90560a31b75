"""Teleoperation mapping numbers: gripper constants, leader->follower, pedal shaping and safety."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from hardware.teleop.mapping import (
    JointMapping,
    PedalAxis,
    PedalConfig,
    PedalMapping,
    follower_finger_normalised,
    follower_finger_position,
    follower_gripper_joint,
    follower_gripper_normalised,
    leader_gripper_normalised,
    leader_to_follower_gripper_joint,
    pitch_from_quat,
)


def test_gripper_constants_map_open_to_open_and_closed_to_closed() -> None:
    assert leader_gripper_normalised(0.3083) == pytest.approx(1.0)
    assert leader_gripper_normalised(-0.6842) == pytest.approx(0.0)
    assert leader_to_follower_gripper_joint(0.3083) == pytest.approx(1.4910)
    assert leader_to_follower_gripper_joint(-0.6842) == pytest.approx(-0.6213)
    # halfway on the leader is halfway on the follower
    assert leader_to_follower_gripper_joint((0.3083 - 0.6842) / 2) == pytest.approx((1.4910 - 0.6213) / 2)
    assert follower_gripper_normalised(follower_gripper_joint(0.3)) == pytest.approx(0.3)
    assert follower_finger_position(1.0) == pytest.approx(0.058)
    assert follower_finger_position(0.0) == pytest.approx(0.01844)
    assert follower_finger_normalised(0.03822) == pytest.approx(0.5)


def test_joint_mapping_copies_arm_joints_and_converts_grippers() -> None:
    leader = np.array([[0.1, -0.9, 1.1, 0.0, -0.3, 0.2, 0.3083], [-0.1, -0.8, 1.0, 0.1, -0.2, 0.0, -0.6842]])
    m = JointMapping()
    q = m.to_follower(leader)
    np.testing.assert_allclose(q[:6], leader[0, :6])
    assert q[6] == pytest.approx(1.0) and q[13] == pytest.approx(0.0)
    np.testing.assert_allclose(m.to_leader(q), leader)
    squeezed = leader.copy()
    squeezed[0, 6] = -1.0  # past the closed stop
    assert m.to_follower(squeezed)[6] == 0.0
    assert JointMapping(clip_gripper=False).to_follower(squeezed)[6] < 0.0


def test_pedal_deadband_saturation_and_calibration() -> None:
    axis = PedalAxis(PedalConfig(deadband_deg=4, saturation_deg=18, max_output=0.5, tau_s=0.0, max_rate=100))
    axis.calibrate(math.radians(10.0))
    assert axis.target(math.radians(13.9)) == 0.0  # inside the deadband around the neutral pose
    assert axis.target(math.radians(10 + 11)) == pytest.approx(0.5 * 7 / 14)
    assert axis.target(math.radians(10 + 30)) == pytest.approx(0.5)  # saturated
    assert axis.target(math.radians(10 - 30)) == pytest.approx(-0.5)
    for v in (-0.5, -0.2, 0.0, 0.13, 0.5):
        assert axis.target(axis.pitch_for(v)) == pytest.approx(v)


def test_pedal_low_pass_slew_and_stale_zero() -> None:
    cfg = PedalConfig(deadband_deg=4, saturation_deg=18, max_output=0.5, tau_s=0.1, max_rate=1.0)
    axis = PedalAxis(cfg)
    full = math.radians(25)
    out = [axis.update(full, age_s=0.0, dt=0.02) for _ in range(100)]
    assert np.all(np.diff(out) <= 1.0 * 0.02 + 1e-12)  # never faster than the slew limit
    assert out[0] == pytest.approx(0.02)  # first step limited by slew (low-pass alone would give 0.083)
    assert out[-1] == pytest.approx(0.5, abs=1e-3)
    assert axis.update(full, age_s=0.25, dt=0.02) == 0.0  # stale IMU data: zero at once
    assert axis.update(None, age_s=0.0, dt=0.02) == 0.0


def test_pedal_mapping_zeroes_both_outputs_when_one_pedal_is_stale() -> None:
    m = PedalMapping.default()
    m.calibrate(0.0, 0.0)
    for _ in range(200):
        vw = m.update(math.radians(30), math.radians(-30), 0.0, 0.0, 0.02)
    assert vw[0] == pytest.approx(0.5, abs=1e-3) and vw[1] == pytest.approx(-1.0, abs=1e-3)
    np.testing.assert_array_equal(m.update(math.radians(30), math.radians(-30), 0.0, 0.5, 0.02), [0.0, 0.0])
    l_pitch, r_pitch = m.pitches_for(np.array([0.25, 0.5]))
    assert m.linear.target(l_pitch) == pytest.approx(0.25) and m.angular.target(r_pitch) == pytest.approx(0.5)


def test_pedal_config_refuses_saturation_inside_deadband() -> None:
    with pytest.raises(ValidationError, match="saturation_deg"):
        PedalConfig(deadband_deg=10, saturation_deg=5)


def test_pitch_from_quaternion() -> None:
    a = 0.3
    q = np.array([math.cos(a / 2), 0.0, math.sin(a / 2), 0.0])  # rotation about y
    assert pitch_from_quat(q) == pytest.approx(a)


def test_unfiltered_pedals_reproduce_the_asked_velocity_at_once() -> None:
    m = PedalMapping.unfiltered()
    m.calibrate(0.0, 0.0)
    for vw in ([0.3, -0.4], [0.0, 0.7], [-0.5, 0.0]):
        lp, rp = m.pitches_for(np.array(vw))
        np.testing.assert_allclose(m.update(lp, rp, 0.0, 0.0, 0.02), vw, atol=1e-9)
    assert PedalMapping.default().linear.config.tau_s > 0  # the real pedals stay filtered
