"""Joint conventions of the real robot (xArm6 + LEAP hand) vs the simulated model.

The policy (and the simulator, and the dataset) see the 22 joints in
`envs.robot.constants.JOINT_NAMES` order, in radians, with the hand at zero when flat:

    sim q = [joint1..joint6,                                  # arm (rad)
             index  [mcp, rot, pip, dip], middle [...], ring [...],
             thumb  [cmc, axl, mcp, ipl]]                     # hand (rad, flat = 0)

The real robot reports (and is commanded in):

* arm: the xArm SDK's six joint angles, degrees by default (`arm_unit="deg"`) or radians
  (`arm_unit="rad"`, `is_radian=True` in the SDK); same joint order, same zero.
* hand: the 16 LEAP motor positions (Dynamixel, radians) with the flat hand at pi
  (`real = sim + pi`, exactly, for every motor) in motor order: per finger
  [rot, mcp, pip, dip] (motor 0 of a finger is the MCP side/abduction joint, motor 1 the MCP
  flexion), i.e. the first two sim entries of each finger swapped; thumb motors 12..15 are
  [cmc, axl, mcp, ipl], the sim order unchanged (LEAP URDF joints 12, 13, 14, 15 are the thumb's
  palm rotation, axial rotation, MCP and IP joints; mujoco_menagerie maps them the same way).

Every function is an exact permutation plus (for the hand) a constant offset, computed in
float64; `robot_to_sim(*sim_to_robot(q))` returns q to float64 rounding.
"""

from __future__ import annotations

import math

import numpy as np

ARM_UNITS = ("deg", "rad")
NUM_ARM = 6
NUM_HAND = 16
NUM_JOINTS = NUM_ARM + NUM_HAND
HAND_ZERO_OFFSET = math.pi  # LEAP: real = sim + pi

# LEAP_FROM_SIM[k] = index in the 16 sim hand joints of LEAP motor k.
LEAP_FROM_SIM = np.array([1, 0, 2, 3, 5, 4, 6, 7, 9, 8, 10, 11, 12, 13, 14, 15], np.int64)
# SIM_FROM_LEAP[i] = LEAP motor of sim hand joint i (the permutation is its own inverse).
SIM_FROM_LEAP = np.argsort(LEAP_FROM_SIM)
LEAP_MOTOR_NAMES = tuple(f"{f}_{j}" for f in ("index", "middle", "ring") for j in ("rot", "mcp", "pip", "dip")) + tuple(
    f"thumb_{j}" for j in ("cmc", "axl", "mcp", "ipl")
)


def check_arm_unit(arm_unit: str) -> str:
    if arm_unit not in ARM_UNITS:
        raise ValueError(f"arm_unit must be one of {ARM_UNITS}, got arm_unit={arm_unit!r}")
    return arm_unit


def _as_vector(name: str, x, n: int) -> np.ndarray:
    """(..., n) float64 array, refusing wrong trailing size, non-numeric dtypes and non-finite values."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a numeric array of shape (..., {n}), got {x!r}") from None
    if arr.ndim == 0 or arr.shape[-1] != n:
        raise ValueError(f"{name} must have shape (..., {n}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise ValueError(f"{name} has a non-finite value {arr[tuple(bad)]} at index {bad}")
    return arr


def arm_to_sim(arm, arm_unit: str = "deg") -> np.ndarray:
    """xArm joint readings (..., 6) in `arm_unit` -> (..., 6) radians."""
    arm = _as_vector("arm", arm, NUM_ARM)
    return np.deg2rad(arm) if check_arm_unit(arm_unit) == "deg" else arm


def arm_from_sim(q_arm, arm_unit: str = "deg") -> np.ndarray:
    """(..., 6) radians -> xArm joint commands (..., 6) in `arm_unit`."""
    q_arm = _as_vector("q_arm", q_arm, NUM_ARM)
    return np.rad2deg(q_arm) if check_arm_unit(arm_unit) == "deg" else q_arm


def leap_to_sim(hand) -> np.ndarray:
    """LEAP motor positions (..., 16) (rad, motor order, flat = pi) -> sim hand joints (..., 16)."""
    hand = _as_vector("hand", hand, NUM_HAND)
    return hand[..., SIM_FROM_LEAP] - HAND_ZERO_OFFSET


def leap_from_sim(q_hand) -> np.ndarray:
    """Sim hand joints (..., 16) (rad, JOINT_NAMES order, flat = 0) -> LEAP motor positions (..., 16)."""
    q_hand = _as_vector("q_hand", q_hand, NUM_HAND)
    return q_hand[..., LEAP_FROM_SIM] + HAND_ZERO_OFFSET


def robot_to_sim(arm, hand, arm_unit: str = "deg") -> np.ndarray:
    """Real readings -> sim q (..., 22) rad: arm (..., 6) in `arm_unit`, hand (..., 16) LEAP."""
    return np.concatenate([arm_to_sim(arm, arm_unit), leap_to_sim(hand)], axis=-1)


def sim_to_robot(q, arm_unit: str = "deg") -> tuple[np.ndarray, np.ndarray]:
    """Sim q (..., 22) rad -> (arm (..., 6) in `arm_unit`, hand (..., 16) LEAP motor positions)."""
    q = _as_vector("q", q, NUM_JOINTS)
    return arm_from_sim(q[..., :NUM_ARM], arm_unit), leap_from_sim(q[..., NUM_ARM:])
