"""Touch inside the env: a fingertip pressed on the cube reads on that finger's nodes and draws a
saliency blob at the fingertip's projected pixel; no contact reads zero."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.robot import constants as rc


def test_fingertip_press_reads_and_draws_at_the_fingertip(pick_env):
    env = pick_env
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(env.qpos_home)
    mujoco.mj_forward(m, d)
    tip = d.site("middle_tip").xpos.copy()
    # World 0: the cube right under the middle fingertip, its top face 1.5 mm above the tip.
    # World 1: the cube far from the hand.
    init = jnp.array([[tip[0], tip[1]], [0.45, -0.04]], jnp.float32)
    s = env.batch_reset_to(init)
    qpos = s.data.qpos.at[0, 24].set(tip[2] - 0.025 + 0.0015)
    data = jax.vmap(lambda dd, q: mjx.forward(env.mjx_model, dd.replace(qpos=q)))(s.data, qpos)
    s = jax.jit(jax.vmap(lambda st: env.observe(st)))(s.replace(data=data))
    tactile = np.asarray(s.obs["tactile"])
    middle_tip = [i for i, n in enumerate(rc.TACTILE_NODE_NAMES) if n.startswith("middle_tip_")]
    others = [i for i in range(44) if i not in middle_tip]
    assert tactile[0, middle_tip].max() > 0.05, tactile[0]
    assert np.all(tactile[0, others] == 0.0)
    assert np.all(tactile[1] == 0.0)
    sal = np.asarray(s.obs["saliency"])
    assert np.all(sal[1] == 0.0)
    K, R, t = (np.asarray(a, np.float64) for a in env.cameras)
    for c in range(2):
        x = R[c] @ tip + t[c]
        u, v = (K[c] @ x)[:2] / x[2]
        peak_v, peak_u = np.unravel_index(np.argmax(sal[0, c]), sal[0, c].shape)
        assert sal[0, c].max() > 0.05
        assert abs(peak_u - u) <= 1.5 and abs(peak_v - v) <= 1.5, (c, peak_u, peak_v, u, v)
