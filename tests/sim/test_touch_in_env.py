"""Touch inside the env: a fingertip pressed on the cube reads on that finger's nodes and draws a
saliency blob at the fingertip's projected pixel; no contact reads zero."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.robot import constants as rc


def middle_tip_and_inits(env):
    """The middle fingertip's position at the home pose and two worlds' cube (x, y): world 0
    right under that fingertip, world 1 far from the hand."""
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(env.qpos_home)
    mujoco.mj_forward(m, d)
    tip = d.site("middle_tip").xpos.copy()
    return tip, jnp.array([[tip[0], tip[1]], [0.45, -0.04]], jnp.float32)


def with_cube_z(env, s, z):
    """The batched state `s` with world 0's cube (a 5 cm cube: qpos[24] its centre height) at z,
    its kinematics recomputed by the env's physics backend (MuJoCo C's `mj_forward` on the CPU:
    MuJoCo Warp's forward, each kernel a serial loop there, was most of this file's time) and
    observed again."""
    qpos = s.data.qpos.at[0, 24].set(z)

    def forward(dd, q):
        dd = dd.replace(qpos=q)
        return env.cphysics.step(dd, 0)[0] if env.cphysics is not None else mjx.forward(env.mjx_model, dd)

    return jax.jit(jax.vmap(lambda st, q: env.observe(st.replace(data=forward(st.data, q)))))(s, qpos)


def test_fingertip_press_reads_and_draws_at_the_fingertip(pick_env):
    env = pick_env
    tip, init = middle_tip_and_inits(env)
    # World 0's cube pressed on the middle fingertip: its top face 1.5 mm above the tip.
    s = with_cube_z(env, env.batch_reset_to(init), tip[2] - 0.025 + 0.0015)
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


def test_occlusion_after_touch_starts_at_the_first_touch_and_stays(pick_env):
    """OCCLUDE_AFTER_TOUCH: full images until a tactile node reads a force, the occlusion
    rectangles black from that frame on, also once the hand lets go; OCCLUDE_FROM_START black
    from the first frame; bool True is OCCLUDE_FROM_START."""
    from rgbs_jax.sim.env import OCCLUDE_AFTER_TOUCH, OCCLUDE_FROM_START

    env = pick_env
    tip, init = middle_tip_and_inits(env)
    mask = np.asarray(env.occlusion_mask)  # (2 cameras, H, W)
    normal = env.batch_reset_to(init)
    after = env.batch_reset_to(init, jnp.array([OCCLUDE_AFTER_TOUCH] * 2, jnp.int32))
    start = env.batch_reset_to(init, jnp.array([OCCLUDE_FROM_START, True]))
    np.testing.assert_array_equal(np.asarray(after.occluded), [False, False])
    np.testing.assert_array_equal(np.asarray(after.obs["rgb"]), np.asarray(normal.obs["rgb"]))
    assert np.all(np.asarray(start.occluded)) and np.all(np.asarray(start.obs["rgb"])[:, mask] == 0.0)
    z0 = float(after.data.qpos[0, 24])
    touched = with_cube_z(env, after, tip[2] - 0.025 + 0.0015)  # pressed on the middle fingertip
    ref = with_cube_z(env, normal, tip[2] - 0.025 + 0.0015)
    assert np.asarray(touched.obs["tactile"])[0].max() > 0.05 and np.all(np.asarray(touched.obs["tactile"])[1] == 0)
    np.testing.assert_array_equal(np.asarray(touched.occluded), [True, False])
    rgb, rgb_ref = np.asarray(touched.obs["rgb"]), np.asarray(ref.obs["rgb"])
    assert np.all(rgb[0][mask] == 0.0) and rgb_ref[0][mask].max() > 0.1
    np.testing.assert_array_equal(rgb[0][~mask], rgb_ref[0][~mask])
    np.testing.assert_array_equal(rgb[1], rgb_ref[1])
    np.testing.assert_array_equal(np.asarray(touched.obs["saliency"]), np.asarray(ref.obs["saliency"]))
    released = with_cube_z(env, touched, z0)  # back on the table: no reading, still occluded
    assert np.all(np.asarray(released.obs["tactile"]) == 0.0)
    np.testing.assert_array_equal(np.asarray(released.occluded), [True, False])
    assert np.all(np.asarray(released.obs["rgb"])[0][mask] == 0.0)
