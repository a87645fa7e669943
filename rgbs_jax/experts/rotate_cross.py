"""rotate_cross expert: fingers down beside a bar, sweep the palm on an arc about the hinge.

At the home orientation the fingers hang in a row along world y; placed on the +x side of the bar
that points along +y (the bar at hinge angle + 90 deg), they form a paddle parallel to it. The
palm then sweeps counter-clockwise on an arc about the hinge axis, its yaw turning with the arc so
the paddle stays along the bar, pushing the cross round. If the cross has not passed the success
angle after the sweep, the expert lifts, swings back above the bar now at hinge + 90 deg, and
sweeps again (a retry; the yaw offset is the cross's current angle).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from envs.tasks import rotate_cross as task
from rgbs_jax.experts.script import Plan, Script, hand_pose, jitter_durations

HUB_Z = 0.075
PADDLE = hand_pose(thumb=(0, 0, -0.3, 0))  # straight fingers, thumb opened away
BESIDE = 0.035  # palm centre's offset from the bar axis (m): fingers 2.2 cm from it (+x side)
ALONG = 0.05  # palm centre (= middle finger) along the bar from the hinge (m)
PALM_Z = 0.245  # palm height [m] (fingertips ~7 cm, the bar's height)
LIFT = 0.07  # lift above PALM_Z between sweeps (m)
SWEEP = math.radians(80.0)

_PHASES = (("above", 30), ("descend", 18), ("sweep", 50), ("lift", 12), ("retreat", 14),
           ("hold", 10))
PHASE_NAMES = tuple(p[0] for p in _PHASES)
_DUR = np.array([p[1] for p in _PHASES], np.float32)


def build_plan(rng, qpos, init) -> Plan:
    """Waypoints in the hinge frame (pivot = hub centre), rotated by yaw about the hinge."""
    del qpos
    k_dur, k_sw, k_al = jax.random.split(rng, 3)
    pivot = jnp.concatenate([init.astype(jnp.float32), jnp.asarray([HUB_Z], jnp.float32)])
    along = ALONG + jax.random.uniform(k_al, (), minval=-0.005, maxval=0.005)
    sweep = SWEEP + jax.random.uniform(k_sw, (), minval=-0.08, maxval=0.08)
    z_low, z_high = PALM_Z - HUB_Z, PALM_Z + LIFT - HUB_Z
    low = jnp.stack([jnp.asarray(BESIDE), along, z_low])
    high = low.at[2].set(z_high)
    rel = jnp.stack([high, low, low, high, high + jnp.asarray([0.0, 0.0, 0.03]),
                     high + jnp.asarray([0.0, 0.0, 0.03])])
    yaw = jnp.stack([0.0, 0.0, sweep, sweep, sweep, sweep]).astype(jnp.float32)
    n = len(_PHASES)
    return Plan(pivot=pivot, rel=rel, arc=yaw, twist=jnp.zeros(n, jnp.float32),
                hand=jnp.broadcast_to(jnp.asarray(PADDLE), (n, PADDLE.size)),
                dur=jitter_durations(k_dur, _DUR))


def retry_offset(qpos):
    """The next sweep starts beside the bar now at hinge + 90 deg."""
    return qpos[task.HINGE_QPOS].astype(jnp.float32)


SCRIPT = Script(build_plan=build_plan, phase_names=PHASE_NAMES, retry_phase=3, retry_to=0,
                retry_offset=retry_offset, max_retries=2)
