"""The pipeline on MJX (MuJoCo Warp) Data: same fields, same conventions as MuJoCo C."""

import jax
import mujoco
import numpy as np
import pytest
from tactile_test_scene import HAND_BODIES, hand_model

from rgbs_jax import tactile as T


@pytest.mark.slow  # compiles MuJoCo Warp kernels (~25 s on a cold CPU cache)
def test_simulate_tactile_on_mjx_data_matches_mujoco_c():
    mjx = pytest.importorskip("mujoco.mjx")
    m = hand_model()
    samples = T.build_surface_samples(m, HAND_BODIES, spacing=0.005, max_points=None, nodes=T.tactile_node_sites(m))
    cube = T.shape_from_mujoco_geoms(m, "cube")
    cfg = T.TactileConfig(num_nodes=4, node_limit=100.0)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    ball = d.geom_xpos[m.geom("tip_ball").id]
    q = m.jnt_qposadr[m.body("cube").jntadr[0]]
    d.qpos[q : q + 3] = ball - [0.0, 0.0, 0.009 + 0.025 - 0.001]
    d.qvel[:] = np.random.default_rng(0).normal(size=m.nv) * 0.02
    mujoco.mj_forward(m, d)
    mx = mjx.put_model(m, impl="warp")
    dx = jax.jit(mjx.forward)(mx, mjx.put_data(m, d, impl="warp"))
    c_mjx, r_mjx = jax.jit(lambda dx: T.simulate_tactile_from_data(samples, cube, dx, cfg))(dx)
    c_ref, r_ref = T.simulate_tactile_from_data(samples, cube, d, cfg)
    assert float(r_ref[3]) > 0.1
    np.testing.assert_allclose(np.asarray(r_mjx), np.asarray(r_ref), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.asarray(c_mjx.forces), np.asarray(c_ref.forces), atol=1e-4)
