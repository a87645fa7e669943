"""pick_place: grasp a 5 cm cube, lift it and drop it into the target bin.

Paper App. A.1: 53 demonstrations; the cube's initial position is uniform in a 12 x 12 cm square;
evaluation on 121 initial states covering a 16 x 16 cm square (in- and out-of-distribution).
Here the 121 states are an 11 x 11 grid over the 16 x 16 cm square.
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.robot.constants import NUM_JOINTS, XML_DIR
from envs.tasks.base import TaskSpec, centred, grid, set_free_joint_xy

CENTRE = (0.45, -0.04)
BIN_CENTRE = (0.45, 0.26)
BIN_HALF = 0.07  # inner half-width of the bin floor (m)
CUBE_HALF = 0.025
CUBE_QPOS = NUM_JOINTS  # the cube's free joint follows the 22 robot joints in qpos


def place(qpos, mocap_pos, init):
    return set_free_joint_xy(qpos, CUBE_QPOS, init, CUBE_HALF), mocap_pos


def success(qpos, xpos):
    """The cube rests inside the bin: centre within the bin floor (less half a cube), low."""
    del xpos
    p = qpos[CUBE_QPOS : CUBE_QPOS + 3]
    inside = (jnp.abs(p[0] - BIN_CENTRE[0]) < BIN_HALF - 0.5 * CUBE_HALF) & (
        jnp.abs(p[1] - BIN_CENTRE[1]) < BIN_HALF - 0.5 * CUBE_HALF
    )
    return inside & (p[2] < 0.045)


_demo = centred(CENTRE, (0.12, 0.12))
_eval = centred(CENTRE, (0.16, 0.16))

TASK = TaskSpec(
    name="pick_place",
    xml=XML_DIR / "pick_place.xml",
    # 20 s at 20 Hz: the touch expert's corrections (paper: 381 frames per demonstration on
    # average); 300 before issue 33.
    episode_steps=400,
    num_demos=53,
    demo_low=_demo[0],
    demo_high=_demo[1],
    eval_states=grid(_eval[0], _eval[1], 11, 11),
    focus_point=(0.45, -0.04, 0.04),
    object_body="cube",
    contacts_per_world=64,
    place=place,
    success=success,
    description="grasp a cube, lift it and drop it into the target bin",
)
