"""DP execution options change how the network is compiled, not its result:
`DiffusionConfig.sampler_unroll` (steps per iteration of the sampling loop) and
`DiffusionConfig.conv1d` (the U-Net's convolutions through lax or as patches x kernel)."""

import dataclasses

import jax
import numpy as np
import pytest

from rgbs_jax.models import fusion as F
from rgbs_jax.policy import Policy, tiny_config


@pytest.mark.parametrize("sampler,steps,unroll", [("ddim", 4, 4), pytest.param("ddpm", 6, 3, marks=pytest.mark.slow)])
def test_unrolled_loop_gives_the_same_actions(sampler, steps, unroll):
    pc = tiny_config("dp", "rgbs").with_sampler(sampler, steps)
    obs = F.example_obs(pc.fusion, batch=2, obs_steps=pc.obs_horizon)
    v = Policy(pc).init(jax.random.PRNGKey(0), obs)
    key = jax.random.PRNGKey(1)
    a = jax.jit(Policy(pc).predict_action_chunk)(v, obs, key)
    pu = pc.replace(head_config=dataclasses.replace(pc.head_config, sampler_unroll=unroll))
    b = jax.jit(Policy(pu).predict_action_chunk)(v, obs, key)
    np.testing.assert_allclose(
        np.asarray(a), np.asarray(b), atol=1e-5
    )  # XLA fuses the unrolled steps differently: float rounding only


def test_sampler_unroll_is_validated():
    hc = tiny_config("dp", "rgbs").head_config
    with pytest.raises(ValueError, match="sampler_unroll"):
        dataclasses.replace(hc, sampler_unroll=0)


def test_conv1d_patches_same_parameters_and_output():
    import jax.numpy as jnp

    from rgbs_jax.models.unet1d import ConditionalUnet1D

    kw = dict(input_dim=5, down_dims=(16, 32, 64), kernel_size=5, n_groups=8, step_embed_dim=16)
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 8, 5))
    t, g = jnp.array([0, 7, 50]), jax.random.normal(jax.random.PRNGKey(1), (3, 12))
    xla, patches = ConditionalUnet1D(**kw), ConditionalUnet1D(**kw, conv1d="patches")
    v = xla.init(jax.random.PRNGKey(2), x, t, g)
    v2 = patches.init(jax.random.PRNGKey(2), x, t, g)
    assert jax.tree_util.tree_structure(v) == jax.tree_util.tree_structure(v2)
    a, b = xla.apply(v, x, t, g), patches.apply(v, x, t, g)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="conv1d"):
        dataclasses.replace(tiny_config("dp", "rgbs").head_config, conv1d="cudnn")


def test_film_tables_reproduce_the_blocks_projections():
    """film_tables' step part + observation part = each block's own FiLM projection of
    Mish(concat(step embedding, condition)) (the split of W into its step and condition rows)."""
    import jax.numpy as jnp

    from rgbs_jax.models.unet1d import ConditionalUnet1D, film_tables

    m = ConditionalUnet1D(input_dim=5, down_dims=(16, 32, 64), kernel_size=5, n_groups=8, step_embed_dim=16)
    x = jax.random.normal(jax.random.PRNGKey(0), (3, 8, 5))
    g = jax.random.normal(jax.random.PRNGKey(1), (3, 12))
    v = m.init(jax.random.PRNGKey(2), x, jnp.zeros((3,), jnp.int32), g)
    ts = jnp.array([90, 41, 7, 0])
    per_step, per_obs = film_tables(m, v["params"], ts, g)
    assert set(per_step) == {k for k in v["params"] if "cond_encoder" in v["params"][k]} and len(per_step) == 12
    for i, t in enumerate(ts):
        film = {k: per_step[k][i][None] + per_obs[k] for k in per_step}
        a = m.apply(v, x, jnp.full((3,), t), g)
        b = m.apply(v, x, None, None, film=film)
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-5, rtol=1e-5)


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_hoisted_conditioning_gives_the_same_actions(dtype):
    """The same actions as the in-loop FiLM: to float32 rounding in float32; in bfloat16 (one
    more rounding, of the two parts' sum) as close to the float32 actions as bfloat16 itself is."""
    p32 = tiny_config("dp", "rgbs").with_sampler("ddim", 4)
    pc = p32 if dtype == "float32" else p32.with_dtype(dtype)
    obs = F.example_obs(pc.fusion, batch=2, obs_steps=pc.obs_horizon)
    v = Policy(pc).init(jax.random.PRNGKey(0), obs)
    key = jax.random.PRNGKey(1)
    a = np.asarray(jax.jit(Policy(pc).predict_action_chunk)(v, obs, key))
    ph = pc.replace(head_config=dataclasses.replace(pc.head_config, hoist_conditioning=True))
    b = np.asarray(jax.jit(Policy(ph).predict_action_chunk)(v, obs, key))
    err = float(np.abs(a - b).max())
    if dtype == "float32":
        assert err <= 1e-5, err
    else:
        ref = np.asarray(jax.jit(Policy(p32).predict_action_chunk)(v, obs, key))
        own, hoisted = float(np.abs(a - ref).max()), float(np.abs(b - ref).max())
        print(f"bf16 vs f32 {own:.3g}, hoisted bf16 vs f32 {hoisted:.3g}, hoisted vs not {err:.3g}")
        assert hoisted <= 1.5 * own + 1e-3
    with pytest.raises(ValueError, match="hoist_conditioning"):
        dataclasses.replace(pc.head_config, hoist_conditioning="yes")
