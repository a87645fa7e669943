"""Joint conventions: xArm degrees/radians, LEAP motor order and zero at pi, both ways."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.robot import constants as rc
from rgbs_jax.runtime import conventions as conv


def test_leap_mapping_by_name():
    # LEAP hardware: per finger [rot, mcp, pip, dip], thumb [cmc, axl, mcp, ipl]; real = sim + pi.
    q = np.arange(22, dtype=np.float64) * 0.01
    _, hand = conv.sim_to_robot(q, "rad")
    sim = dict(zip(rc.JOINT_NAMES, q))
    want = [sim[f"{f}_{j}"] + math.pi for f in ("index", "middle", "ring") for j in ("rot", "mcp", "pip", "dip")]
    want += [sim[f"thumb_{j}"] + math.pi for j in ("cmc", "axl", "mcp", "ipl")]
    np.testing.assert_array_equal(hand, np.asarray(want))
    assert conv.LEAP_MOTOR_NAMES[0] == "index_rot" and conv.LEAP_MOTOR_NAMES[12] == "thumb_cmc"


def test_flat_hand_reads_pi_and_zero_arm_reads_zero():
    arm, hand = conv.sim_to_robot(np.zeros(22), "deg")
    np.testing.assert_array_equal(arm, np.zeros(6))
    np.testing.assert_array_equal(hand, np.full(16, math.pi))
    np.testing.assert_array_equal(conv.robot_to_sim(arm, hand, "deg"), np.zeros(22))


@pytest.mark.parametrize("unit", ["deg", "rad"])
def test_round_trip_both_ways(unit):
    rs = np.random.default_rng(0)
    q = rs.uniform(-2.0, 2.0, (5, 22))
    arm, hand = conv.sim_to_robot(q, unit)
    np.testing.assert_allclose(conv.robot_to_sim(arm, hand, unit), q, rtol=0, atol=1e-14)
    # and from the robot side
    arm_r = rs.uniform(-180, 180, (5, 6)) if unit == "deg" else rs.uniform(-3, 3, (5, 6))
    hand_r = rs.uniform(0.0, 2 * math.pi, (5, 16))
    a2, h2 = conv.sim_to_robot(conv.robot_to_sim(arm_r, hand_r, unit), unit)
    np.testing.assert_allclose(a2, arm_r, rtol=0, atol=1e-12)
    np.testing.assert_allclose(h2, hand_r, rtol=0, atol=1e-14)


def test_degrees_are_degrees():
    q = np.zeros(22)
    q[:6] = [math.pi / 2, -math.pi / 4, 0.0, math.pi, 0.1, -0.1]
    arm, _ = conv.sim_to_robot(q, "deg")
    np.testing.assert_allclose(arm, [90.0, -45.0, 0.0, 180.0, math.degrees(0.1), math.degrees(-0.1)])


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="arm_unit"):
        conv.robot_to_sim(np.zeros(6), np.zeros(16), "grad")
    with pytest.raises(ValueError, match=r"hand must have shape \(\.\.\., 16\)"):
        conv.leap_to_sim(np.zeros(15))
    bad = np.full(16, math.pi)
    bad[3] = np.nan
    with pytest.raises(ValueError, match=r"hand has a non-finite value nan at index \[3\]"):
        conv.leap_to_sim(bad)
    with pytest.raises(TypeError, match="arm"):
        conv.arm_to_sim(["a"] * 6)
