"""Pure-JAX forward kinematics against MuJoCo's own (mj_kinematics, mj_jacSite)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.robot import constants as rc
from envs.tasks import get_task
from rgbs_jax import kinematics as kin
from rgbs_jax.sim.model import joint_ranges, load_model


@pytest.fixture(scope="module")
def model_and_chain():
    m = load_model(get_task("rotate_cross"))
    return m, kin.KinematicChain.from_mujoco(m)


def _random_q(m, seed):
    lo, hi = joint_ranges(m).T
    lo, hi = np.maximum(lo, -3.0), np.minimum(hi, 3.0)
    return np.random.default_rng(seed).uniform(lo, hi).astype(np.float32)


def test_sites_and_bodies_match_mujoco(model_and_chain):
    m, chain = model_and_chain
    d = mujoco.MjData(m)
    fk = jax.jit(lambda q: kin.forward_kinematics(chain, q))
    nodes = jax.jit(lambda q: kin.tactile_node_positions(chain, q))
    for seed in range(5):
        q = _random_q(m, seed)
        d.qpos[:22] = q
        mujoco.mj_kinematics(m, d)
        xpos, xmat = fk(q)
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in chain.body_names]
        np.testing.assert_allclose(np.asarray(xpos), d.xpos[ids], atol=2e-5)
        np.testing.assert_allclose(np.asarray(xmat).reshape(-1, 9), d.xmat[ids], atol=2e-5)
        ref = np.array([d.site(n).xpos for n in rc.TACTILE_NODE_NAMES])
        np.testing.assert_allclose(np.asarray(nodes(q)), ref, atol=2e-5)


def test_site_jacobian_matches_mj_jacsite(model_and_chain):
    m, chain = model_and_chain
    d = mujoco.MjData(m)
    q = _random_q(m, 11)
    d.qpos[:22] = q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, jr, m.site(rc.PALM_SITE).id)
    J = np.asarray(jax.jit(lambda qq: kin.site_jacobian(chain, qq, rc.PALM_SITE))(jnp.asarray(q)))
    np.testing.assert_allclose(J[:3], jp[:, :22], atol=1e-4)
    np.testing.assert_allclose(J[3:], jr[:, :22], atol=1e-4)


def test_chain_round_trips_through_json(model_and_chain):
    import json

    _, chain = model_and_chain
    again = kin.KinematicChain.from_dict(json.loads(json.dumps(chain.to_dict())))
    q = jnp.zeros(22)
    np.testing.assert_array_equal(
        np.asarray(kin.tactile_node_positions(chain, q)), np.asarray(kin.tactile_node_positions(again, q))
    )
    with pytest.raises(ValueError, match="fields"):
        kin.KinematicChain.from_dict({"parent": []})
    with pytest.raises(ValueError, match="shape"):
        kin.forward_kinematics(chain, jnp.zeros(21))
