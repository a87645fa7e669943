"""cube_push expert: fingers down behind the cube, push it along +y into the slot.

At the home orientation the three fingers hang in a row along world y (index at -y, ring at +y),
so the side of the ring finger is a pusher facing +y. The palm descends behind the cube (at -y)
with the fingertips near the table, pushes the cube along +y, steering the fingers' x from the
cube's initial x to the slot's centre line, into the slot, then backs out and lifts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.tasks import cube_push as task
from rgbs_jax.experts.script import Plan, Script, hand_pose, jitter_durations

FLAT = hand_pose(thumb=(0, 0, -0.3, 0))  # straight fingers; thumb opened away from the fingers
FINGER_X = -0.013  # fingers' x relative to the palm centre (m)
RING_Y = 0.036  # ring finger's y relative to the palm centre (m)
CLEAR = 0.016  # gap between the cube's -y face and the ring finger's centre at the start (m)
PALM_Z = 0.19  # palm height [m] (fingertips ~1.3 cm above the table)
GOAL_Y = 0.142  # cube centre at the end of the push (slot entrance 0.09, back wall 0.16)

_BEHIND = -(task.CUBE_HALF + CLEAR + RING_Y)  # palm y relative to the cube centre, before the push
# name, duration [steps]
_PHASES = (("above", 30), ("descend", 20), ("push", 72), ("back_off", 14), ("lift", 14),
           ("hold", 10))
PHASE_NAMES = tuple(p[0] for p in _PHASES)
_DUR = np.array([p[1] for p in _PHASES], np.float32)


def build_plan(rng, qpos, init) -> Plan:
    """Waypoints relative to the cube's initial centre; the push ends at the slot (world)."""
    del init
    k_dur, k_x, k_y = jax.random.split(rng, 3)
    pivot = qpos[task.CUBE_QPOS:task.CUBE_QPOS + 3].astype(jnp.float32)
    dx = jax.random.normal(k_x, ()) * 0.002
    goal_y = GOAL_Y + jax.random.uniform(k_y, (), minval=-0.004, maxval=0.004)
    px = -FINGER_X + dx  # fingers on the cube's centre line
    z_top, z_push = PALM_Z + 0.08 - pivot[2], PALM_Z - pivot[2]
    end = jnp.stack([task.SLOT_X - FINGER_X - pivot[0],
                     goal_y - task.CUBE_HALF - CLEAR + 0.006 - RING_Y - pivot[1], z_push])
    back = end + jnp.asarray([0.0, -0.05, 0.0])
    rel = jnp.stack([
        jnp.stack([px, _BEHIND, z_top]),
        jnp.stack([px, _BEHIND, z_push]),
        end,
        back,
        back.at[2].set(z_top),
        back.at[2].set(z_top),
    ])
    n = len(_PHASES)
    return Plan(pivot=pivot, rel=rel, yaw=jnp.zeros(n, jnp.float32),
                hand=jnp.broadcast_to(jnp.asarray(FLAT), (n, FLAT.size)),
                dur=jitter_durations(k_dur, _DUR))


SCRIPT = Script(build_plan=build_plan, phase_names=PHASE_NAMES)
