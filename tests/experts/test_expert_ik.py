"""Palm IK (DLS) against MuJoCo's own kinematics, and the waypoint phase machine on its own."""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.robot import constants as rc
from envs.tasks import get_task
from rgbs_jax.experts.ik import pose_error, rot_z, rotation_error, solve_ik
from rgbs_jax.experts.script import R_HOME, Plan, Script, ScriptedExpert, hand_pose
from rgbs_jax.kinematics import KinematicChain
from rgbs_jax.sim import model as model_lib


@pytest.fixture(scope="module")
def model():
    return model_lib.load_model(get_task("pick_place"))


@pytest.fixture(scope="module")
def chain(model):
    return KinematicChain.from_mujoco(model)


def _mujoco_site_pose(model, q):
    d = mujoco.MjData(model)
    d.qpos[: rc.NUM_JOINTS] = np.asarray(q)
    mujoco.mj_kinematics(model, d)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, rc.PALM_SITE)
    return d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy()


def test_rotation_error_is_the_rotation_vector_for_small_angles():
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    for angle in (1e-3, 0.05, 0.3):
        r = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k  # Rodrigues (NumPy)
        e = np.asarray(rotation_error(jnp.asarray(r, jnp.float32), jnp.eye(3)))
        np.testing.assert_allclose(e, np.sin(angle) * axis, atol=1e-6)
    np.testing.assert_allclose(np.asarray(rot_z(np.pi / 2)) @ [1, 0, 0], [0, 1, 0], atol=1e-6)


def test_ik_reaches_reachable_targets_checked_with_mujoco(model, chain):
    # Targets are MuJoCo's palm poses at random arm configurations near home (reachable by
    # construction); IK starts from home and must land on them, judged by MuJoCo's FK.
    rng = np.random.default_rng(0)
    home = np.asarray(rc.ARM_HOME + rc.HAND_HOME, np.float32)
    solve10 = jax.jit(lambda q0, p, r: solve_ik(chain, q0, p, r, iters=10))

    def solve(q, p, r):
        for _ in range(4):  # 40 iterations, compiled as 10
            q = solve10(q, p, r)
        return q

    for _ in range(4):
        q_true = home.copy()
        q_true[:6] += rng.uniform(-0.35, 0.35, 6)
        p_t, r_t = _mujoco_site_pose(model, q_true)
        q = np.asarray(solve(jnp.asarray(home), jnp.asarray(p_t, jnp.float32), jnp.asarray(r_t, jnp.float32)))
        p, r = _mujoco_site_pose(model, q)
        assert np.linalg.norm(p - p_t) < 1e-3, (p, p_t)
        cos = np.clip((np.trace(r.T @ r_t) - 1) / 2, -1, 1)
        assert np.arccos(cos) < 5e-3
        np.testing.assert_array_equal(q[6:], home[6:])  # the hand is untouched
        pe, re = pose_error(chain, jnp.asarray(q), jnp.asarray(p_t, jnp.float32), jnp.asarray(r_t, jnp.float32))
        assert float(pe) < 1e-3 and float(re) < 5e-3


def test_ik_tracks_a_moving_target_with_few_iterations(model, chain):
    # The expert's use: 3 iterations per control step, warm-started from the last solution.
    home = jnp.asarray(rc.ARM_HOME + rc.HAND_HOME, jnp.float32)
    p0, _ = _mujoco_site_pose(model, home)
    step = jax.jit(lambda q, p: solve_ik(chain, q, p, jnp.asarray(R_HOME), iters=3))
    q = home
    for t in range(40):
        target = p0 + np.array([0.003 * t, -0.002 * t, -0.003 * t], np.float32)
        q = step(q, jnp.asarray(target))
        p, r = _mujoco_site_pose(model, np.asarray(q))
        assert np.linalg.norm(p - target) < 2e-3, t
    assert np.abs(r - R_HOME).max() < 1e-2


def test_ik_refuses_bad_shapes(chain):
    with pytest.raises(ValueError, match="q0"):
        solve_ik(chain, jnp.zeros(6), jnp.zeros(3), jnp.eye(3))
    with pytest.raises(ValueError, match="target_pos"):
        solve_ik(chain, jnp.zeros(22), jnp.zeros(2), jnp.eye(3))


def _toy_expert(model, retry_phase=-1, max_retries=0):
    """A 3-phase script with known durations and a success test we control via qpos[22]."""
    task = types.SimpleNamespace(success=lambda qpos, xpos: qpos[22] > 0.5)
    env = types.SimpleNamespace(mj_model=model, task=task, config=types.SimpleNamespace(task="toy"))
    pivot = jnp.asarray([0.45, 0.0, 0.0], jnp.float32)
    rel = jnp.asarray([[-0.05, 0.0, 0.30], [-0.05, 0.0, 0.20], [-0.05, 0.0, 0.25]], jnp.float32)
    hands = jnp.stack(
        [jnp.asarray(hand_pose()), jnp.asarray(hand_pose(middle=(0.5, 0, 0, 0))), jnp.asarray(hand_pose())]
    )

    def build(rng, qpos, init):
        del rng, qpos, init
        return Plan(
            pivot=pivot,
            rel=rel,
            arc=jnp.asarray([0.0, 0.0, 0.5]),
            twist=jnp.zeros(3),
            hand=hands,
            dur=jnp.asarray([4, 3, 2], jnp.int32),
        )

    script = Script(
        build_plan=build,
        phase_names=("a", "b", "c"),
        retry_phase=retry_phase,
        retry_to=0,
        retry_offset=lambda qpos: qpos[23],
        max_retries=max_retries,
    )
    return ScriptedExpert(env, script)


def test_phase_machine_timing_interpolation_and_finish(model):
    ex = _toy_expert(model)
    qpos = jnp.zeros(29, jnp.float32).at[:6].set(jnp.asarray(rc.ARM_HOME))
    es = ex.init_from(jax.random.PRNGKey(0), qpos, jnp.zeros(2))
    phases, hands = [], []
    act, targets = jax.jit(ex.act_from), jax.jit(ex.targets)
    for _ in range(12):
        pos, rot, hand = targets(es)
        phases.append(int(es.phase))
        hands.append(float(hand[4]))
        es, action = act(es, qpos)
        assert action.shape == (22,)
    assert phases == [0] * 4 + [1] * 3 + [2] * 5  # durations 4, 3, 2, then the last holds
    assert bool(es.finished)
    # smoothstep from 0 to 0.5 over phase b (3 steps): s = (1/3, 2/3, 1)
    np.testing.assert_allclose(hands[4:7], [0.5 * (x * x * (3 - 2 * x)) for x in (1 / 3, 2 / 3, 1)], atol=1e-6)
    # phase c turns the waypoint by arc 0.5 about the pivot's vertical axis
    pos, rot, _ = ex.targets(es)
    expected = np.asarray([0.45, 0, 0]) + np.asarray(rot_z(0.5)) @ np.asarray([-0.05, 0, 0.25])
    np.testing.assert_allclose(np.asarray(pos), expected, atol=1e-6)
    np.testing.assert_allclose(np.asarray(rot), np.asarray(rot_z(0.5)) @ R_HOME, atol=1e-6)


def test_retry_jumps_back_with_the_new_offset_until_success(model):
    ex = _toy_expert(model, retry_phase=1, max_retries=2)
    qpos = jnp.zeros(29, jnp.float32).at[:6].set(jnp.asarray(rc.ARM_HOME)).at[23].set(0.3)
    es = ex.init_from(jax.random.PRNGKey(0), qpos, jnp.zeros(2))
    seq = []
    act = jax.jit(ex.act_from)
    for _ in range(24):  # never successful: a, b, a, b, a, b, c (2 retries max)
        es, _ = act(es, qpos)
        seq.append(int(es.phase))
    assert int(es.retries) == 2 and float(es.offset) == pytest.approx(0.3)
    assert seq[:7] == [0, 0, 0, 1, 1, 1, 0]
    assert seq[-1] == 2
    es = ex.init_from(jax.random.PRNGKey(0), qpos.at[22].set(1.0), jnp.zeros(2))
    for _ in range(8):  # successful: no retry
        es, _ = act(es, qpos.at[22].set(1.0))
    assert int(es.retries) == 0 and int(es.phase) == 2
