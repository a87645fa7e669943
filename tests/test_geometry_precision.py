"""Every matrix product of the geometry (tactile SDFs and sample points, camera poses, projection,
forward kinematics) is lowered with full float32 precision.

XLA:GPU may compute float32 products with DEFAULT precision in TF32 (about 1e-3 relative): on an
H100 the tactile readings then differed from the NumPy model by up to 0.5 N (bench/RESULTS.md).
The CPU computes every precision exactly, so the check is on the lowered program: every
`dot_general` must carry `precision = [HIGHEST, HIGHEST]`."""

import re

import jax
import jax.numpy as jnp
import numpy as np

from envs.robot import constants as rc
from envs.tasks import get_task
from rgbs_jax import kinematics as kin
from rgbs_jax.bench import tactile as tactile_bench
from rgbs_jax.saliency import CameraParams, project_points
from rgbs_jax.saliency.camera import mujoco_camera_params
from rgbs_jax.saliency.config import SaliencyConfig
from rgbs_jax.saliency.contacts import saliency_from_contacts
from rgbs_jax.sim.model import load_model
from rgbs_jax.tactile import contact as contact_lib

DOT = re.compile(r"stablehlo\.dot_general[^\n]*")


def _dots(fn, *args):
    text = jax.jit(fn).lower(*args).as_text()
    return DOT.findall(text)


def _assert_highest(dots, what):
    assert dots, f"{what}: expected matrix products in the lowered program"
    low = [d for d in dots if "precision = [HIGHEST, HIGHEST]" not in d]
    assert not low, f"{what}: {len(low)} of {len(dots)} products below full float32:\n" + "\n".join(low)


def test_tactile_step_products_are_full_precision():
    m, rc_, samples, cube = tactile_bench._robot_setup(512)
    st = tactile_bench._random_states(m, rc_, 2, 0)
    cfg = contact_lib.TactileConfig()
    step = jax.vmap(lambda xp, xm, cv, sc: contact_lib.simulate_tactile(samples, cube, xp, xm, cv, sc, cfg))
    _assert_highest(
        _dots(step, *[jnp.asarray(st[k]) for k in ("xpos", "xmat", "cvel", "subtree_com")]), "simulate_tactile"
    )


def test_projection_and_camera_products_are_full_precision():
    rng = np.random.default_rng(0)
    K = jnp.asarray([[200.0, 0, 111.5], [0, 200.0, 111.5], [0, 0, 1]], jnp.float32)
    cams = CameraParams(K[None].repeat(2, 0), jnp.eye(3)[None].repeat(2, 0), jnp.asarray([[0, 0, 1.0]] * 2))
    pts = jnp.asarray(rng.normal(size=(2, 44, 3)), jnp.float32)
    _assert_highest(
        _dots(lambda p: project_points(p, cams.K, cams.R, cams.t, height=224, width=224), pts), "project_points"
    )
    cfg = SaliencyConfig()
    _assert_highest(
        _dots(lambda p, f: saliency_from_contacts(p, f, cams, cfg, image_size=32), pts[0], jnp.ones(44)),
        "saliency_from_contacts",
    )
    xmat = jnp.asarray(np.eye(3)[None].repeat(2, 0).reshape(2, 9), jnp.float32)
    _assert_highest(
        _dots(
            lambda x, r: mujoco_camera_params(x, r, np.array([42.0, 42.0]), width=32, height=32).t,
            jnp.zeros((2, 3)),
            xmat,
        ),
        "mujoco_camera_params",
    )


def test_forward_kinematics_products_are_full_precision():
    chain = kin.KinematicChain.from_mujoco(load_model(get_task("pick_place")))
    q = jnp.zeros((rc.NUM_JOINTS,), jnp.float32)
    _assert_highest(_dots(lambda q: kin.tactile_node_positions(chain, q), q), "tactile_node_positions")
    _assert_highest(_dots(lambda q: kin.site_jacobian(chain, q, rc.PALM_SITE), q), "site_jacobian")


def test_tactile_readings_are_the_same_bits_whatever_the_batch():
    # A sharded env computes touch for each shard's worlds alone: a world's readings must not depend
    # on how many worlds share its vmapped call. XLA:CPU's reduce over a short axis rounds with the
    # batch size (jnp.sum(x * y, -1) of 3-vectors: up to 9.5e-7 apart), hence `precise.dot_last`.
    from rgbs_jax import precise

    x, y = (np.random.default_rng(s).normal(size=(4, 300, 3)).astype(np.float32) for s in (0, 1))
    dot = jax.jit(jax.vmap(precise.dot_last))
    four, one = np.asarray(dot(x, y)), np.concatenate([np.asarray(dot(x[w : w + 1], y[w : w + 1])) for w in range(4)])
    assert four.tobytes() == one.tobytes()
    np.testing.assert_allclose(four, np.sum(x.astype(np.float64) * y, axis=-1), rtol=0, atol=1e-5)
    m, rc_, samples, cube = tactile_bench._robot_setup(512)
    st = tactile_bench._random_states(m, rc_, 4, 0)
    cfg = contact_lib.TactileConfig()
    step = jax.jit(jax.vmap(lambda xp, xm, cv, sc: contact_lib.simulate_tactile(samples, cube, xp, xm, cv, sc, cfg)))
    args = [jnp.asarray(st[k]) for k in ("xpos", "xmat", "cvel", "subtree_com")]
    four = jax.tree_util.tree_leaves(step(*args))
    one = [jax.tree_util.tree_leaves(step(*[a[w : w + 1] for a in args])) for w in range(4)]
    assert max(float(np.max(np.abs(np.asarray(v)))) for v in four) > 0, "the hand should touch the cube"
    for i, v in enumerate(four):
        assert np.asarray(v).tobytes() == np.concatenate([np.asarray(o[i]) for o in one]).tobytes(), i
