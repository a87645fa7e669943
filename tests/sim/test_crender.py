"""MuJoCo Warp's renderer from the host over the CPU's cores (`EnvConfig.renderer="host"`,
rgbs_jax.sim.crender): the images MJX's FFI renders (`renderer="mjx"`) on the same states, world by
world, with one or two render threads and for fewer worlds than it was sized for. (The arm is at
its home pose here; the `bench.sim` rows and the NOTES of session 21 compared the images after
arm motion too, equal.)"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.robot import constants as rc
from rgbs_jax.sim import crender, make_env
from rgbs_jax.sim import env as env_lib

WORLDS, SIZE = 3, 32


INITS = [0, 60, 120]  # evaluation states: the cube in a different place in each world


@pytest.fixture(scope="module")
def moved():
    """(mjx-rendered env, its batched state at reset), the worlds at 3 evaluation states. (Reset
    only: compiling a step would double the test's time, and the renderer reads the poses alike.)"""
    env = make_env("pick_place", num_worlds=WORLDS, image_size=SIZE, tactile=False, physics="mujoco", renderer="mjx")
    return env, env.batch_reset_to(jnp.asarray(env.task.eval_states[INITS]))


def test_renderer_names_default_and_refusal():
    assert env_lib.EnvConfig().renderer == crender.default_renderer()
    assert crender.default_renderer() == ("host" if jax.default_backend() == "cpu" else "mjx")
    with pytest.raises(ValueError, match=r"renderer must be one of \['mjx', 'host'\], got 'opengl'"):
        env_lib.EnvConfig(renderer="opengl")
    with pytest.raises(ValueError, match="render_threads must be a positive int or None.*got 0"):
        env_lib.EnvConfig(render_threads=0)


@pytest.mark.parametrize("threads", [1, 2])
def test_host_renderer_matches_mjx_world_by_world(moved, threads):
    env, state = moved
    mjx_rgb = np.asarray(state.obs["rgb"])  # (worlds, cams, H, W, 3) from mjx.render
    assert mjx_rgb.shape == (WORLDS, len(rc.CAMERA_NAMES), SIZE, SIZE, 3)
    assert mjx_rgb.std() > 0.05  # a scene, not a blank image
    assert np.abs(mjx_rgb[0] - mjx_rgb[2]).max() > 0.1  # the cube moved: the worlds tell apart
    renderer = crender.HostRenderer(
        env.mj_model,
        WORLDS,
        threads=threads,
        cam_res=(SIZE, SIZE),
        render_rgb=True,
        render_depth=False,
        use_textures=True,
        use_shadows=False,
        enabled_geom_groups=[0, 1, 2],
    )
    assert renderer.threads == threads
    host_rgb = np.asarray(jax.jit(jax.vmap(renderer.render))(state.data))
    np.testing.assert_allclose(host_rgb, mjx_rgb, rtol=0, atol=1 / 255 + 1e-6)
    # fewer worlds than the renderer holds (split over the threads): the same images
    first_two = [a[:2] for a in crender.pose_arrays(state.data)]
    packed = renderer.host_render(*[np.asarray(a) for a in first_two])
    two = np.stack(
        [np.asarray(crender.unpack_rgb(jnp.asarray(packed), a, r)) for a, r in zip(renderer.rgb_adr, renderer.cam_res)],
        axis=1,
    )
    np.testing.assert_allclose(two, mjx_rgb[:2], rtol=0, atol=1 / 255 + 1e-6)
    with pytest.raises(ValueError, match="sized for 3 worlds got 4"):
        renderer.host_render(*[np.concatenate([np.asarray(a)] * 2)[:4] for a in first_two])


def test_env_with_host_renderer_observes_the_mjx_images(moved):
    env, state = moved
    host = make_env(
        "pick_place",
        num_worlds=WORLDS,
        image_size=SIZE,
        tactile=False,
        physics="mujoco",
        renderer="host",
        render_threads=2,
    )
    assert host.config.renderer == "host" and host.host_renderer.threads == 2
    assert env.host_renderer is None and host._render_ctx is None
    b = host.batch_reset_to(jnp.asarray(env.task.eval_states[INITS]))
    np.testing.assert_allclose(np.asarray(b.obs["rgb"]), np.asarray(state.obs["rgb"]), rtol=0, atol=1 / 255 + 1e-6)
