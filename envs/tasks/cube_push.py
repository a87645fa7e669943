"""cube_push: push a 5 cm cube along +y into a U-shaped slot.

Paper App. A.1: 32 demonstrations; the cube is initialised uniformly within a 2 x 8 cm area;
evaluation on 60 initial configurations uniformly sampled from a 2 x 16 cm area. Here the 2 cm
side is across the push (x) and the 8 / 16 cm side along it (y), so the push distance varies; the
60 evaluation states are a fixed seeded uniform sample.
"""

from __future__ import annotations

import jax.numpy as jnp

from envs.robot.constants import NUM_JOINTS, XML_DIR
from envs.tasks.base import TaskSpec, centred, seeded_uniform, set_free_joint_xy

SLOT_X = 0.45
SLOT_ENTRANCE_Y = 0.09  # the slot's open side (m); its back wall's inner face is at y = 0.16
CUBE_HALF = 0.025
CUBE_QPOS = NUM_JOINTS


def place(qpos, mocap_pos, init):
    return set_free_joint_xy(qpos, CUBE_QPOS, init, CUBE_HALF), mocap_pos


def success(qpos, xpos):
    """The cube is inside the slot: at least 80 % of its depth past the entrance, on the table."""
    del xpos
    p = qpos[CUBE_QPOS : CUBE_QPOS + 3]
    return (p[1] > SLOT_ENTRANCE_Y + 0.6 * CUBE_HALF * 2) & (jnp.abs(p[0] - SLOT_X) < 0.03) & (p[2] < 0.04)


_demo = centred((0.45, -0.06), (0.02, 0.08))
_eval = centred((0.45, -0.06), (0.02, 0.16))

TASK = TaskSpec(
    name="cube_push",
    xml=XML_DIR / "cube_push.xml",
    episode_steps=300,
    num_demos=32,
    demo_low=_demo[0],
    demo_high=_demo[1],
    eval_states=seeded_uniform(_eval[0], _eval[1], 60, seed=2),
    focus_point=(0.45, 0.02, 0.04),
    object_body="cube",
    contacts_per_world=64,
    place=place,
    success=success,
    description="push a cube into a target slot",
)
