"""pick_place expert: pinch the cube between the finger pads and the thumb, lift, drop in the bin.

With the palm at its home orientation (palm facing +x, fingers down) the three fingers flex towards
+x and the thumb, mounted in front of the palm, flexes towards -x: the cube is pinched between the
finger pads (on its -x face) and the thumb pad (+x face). Waypoints are relative to the cube's
initial centre (the pivot); the bin waypoints are the bin centre minus the pivot.

Two experts: `SCRIPT`, aimed at the true initial centre (the perfect-aim expert), and
`make_touch_script()`, aimed at an estimate (noisy on a share of the episodes, or fixed: blind)
that feels the cube with the hand half closed and re-grasps where touch says it is (below).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from envs.robot import constants as rc
from envs.tasks import pick_place as task
from rgbs_jax.experts.script import Plan, Script, hand_pose, jitter_durations
from rgbs_jax.experts.touch import grasp_features, read_touch
from rgbs_jax.kinematics import site_pose

OPEN = hand_pose(index=(-0.25, 0, 0, 0), middle=(-0.25, 0, 0, 0), ring=(-0.25, 0, 0, 0), thumb=(0, 0, -0.3, 0))
# A gentle squeeze (~7 N per finger): a harder one (finger mcp 0.5, thumb mcp 0.6) makes the
# compliant thumb slide sideways and spin the cube out. The thumb's distal joint is curled (ipl
# 1.1) so its pad meets the cube's +x face at mid-height instead of its top edge.
CLOSED = hand_pose(
    index=(0.35, 0.22, 0.3, 0), middle=(0.35, 0, 0.3, 0), ring=(0.35, -0.22, 0.3, 0), thumb=(0, 0, 0.3, 1.1)
)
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
    pivot = qpos[task.CUBE_QPOS : task.CUBE_QPOS + 3].astype(jnp.float32)
    to_bin = jnp.asarray([task.BIN_CENTRE[0], task.BIN_CENTRE[1], 0.0]) - pivot.at[2].set(0.0)
    bin_shift = jax.random.uniform(k_bin, (2,), minval=-0.015, maxval=0.015)
    xy = jax.random.normal(k_xy, (len(_PHASES), 2)) * _NOISE[:, None]
    # the descent and grasp keep the same xy; the drop point shares one shift
    xy = xy.at[2:5].set(xy[1]).at[6:].set(0.0)
    rel = jnp.asarray(_REL).at[:, :2].add(xy)
    rel = rel + jnp.asarray(_AT_BIN)[:, None] * (to_bin.at[:2].add(bin_shift))
    return Plan(
        pivot=pivot,
        rel=rel,
        arc=jnp.zeros(len(_PHASES), jnp.float32),
        twist=jnp.zeros(len(_PHASES), jnp.float32),
        hand=jnp.asarray(_HAND),
        dur=jitter_durations(k_dur, _DUR),
    )


SCRIPT = Script(build_plan=build_plan, phase_names=PHASE_NAMES)


# ---------------------------------------------------------------------------------------------
# The touch-correcting expert (the default for collection): it aims at an estimate of the cube's
# position (exact on some episodes, DART-style noisy on the others, or fixed for the blind
# ceiling), and with the hand half closed reads where the cube is from touch alone: if the grasp
# is off, it opens, moves by the offset the contact implies and grasps again (at most
# MAX_CORRECTIONS times).

# Touch-variant phases: the two correction phases sit between the grasp and the lift; a normal
# episode skips them (settle -> lift). The lift and carry are slower than the perfect-aim
# expert's (TOUCH_DURATIONS): a grasp off the cube's centre line holds it less firmly.
TOUCH_DURATIONS = {"lift": 26, "carry": 50}
# The hand first closes half-way (`feel`): the finger pads and the thumb just touch the cube,
# which has not yet been squeezed and spun; the grasp is judged there from touch, and only an
# accepted one is closed fully (`close`). A squeeze off the cube's centre line spins it by up to
# 90 deg, so judging after the full close (tried first) left the re-grasp a disturbed cube.
FEEL = OPEN + 0.5 * (CLOSED - OPEN)
_TOUCH_PHASES = tuple(
    (n, rel, hand, TOUCH_DURATIONS.get(n, dur), noise, at_bin)
    for n, rel, hand, dur, noise, at_bin in _PHASES[:2]
    + (("feel", (PALM_X, 0.0, GRASP_Z), FEEL, 10, 0.0, False),)
    + _PHASES[2:4]
    + (
        ("reopen", (PALM_X, 0.0, GRASP_Z), OPEN, 10, 0.0, False),  # rel set by a correction
        ("reshift", (PALM_X, 0.0, GRASP_Z + 0.05), OPEN, 16, 0.0, False),
    )
    + _PHASES[4:]
)
TOUCH_PHASE_NAMES = tuple(p[0] for p in _TOUCH_PHASES)
_T_REL = np.array([p[1] for p in _TOUCH_PHASES], np.float32)
_T_HAND = np.stack([p[2] for p in _TOUCH_PHASES])
_T_DUR = np.array([p[3] for p in _TOUCH_PHASES], np.float32)
_T_NOISE = np.array([p[4] for p in _TOUCH_PHASES], np.float32)
_T_AT_BIN = np.array([p[5] for p in _TOUCH_PHASES], bool)
_FEEL, _SETTLE, _REOPEN, _RESHIFT, _LIFT = (
    TOUCH_PHASE_NAMES.index(n) for n in ("feel", "settle", "reopen", "reshift", "lift")
)
_DESCEND = TOUCH_PHASE_NAMES.index("descend")
_T_NEXT = tuple(_LIFT if k == _SETTLE else k + 1 for k in range(len(_TOUCH_PHASES) - 1)) + (len(_TOUCH_PHASES) - 1,)

# The map from the half-closed grasp's touch (end of `feel`; `touch.grasp_features`) to the cube
# centre minus the pivot (x, y) [m]: ridge regression on 258 MuJoCo C grasps with known aim
# errors that touched, written by `python -m rgbs_jax.experts.calibrate --episodes 300` (held
# out: rmse 0.40 cm in x, 0.85 cm in y, against label spreads of 0.72 and 3.01 cm).
GRASP_MAP = np.array(
    [
        [
            -0.00052,
            -0.00082,
            -0.00085,
            -0.00212,
            -0.00152,
            0.00000,
            -0.00233,
            0.00000,
            0.00000,
            0.00000,
            -0.00347,
            -0.00623,
            -0.00057,
            0.00014,
            0.01554,
            -0.01088,
            0.00294,
            -0.00220,
            0.01138,
            0.00638,
            0.00523,
            0.00119,
            0.00881,
            0.00219,
            0.00493,
            0.00300,
            0.00495,
            0.00942,
            -0.02592,
            -0.01565,
            0.06005,
            -0.00231,
            0.01523,
            0.00637,
        ],
        [
            0.00106,
            0.00705,
            0.00229,
            -0.00934,
            0.00781,
            0.00000,
            -0.01488,
            0.00000,
            0.00000,
            0.00000,
            -0.01023,
            -0.00139,
            0.00349,
            0.01123,
            0.00989,
            -0.03250,
            0.00479,
            0.00177,
            0.01026,
            0.00934,
            -0.00450,
            -0.00860,
            -0.01217,
            -0.00375,
            -0.01406,
            -0.01141,
            0.00851,
            0.01523,
            0.00883,
            0.00470,
            0.02530,
            0.12917,
            -0.02210,
            0.00762,
        ],
    ],
    np.float32,
)

MAX_CORRECTIONS = 3
# Aim noise of the noisy share of the demonstrations: uniform +-x, +-y [m] (issue 33).
AIM_NOISE = (0.02, 0.03)


def build_touch_plan(rng, qpos, init, *, noise_share: float, noise=AIM_NOISE, blind=None) -> Plan:
    """The perfect-aim plan's waypoints (touch phase table) about an ESTIMATE of the cube centre.

    Args:
      noise_share: probability that this episode's estimate is off by U(-noise, noise) (else it
        is the true initial centre).
      blind: None, or an (x, y) [m] the estimate is fixed at whatever the cube's pose (the blind
        ceiling: the expert never reads the pose).
    """
    del init
    k_dur, k_xy, k_bin, k_on, k_aim = jax.random.split(rng, 5)
    true = qpos[task.CUBE_QPOS : task.CUBE_QPOS + 3].astype(jnp.float32)
    if blind is not None:
        pivot = jnp.asarray([blind[0], blind[1], task.CUBE_HALF], jnp.float32)
    else:
        off = jax.random.uniform(
            k_aim, (2,), minval=-jnp.asarray(noise, jnp.float32), maxval=jnp.asarray(noise, jnp.float32)
        )
        on = jax.random.uniform(k_on, ()) < noise_share
        pivot = jnp.concatenate([true[:2] + jnp.where(on, off, 0.0), jnp.full((1,), task.CUBE_HALF, jnp.float32)])
    to_bin = jnp.asarray([task.BIN_CENTRE[0], task.BIN_CENTRE[1], 0.0]) - pivot.at[2].set(0.0)
    bin_shift = jax.random.uniform(k_bin, (2,), minval=-0.015, maxval=0.015)
    n = len(_TOUCH_PHASES)
    xy = jax.random.normal(k_xy, (n, 2)) * _T_NOISE[:, None]
    xy = xy.at[2 : _LIFT + 1].set(xy[1]).at[_LIFT + 2 :].set(0.0)
    rel = jnp.asarray(_T_REL).at[:, :2].add(xy)
    rel = rel + jnp.asarray(_T_AT_BIN, jnp.float32)[:, None] * (to_bin.at[:2].add(bin_shift))
    return Plan(
        pivot=pivot,
        rel=rel,
        arc=jnp.zeros(n, jnp.float32),
        twist=jnp.zeros(n, jnp.float32),
        hand=jnp.asarray(_T_HAND),
        dur=jitter_durations(k_dur, _T_DUR),
    )


# Grasp check after `feel` [m]: a grasp is accepted when the thumb and at least two fingers touch
# and the offset touch implies (cube centre minus pivot, less GOOD_GRASP_OFFSET, the grasp's
# usual push) is within these bounds.
ACCEPT_Y = 0.010
ACCEPT_X = 0.015
# Where the cube sits relative to the pivot in a well-aimed half-closed grasp (the thumb pushes
# it ~8 mm towards the finger pads, -x; calibration grasps with all four digits touching).
GOOD_GRASP_OFFSET = (-0.008, 0.0)
MAX_SHIFT = 0.06  # cap [m] on one correction's move
# When nothing touches at the end of `feel`: move the aim by these (x, y) [m], one per correction
# (a search about the first aim), since touch gives no offset.
SEARCH_STEPS = ((0.0, 0.045), (0.0, -0.09), (0.03, 0.045))


def implied_offset(expert, es, q, tactile):
    """(cube centre - pivot) (2,) [m] that the half-closed grasp's touch implies (`GRASP_MAP` of
    `touch.grasp_features`, from the joint angles q (22,) and the readings (44,)), and the
    features."""
    hand_cmd = es.plan.hand[_FEEL]
    palm = site_pose(expert.chain, q, rc.PALM_SITE)[0]
    f = grasp_features(expert.chain, q, hand_cmd, tactile, palm)
    return jnp.asarray(GRASP_MAP, jnp.float32) @ f, f


def correct(expert, es, q, tactile):
    """The touch-correction rule: at the end of `feel`, from the joint angles and the readings
    only, accept the grasp or move the pivot to where touch says the cube is."""
    at_check = (es.phase == _FEEL) & (es.timer + 1 >= es.plan.dur[_FEEL])
    t = read_touch(expert.chain, q, tactile)
    est, _ = implied_offset(expert, es, q, tactile)
    err = est - jnp.asarray(GOOD_GRASP_OFFSET, jnp.float32)
    held = t.touching[3] & (jnp.sum(t.touching[:3]) >= 2)
    good = held & (jnp.abs(err[1]) < ACCEPT_Y) & (jnp.abs(err[0]) < ACCEPT_X)
    search = jnp.asarray(SEARCH_STEPS, jnp.float32)[jnp.minimum(es.corrections, len(SEARCH_STEPS) - 1)]
    # aim at where touch says the cube is (the next grasp pushes it by GOOD_GRASP_OFFSET again)
    shift = jnp.where(t.any, jnp.clip(est, -MAX_SHIFT, MAX_SHIFT), search)
    new_pivot = es.plan.pivot.at[:2].add(shift)
    return at_check & ~good, new_pivot


def make_touch_script(
    noise_share: float = 0.5, noise=AIM_NOISE, blind=None, max_corrections: int = MAX_CORRECTIONS
) -> Script:
    """The touch-correcting pick_place expert (see `build_touch_plan` for the arguments)."""
    if not 0.0 <= noise_share <= 1.0:
        raise ValueError(f"noise_share must be in [0, 1], got {noise_share!r}")
    return Script(
        build_plan=functools.partial(build_touch_plan, noise_share=noise_share, noise=tuple(noise), blind=blind),
        phase_names=TOUCH_PHASE_NAMES,
        next_phase=_T_NEXT,
        correct=correct,
        accept_phase=_FEEL,
        reopen_phase=_REOPEN,
        correct_to=_DESCEND,
        max_corrections=max_corrections,
        absolute=tuple(bool(b) for b in _T_AT_BIN),
    )
