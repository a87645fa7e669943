"""rotate_cross expert: fingers down beside a bar, sweep the palm on an arc about the hinge.

At the home orientation the fingers hang in a row along world y; placed on the +x side of the bar
that points along +y (the bar at hinge angle + 90 deg), they form a paddle parallel to it. The
palm then sweeps counter-clockwise on an arc about the hinge axis, its yaw turning with the arc so
the paddle stays along the bar, pushing the cross round. If the cross has not passed the success
angle after the sweep, the expert lifts, swings back above the bar now at hinge + 90 deg, and
sweeps again (a retry; the yaw offset is the cross's current angle).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from envs.robot import constants as rc
from envs.tasks import rotate_cross as task
from rgbs_jax.experts.ik import rot_z
from rgbs_jax.experts.script import Plan, Script, hand_pose, jitter_durations
from rgbs_jax.experts.touch import read_touch
from rgbs_jax.kinematics import site_pose

HUB_Z = 0.075
PADDLE = hand_pose(thumb=(0, 0, -0.3, 0))  # straight fingers, thumb opened away
BESIDE = 0.035  # palm centre's offset from the bar axis (m): fingers 2.2 cm from it (+x side)
ALONG = 0.05  # palm centre (= middle finger) along the bar from the hinge (m)
PALM_Z = 0.245  # palm height [m] (fingertips ~7 cm, the bar's height)
LIFT = 0.07  # lift above PALM_Z between sweeps (m)
SWEEP = math.radians(80.0)

_PHASES = (("above", 30), ("descend", 18), ("sweep", 50), ("lift", 12), ("retreat", 14), ("hold", 10))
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
    rel = jnp.stack([high, low, low, high, high + jnp.asarray([0.0, 0.0, 0.03]), high + jnp.asarray([0.0, 0.0, 0.03])])
    yaw = jnp.stack([0.0, 0.0, sweep, sweep, sweep, sweep]).astype(jnp.float32)
    n = len(_PHASES)
    return Plan(
        pivot=pivot,
        rel=rel,
        arc=yaw,
        twist=jnp.zeros(n, jnp.float32),
        hand=jnp.broadcast_to(jnp.asarray(PADDLE), (n, PADDLE.size)),
        dur=jitter_durations(k_dur, _DUR),
    )


def retry_offset(qpos):
    """The next sweep starts beside the bar now at hinge + 90 deg."""
    return qpos[task.HINGE_QPOS].astype(jnp.float32)


SCRIPT = Script(
    build_plan=build_plan, phase_names=PHASE_NAMES, retry_phase=3, retry_to=0, retry_offset=retry_offset, max_retries=2
)


# ---------------------------------------------------------------------------------------------
# The touch-correcting expert (the default for collection, issue 33): it aims at an ESTIMATE of
# the cross's pose (the hub position and the hinge angle: exact on some episodes, DART-style noisy
# on the others, or fixed for the blind ceiling) and, instead of the true hinge angle and success
# test, uses what touch and the joint angles give: a descent that lands on a bar (fingers touch
# above the bar's side) lifts and moves back off it; after each sweep, the palm's yaw (FK of the
# joint angles) at the last finger contact tells where the pushed bar is, which decides whether
# to sweep again and from where. At most MAX_CORRECTIONS corrections (landings and re-sweeps).

# Touch-variant phases: the two landing-correction phases sit between the sweep and the lift (a
# normal episode skips them, sweep -> lift).
TOUCH_SWEEP = math.radians(90.0)  # wider than SWEEP: the retry test reads the bar ~10 deg behind
_TOUCH_PHASES = (
    ("above", 30),
    ("descend", 18),
    ("sweep", 56),
    ("reopen", 8),
    ("reshift", 14),
    ("lift", 12),
    ("retreat", 14),
    ("hold", 10),
)
TOUCH_PHASE_NAMES = tuple(p[0] for p in _TOUCH_PHASES)
_T_DUR = np.array([p[1] for p in _TOUCH_PHASES], np.float32)
_ABOVE, _DESCEND, _SWEEP, _REOPEN, _RESHIFT, _LIFT = (
    TOUCH_PHASE_NAMES.index(n) for n in ("above", "descend", "sweep", "reopen", "reshift", "lift")
)
_T_NEXT = tuple(_LIFT if k == _SWEEP else min(k + 1, len(_TOUCH_PHASES) - 1) for k in range(len(_TOUCH_PHASES)))

MAX_CORRECTIONS = 3
# Aim noise of the noisy share of the demonstrations: the hub uniform +-x, +-y [m] and the hinge
# angle uniform +- [rad] (issue 33: a few cm / a hinge-angle offset).
AIM_NOISE = (0.015, 0.015, math.radians(15.0))
# The palm sits further out along the bar than the perfect-aim expert's (ALONG): with the hub
# estimate off towards the palm, the finger nearest the hub met the neighbouring bar's face and
# flicked the cross clockwise (hinge -80 deg), which touch cannot tell from +10 deg (the cross is
# 4-fold symmetric): 2 of 40 MuJoCo C demonstrations failed so with ALONG and +-2 cm of noise.
TOUCH_ALONG = 0.058
# A finger contact whose force-weighted centre (the tip taxels) is this high [m] at the end of the
# descent is on a bar's top face (0.087 m; the taxels sit ~9 mm above the tip's end). A descent
# that ends on the bar's top edge, which the fingers push aside as the sweep begins, leaves them at
# 0.089-0.094 m (MuJoCo C probes; 0.091 turned most of those into landings, and each reopen flicked
# the cross by tens of degrees).
LAND_Z = 0.095
LAND_SHIFT = 0.025  # a landing moves the aim this far off the bar (paddle frame +x) [m]
# The pushed bar trails the palm's yaw by about asin(1 cm / 5 cm): the fingers' row is 2.2 cm from
# the bar's axis at the start, its face 1.2 cm.
CONTACT_LAG = math.radians(11.0)
SUCCESS_MARGIN = math.radians(12.0)  # sweep again unless the bar is read past 60 + this [deg]
SEARCH_SHIFT = 0.02  # no contact in a sweep: retry this much nearer the bar (paddle frame -x) [m]


def build_touch_plan(rng, qpos, init, *, noise_share: float, noise=AIM_NOISE, blind=None) -> Plan:
    """The sweep about an ESTIMATE of the hub (x, y) and hinge angle (the plan's arcs start at it).

    Args:
      noise_share: probability that this episode's estimate is off by U(-noise, noise) (else it
        is the true hub position and initial angle, 0).
      blind: None, or an (x, y) [m] the hub estimate is fixed at (angle 0) whatever the pose.
    """
    del qpos
    k_dur, k_sw, k_al, k_on, k_aim = jax.random.split(rng, 5)
    true = jnp.concatenate([init.astype(jnp.float32)[:2], jnp.zeros(1, jnp.float32)])
    if blind is not None:
        est = jnp.asarray([blind[0], blind[1], 0.0], jnp.float32)
    else:
        lim = jnp.asarray(noise, jnp.float32)
        off = jax.random.uniform(k_aim, (3,), minval=-lim, maxval=lim)
        on = jax.random.uniform(k_on, ()) < noise_share
        est = true + jnp.where(on, off, 0.0)
    pivot = jnp.concatenate([est[:2], jnp.asarray([HUB_Z], jnp.float32)])
    along = TOUCH_ALONG + jax.random.uniform(k_al, (), minval=-0.005, maxval=0.005)
    sweep = TOUCH_SWEEP + jax.random.uniform(k_sw, (), minval=-0.08, maxval=0.08)
    z_low, z_high = PALM_Z - HUB_Z, PALM_Z + LIFT - HUB_Z
    low = jnp.stack([jnp.asarray(BESIDE), along, z_low])
    high = low.at[2].set(z_high)
    up = high + jnp.asarray([0.0, 0.0, 0.03])
    rel = jnp.stack([high, low, low, low, high, high, up, up])  # reopen's rel is set by a landing
    a0 = est[2]
    yaw = jnp.stack([a0, a0, a0 + sweep, a0, a0, a0 + sweep, a0 + sweep, a0 + sweep])
    n = len(_TOUCH_PHASES)
    return Plan(
        pivot=pivot,
        rel=rel,
        arc=yaw.astype(jnp.float32),
        twist=jnp.zeros(n, jnp.float32),
        hand=jnp.broadcast_to(jnp.asarray(PADDLE), (n, PADDLE.size)),
        dur=jitter_durations(k_dur, _T_DUR),
    )


def palm_yaw(expert, q):
    """The palm's yaw [rad] about world +z (0 at the home orientation), from the joint angles."""
    _, rot = site_pose(expert.chain, q, rc.PALM_SITE)
    return jnp.arctan2(rot[1, 0], rot[0, 0])


def remember(expert, es, q, tactile):
    """Memory (palm yaw at the last finger contact of this sweep [rad], 1 if any contact): reset
    on each approach (`above`), written on every sweep step whose fingers touch."""
    t = read_touch(expert.chain, q, tactile)
    fresh = es.phase == _ABOVE
    seen = jnp.where(fresh, 0.0, es.memory[1])
    yaw = jnp.where(fresh, 0.0, es.memory[0])
    hit = (es.phase == _SWEEP) & t.fingers
    return jnp.stack([jnp.where(hit, palm_yaw(expert, q), yaw), jnp.where(hit, 1.0, seen)])


def correct(expert, es, q, tactile):
    """A descent that ends on a bar (finger contact above the bar's side at its end, from the
    readings and the joint angles) moves the aim LAND_SHIFT off it, to the bar's trailing side."""
    t = read_touch(expert.chain, q, tactile)
    at_end = (es.phase == _DESCEND) & (es.timer + 1 >= es.plan.dur[_DESCEND])
    landed = at_end & t.fingers & (t.finger_point[2] > LAND_Z)
    yaw = es.plan.arc[_DESCEND] + es.offset
    shift = rot_z(yaw) @ jnp.asarray([LAND_SHIFT, 0.0, 0.0], jnp.float32)
    return landed, es.plan.pivot + shift


def retry_test(expert, es, q, tactile):
    """After a sweep (end of `lift`): the bar's angle read from touch (palm yaw at the last finger
    contact, less CONTACT_LAG) decides a re-sweep from that angle; a sweep that touched nothing
    retries SEARCH_SHIFT nearer the bar."""
    del q, tactile
    seen = es.memory[1] > 0.5
    bar = es.memory[0] - CONTACT_LAG
    failed = ~seen | (bar < task.SUCCESS_ANGLE + SUCCESS_MARGIN)
    offset = jnp.where(seen, bar - es.plan.arc[_ABOVE], es.offset)
    search = rot_z(es.plan.arc[_ABOVE] + es.offset) @ jnp.asarray([-SEARCH_SHIFT, 0.0, 0.0], jnp.float32)
    return failed, offset, jnp.where(seen, es.plan.pivot, es.plan.pivot + search)


def make_touch_script(
    noise_share: float = 0.5, noise=AIM_NOISE, blind=None, max_corrections: int = MAX_CORRECTIONS
) -> Script:
    """The touch-correcting rotate_cross expert (see `build_touch_plan` for the arguments)."""
    if not 0.0 <= noise_share <= 1.0:
        raise ValueError(f"noise_share must be in [0, 1], got {noise_share!r}")
    return Script(
        build_plan=functools.partial(build_touch_plan, noise_share=noise_share, noise=tuple(noise), blind=blind),
        phase_names=TOUCH_PHASE_NAMES,
        next_phase=_T_NEXT,
        retry_phase=_LIFT,
        retry_to=_ABOVE,
        max_retries=max_corrections,
        correct=correct,
        accept_phase=_SWEEP,
        reopen_phase=_REOPEN,
        correct_to=_DESCEND,
        max_corrections=max_corrections,
        memory_size=2,
        remember=remember,
        retry_test=retry_test,
    )
