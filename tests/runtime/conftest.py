"""A tiny exported policy shared by the runtime tests (exported once per session)."""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

RENDER_SIZE = 67  # stored/rendered image side; the 0.95 eval centre crop gives the fusion's 64
CROP = {"kind": "crop", "crop_ratio": 0.95, "pad": 4}


def _build(tmp_dir):
    from envs.tasks import get_task
    from rgbs_jax.data.normalizer import fit_normalizer
    from rgbs_jax.export import export_policy
    from rgbs_jax.kinematics import KinematicChain
    from rgbs_jax.policy import Policy, tiny_config
    from rgbs_jax.saliency.config import SaliencyConfig
    from rgbs_jax.sim.model import home_qpos, joint_ranges, load_model

    mj_model = load_model(get_task("pick_place"))
    chain = KinematicChain.from_mujoco(mj_model)
    pc = tiny_config("dp", "rgbs", sampler="ddim", num_inference_steps=3)
    policy = Policy(pc)
    T, C, S = pc.obs_horizon, 2, 64
    example = {
        "rgb": jnp.zeros((1, T, C, S, S, 3)),
        "saliency": jnp.zeros((1, T, C, S, S)),
        "proprio": jnp.zeros((1, T, 22)),
        "tactile": jnp.zeros((1, T, 44)),
    }
    # Random "trained" weights with the init's structure (eval_shape: no slow eager init). Every
    # weight is non-zero, so the saliency stem (zero at init) makes the tactile channel count.
    shapes = jax.eval_shape(policy.init, jax.random.PRNGKey(0), example)
    leaves, tree = jax.tree_util.tree_flatten_with_path(shapes)
    keys = jax.random.split(jax.random.PRNGKey(1), len(leaves))
    filled = []
    for (path, x), k in zip(leaves, keys):
        noise = 0.2 * jax.random.normal(k, x.shape, x.dtype)
        filled.append(noise + 1.0 if "scale" in jax.tree_util.keystr(path) else noise)
    variables = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(shapes), filled)
    rs = np.random.default_rng(0)
    home = home_qpos(mj_model)[:22]
    data = {
        "proprio": (home + rs.normal(0, 0.3, (200, 22))).astype(np.float32),
        "action": (home + rs.normal(0, 0.3, (200, 22))).astype(np.float32),
        "tactile": rs.uniform(0, 3, (200, 44)).astype(np.float32),
    }
    normalizer = fit_normalizer(data)
    saliency = SaliencyConfig()
    path = str(tmp_dir / "policy.rgbs")
    manifest = export_policy(
        pc,
        variables,
        normalizer,
        task="pick_place",
        saliency_config=saliency,
        image_size=RENDER_SIZE,
        camera_names=("front", "side"),
        kinematic_chain=chain,
        out_path=path,
        augment=CROP,
        constant_sigma=6.0,
        joint_ranges=joint_ranges(mj_model),
    )
    return types.SimpleNamespace(
        path=path,
        manifest=manifest,
        policy=policy,
        variables=variables,
        normalizer=normalizer,
        saliency=saliency,
        chain=chain,
        mj_model=mj_model,
        config=pc,
        home=home,
    )


@pytest.fixture(scope="session")
def exported(tmp_path_factory):
    return _build(tmp_path_factory.mktemp("export"))
