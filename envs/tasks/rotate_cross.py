"""rotate_cross: turn a valve-like cross about its vertical hinge by at least 60 degrees.

Paper App. A.1: 25 demonstrations; the cross is initialised uniformly within a 10 x 10 cm area;
evaluation on 50 initial configurations uniformly sampled from a 12 x 12 cm area (a fixed seeded
sample here). The valve's base is a mocap body: `place` moves it per world.
"""

from __future__ import annotations

import math

from envs.robot.constants import NUM_JOINTS, XML_DIR
from envs.tasks.base import TaskSpec, centred, seeded_uniform

HINGE_QPOS = NUM_JOINTS  # the cross hinge follows the 22 robot joints in qpos
SUCCESS_ANGLE = math.radians(60.0)  # counter-clockwise seen from above


def place(qpos, mocap_pos, init):
    return qpos, mocap_pos.at[0, :2].set(init[:2].astype(mocap_pos.dtype))


def success(qpos, xpos):
    del xpos
    return qpos[HINGE_QPOS] > SUCCESS_ANGLE


_demo = centred((0.45, 0.0), (0.10, 0.10))
_eval = centred((0.45, 0.0), (0.12, 0.12))

TASK = TaskSpec(
    name="rotate_cross",
    xml=XML_DIR / "rotate_cross.xml",
    episode_steps=300,
    num_demos=25,
    demo_low=_demo[0],
    demo_high=_demo[1],
    eval_states=seeded_uniform(_eval[0], _eval[1], 50, seed=3),
    focus_point=(0.45, 0.0, 0.08),
    object_body="cross",
    contacts_per_world=64,
    place=place,
    success=success,
    description="rotate a valve-like cross through sustained contact",
)
