"""cube_push expert: the back of the fingers behind the cube, push it along +y into the slot.

The palm is turned by -90 deg about the vertical (palm facing -y, fingers down), so the backs of
the three fingers form a pusher facing +y; the index and ring fingers are abducted towards the
middle one to make it narrower (about 5 cm) than the slot (7 cm). The palm descends behind the
cube (at -y) with the fingertips near the table, pushes the cube along +y while steering from the
cube's initial x to the slot's centre line, into the slot, then backs out and lifts. The thumb
hangs behind the palm, away from the cube.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from envs.robot.constants import NUM_JOINTS
from envs.tasks import cube_push as task
from rgbs_jax.experts.script import Plan, Script, hand_pose, jitter_durations
from rgbs_jax.kinematics import site_positions

_FINGER_TIPS = ("index_tip", "middle_tip", "ring_tip")

PUSHER = hand_pose(
    index=(0.0, 0.45, 0.0, 0.0), middle=(0.0, 0.0, 0.0, 0.0), ring=(0.0, -0.45, 0.0, 0.0), thumb=(0.0, 0.0, -0.3, 0.0)
)
# Mean pushing speed [m per control step]; 0: a fixed push duration. The push lasts 70 steps plus
# its length over this speed. A slow push keeps the cube square to the pusher: on MuJoCo C, seeds
# 0-99, 95/100 succeed with the fixed duration (the cube yaws off a fast pusher, or stops short),
# 97/100 at 0.002, 98/100 at 0.0025.
PUSH_SPEED = 0.0025
TWIST = -math.pi / 2  # palm turned to face -y
FACE_Y = 0.021  # the pusher's front (the fingers' backs), +y of the palm centre once turned (m)
CLEAR = 0.015  # gap between the cube's -y face and the pusher before the push (m)
# Palm height [m]: fingertips ~1.3 cm above the table. The push should act below the cube's
# centre: with friction 1 a 5 cm cube tips over when pushed above half its width (2.5 cm).
PALM_Z = 0.19
# Where the pusher drives the cube centre (m); the back wall stops it at 0.135 and success needs
# > 0.12. Driving further (0.15, 0.165) made the compliant fingers ride onto the stopped cube and
# drag it back out: 16/20 and 2/20 successes against 20/20 at 0.14 (MuJoCo C, same seeds).
GOAL_Y = 0.140

_PHASES = (("above", 34), ("descend", 20), ("push", 70), ("back_off", 14), ("lift", 14), ("hold", 10))
PHASE_NAMES = tuple(p[0] for p in _PHASES)
_DUR = np.array([p[1] for p in _PHASES], np.float32)


def build_plan(rng, qpos, init) -> Plan:
    """Waypoints relative to the cube's initial centre; the push ends at the slot (world)."""
    del init
    k_dur, k_x, k_y = jax.random.split(rng, 3)
    pivot = qpos[task.CUBE_QPOS : task.CUBE_QPOS + 3].astype(jnp.float32)
    dx = jax.random.normal(k_x, ()) * 0.002
    goal_y = GOAL_Y + jax.random.uniform(k_y, (), minval=-0.004, maxval=0.004)
    behind = -(task.CUBE_HALF + CLEAR + FACE_Y)
    z_top, z_push = PALM_Z + 0.08 - pivot[2], PALM_Z - pivot[2]
    end = jnp.stack([dx, goal_y - task.CUBE_HALF - FACE_Y - pivot[1], z_push])
    back = end + jnp.asarray([0.0, -0.06, 0.0])
    rel = jnp.stack(
        [
            jnp.stack([dx, behind, z_top]),
            jnp.stack([dx, behind, z_push]),
            end,
            back,
            back.at[2].set(z_top),
            back.at[2].set(z_top),
        ]
    )
    n = len(_PHASES)
    dur = jitter_durations(k_dur, _DUR)
    # the push lasts in proportion to its length (the demo range spans 8 cm of start positions)
    if PUSH_SPEED > 0:
        dur = dur.at[2].add(jnp.round((end[1] - behind) / PUSH_SPEED).astype(jnp.int32))
    return Plan(
        pivot=pivot,
        rel=rel,
        arc=jnp.zeros(n, jnp.float32),
        twist=jnp.full((n,), TWIST, jnp.float32),
        hand=jnp.broadcast_to(jnp.asarray(PUSHER), (n, PUSHER.size)),
        dur=dur,
    )


TRACK_GAIN = 0.3  # per step, of the pusher's x error w.r.t. the cube's current x
_TRACKED = np.array([p[0] in ("descend", "push") for p in _PHASES])


def track(expert, es, qpos):
    """Keeps the pusher (mean of the three finger tips) on the cube's current centre line (x)."""
    tips = site_positions(expert.chain, qpos[:NUM_JOINTS].astype(jnp.float32), _FINGER_TIPS)
    err = qpos[task.CUBE_QPOS] - jnp.mean(tips[:, 0])
    on = jnp.asarray(_TRACKED)[es.phase]
    return es.plan.pivot.at[0].add(jnp.where(on, TRACK_GAIN * jnp.clip(err, -0.01, 0.01), 0.0))


# A small sag-correction cap: a large one winds up while the fingers press on the cube and
# the table, and the hand then rides onto the cube and tips it over.
SCRIPT = Script(build_plan=build_plan, phase_names=PHASE_NAMES, track=track, bias_limit=0.015)
