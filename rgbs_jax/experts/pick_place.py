"""pick_place expert: pinch the cube between the finger pads and the thumb, lift, drop in the bin.

With the palm at its home orientation (palm facing +x, fingers down) the three fingers flex towards
+x and the thumb, mounted in front of the palm, flexes towards -x: the cube is pinched between the
finger pads (on its -x face) and the thumb pad (+x face). Waypoints are relative to the cube's
initial centre (the pivot); the bin waypoints are the bin centre minus the pivot.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.tasks import pick_place as task
from rgbs_jax.experts.script import Plan, Script, hand_pose, jitter_durations

OPEN = hand_pose(index=(-0.25, 0, 0, 0), middle=(-0.25, 0, 0, 0), ring=(-0.25, 0, 0, 0),
                 thumb=(0, 0, -0.3, 0))
# A gentle squeeze (~7 N per finger): a harder one (finger mcp 0.5, thumb mcp 0.6) makes the
# compliant thumb slide sideways and spin the cube out. The thumb's distal joint is curled (ipl
# 1.1) so its pad meets the cube's +x face at mid-height instead of its top edge.
CLOSED = hand_pose(index=(0.35, 0.22, 0.3, 0), middle=(0.35, 0, 0.3, 0), ring=(0.35, -0.22, 0.3, 0),
                   thumb=(0, 0, 0.3, 1.1))
# Palm behind the cube centre (m): the finger pads and the thumb pad close symmetrically on it.
PALM_X = -0.025
# Palm above the cube centre at the grasp (m): the pads meet the cube near mid-height and the
# fingertips are ~1 cm above the table.
GRASP_Z = 0.16
CARRY_Z = 0.33
DROP_Z = 0.25  # palm above the cube's initial centre when releasing over the bin

# name, rel (x, y, z) [m] ("bin" rows are added to bin - pivot), hand, duration [steps], xy noise [m]
_PHASES = (
    ("pregrasp", (PALM_X, 0.0, 0.30), OPEN, 30, 0.004, False),
    ("descend", (PALM_X, 0.0, GRASP_Z), OPEN, 22, 0.003, False),
    ("close", (PALM_X, 0.0, GRASP_Z), CLOSED, 12, 0.0, False),
    ("settle", (PALM_X, 0.0, GRASP_Z), CLOSED, 4, 0.0, False),
    ("lift", (PALM_X, 0.0, CARRY_Z), CLOSED, 20, 0.0, False),
    ("carry", (PALM_X, 0.0, CARRY_Z), CLOSED, 34, 0.01, True),
    ("lower", (PALM_X, 0.0, DROP_Z), CLOSED, 14, 0.0, True),
    ("release", (PALM_X, 0.0, DROP_Z), OPEN, 10, 0.0, True),
    ("retreat", (PALM_X, 0.0, CARRY_Z), OPEN, 16, 0.0, True),
    ("hold", (PALM_X, 0.0, CARRY_Z), OPEN, 10, 0.0, True),
)
PHASE_NAMES = tuple(p[0] for p in _PHASES)
_REL = np.array([p[1] for p in _PHASES], np.float32)
_HAND = np.stack([p[2] for p in _PHASES])
_DUR = np.array([p[3] for p in _PHASES], np.float32)
_NOISE = np.array([p[4] for p in _PHASES], np.float32)
_AT_BIN = np.array([p[5] for p in _PHASES], np.float32)


def build_plan(rng, qpos, init) -> Plan:
    """This episode's waypoints: the table above, with the carry/drop point and timing jittered."""
    del init
    k_dur, k_xy, k_bin = jax.random.split(rng, 3)
    pivot = qpos[task.CUBE_QPOS:task.CUBE_QPOS + 3].astype(jnp.float32)
    to_bin = jnp.asarray([task.BIN_CENTRE[0], task.BIN_CENTRE[1], 0.0]) - pivot.at[2].set(0.0)
    bin_shift = jax.random.uniform(k_bin, (2,), minval=-0.015, maxval=0.015)
    xy = jax.random.normal(k_xy, (len(_PHASES), 2)) * _NOISE[:, None]
    # the descent and grasp keep the same xy; the drop point shares one shift
    xy = xy.at[2:5].set(xy[1]).at[6:].set(0.0)
    rel = jnp.asarray(_REL).at[:, :2].add(xy)
    rel = rel + jnp.asarray(_AT_BIN)[:, None] * (to_bin.at[:2].add(bin_shift))
    return Plan(pivot=pivot, rel=rel, arc=jnp.zeros(len(_PHASES), jnp.float32), twist=jnp.zeros(len(_PHASES), jnp.float32),
                hand=jnp.asarray(_HAND), dur=jitter_durations(k_dur, _DUR))


SCRIPT = Script(build_plan=build_plan, phase_names=PHASE_NAMES)
