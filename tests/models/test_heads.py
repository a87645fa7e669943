"""Every registered policy head: shapes under jit for several T_o, config validation, overfitting a
tiny fixed batch, and head-specific contracts (ACT padding mask and prior-mean inference)."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from rgbs_jax.models import heads
from rgbs_jax.models.act import ACTConfig
from rgbs_jax.models.bc_mlp import BCMLPConfig
from rgbs_jax.models.diffusion import DiffusionConfig

A, P, D_G = 3, 5, 12

TINY = {
    "dp": dict(action_dim=A, horizon=8, down_dims=(16, 32), step_embed_dim=16, num_train_timesteps=20),
    "act": dict(
        action_dim=A,
        horizon=8,
        dim_model=32,
        n_heads=4,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_vae_encoder_layers=1,
        latent_dim=4,
    ),
    "bc_mlp": dict(action_dim=A, horizon=2, feature_dim=16, hidden_dims=(32, 32)),
}


def _inputs(name, B, t_o, seed=0):
    k = jax.random.split(jax.random.key(seed), 3)
    h = TINY[name]["horizon"]
    g = jax.random.normal(k[0], (B, t_o, D_G))
    proprio = jax.random.normal(k[1], (B, t_o, P))
    actions = jnp.tanh(jax.random.normal(k[2], (B, h, A)))
    return g, proprio, actions


def test_registry_lists_the_three_heads():
    assert set(heads.head_names()) == {"dp", "act", "bc_mlp"}
    assert set(TINY) == set(heads.head_names())  # a new head needs a tiny config here
    for name in heads.head_names():
        cfg = heads.head_config(name)
        assert heads.make_head(name, cfg).name == name
    with pytest.raises(ValueError, match="name='gpt'"):
        heads.make_head("gpt")
    with pytest.raises(TypeError, match="ACTConfig"):
        heads.make_head("act", DiffusionConfig())


def test_paper_defaults():
    dp, act, bc = DiffusionConfig(), ACTConfig(), BCMLPConfig()
    assert (
        dp.horizon,
        dp.down_dims,
        dp.kernel_size,
        dp.n_groups,
        dp.step_embed_dim,
        dp.num_train_timesteps,
        dp.beta_schedule,
        dp.prediction_type,
        dp.clip_sample,
    ) == (24, (512, 1024, 2048), 5, 8, 128, 100, "squaredcos_cap_v2", "epsilon", True)
    assert (
        act.horizon,
        act.dim_model,
        act.n_heads,
        act.n_encoder_layers,
        act.n_decoder_layers,
        act.dim_feedforward,
        act.latent_dim,
        act.kl_weight,
        act.dropout,
    ) == (16, 512, 8, 4, 1, 3200, 32, 10.0, 0.1)
    assert (bc.horizon, bc.feature_dim, bc.hidden_dims, bc.dropout) == (1, 256, (512, 256), 0.1)


def _check_jit_shapes_finite(name, t_o):
    head = heads.make_head(name, heads.head_config(name, **TINY[name]))
    B = 3
    g, proprio, actions = _inputs(name, B, t_o)

    @jax.jit  # init, loss, gradient and sampling in one compiled function
    def run(g, proprio, actions, rng):
        k0, k1, k2 = jax.random.split(rng, 3)
        v = head.init(k0, g, actions, proprio=proprio)
        (loss, metrics), grads = jax.value_and_grad(
            lambda v: head.loss(v, g, actions, k1, True, proprio=proprio), has_aux=True
        )(v)
        return loss, metrics, grads, head.sample(v, g, k2, proprio=proprio)

    loss, metrics, grads, out = run(g, proprio, actions, jax.random.key(1))
    assert loss.shape == () and bool(jnp.isfinite(loss))
    assert all(m.shape == () and bool(jnp.isfinite(m)) for m in metrics.values())
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)
    assert any(float(jnp.abs(x).max()) > 0 for x in leaves)
    assert out.shape == (B, TINY[name]["horizon"], A)
    assert bool(jnp.all(jnp.isfinite(out)))
    if name == "dp":  # clip_sample: the last step returns the clipped x0 estimate
        assert float(jnp.abs(out).max()) <= 1.0 + 1e-5


@pytest.mark.parametrize("name", heads.head_names())
def test_jit_shapes_finite(name):
    _check_jit_shapes_finite(name, 5)


# T_o = 1 is also exercised (eagerly) by the overfit tests below.
@pytest.mark.slow
@pytest.mark.parametrize("name", heads.head_names())
@pytest.mark.parametrize("t_o", [1, 2])
def test_jit_shapes_finite_more_t_o(name, t_o):
    _check_jit_shapes_finite(name, t_o)


@pytest.mark.parametrize("name", heads.head_names())
def test_bad_inputs_are_refused(name):
    head = heads.make_head(name, heads.head_config(name, **TINY[name]))
    g, proprio, actions = _inputs(name, 2, 1)
    v = None  # shapes are checked before the variables are touched
    with pytest.raises(ValueError, match="actions.shape"):
        head.loss(v, g, actions[:, :1, :2], jax.random.key(0), proprio=proprio)
    with pytest.raises(ValueError, match="g.shape"):
        head.sample(v, g[:, 0], jax.random.key(0), proprio=proprio)
    if name == "act":
        with pytest.raises(ValueError, match="proprio=None"):
            head.sample(v, g, jax.random.key(0))


@pytest.mark.parametrize(
    "cls,kw,match",
    [
        (DiffusionConfig, dict(horizon=10), r"horizon=10 and down_dims=\(512, 1024, 2048\)"),
        (DiffusionConfig, dict(down_dims=(12, 24)), "n_groups=8"),
        (DiffusionConfig, dict(kernel_size=4), "kernel_size=4"),
        (DiffusionConfig, dict(sampler="euler"), "sampler='euler'"),
        (DiffusionConfig, dict(num_inference_steps=0), "num_inference_steps=0"),
        (DiffusionConfig, dict(num_inference_steps=101), "num_inference_steps=101"),
        (DiffusionConfig, dict(beta_schedule="cosine"), "beta_schedule='cosine'"),
        (DiffusionConfig, dict(prediction_type="v_prediction"), "prediction_type='v_prediction'"),
        (DiffusionConfig, dict(down_dims=()), r"down_dims=\(\)"),
        (DiffusionConfig, dict(action_dim=0), "action_dim=0"),
        (ACTConfig, dict(dim_model=30, n_heads=8), "dim_model=30 and n_heads=8"),
        (ACTConfig, dict(dropout=1.0), "dropout=1.0"),
        (ACTConfig, dict(kl_weight=-1.0), "kl_weight=-1.0"),
        (ACTConfig, dict(horizon=2.5), "horizon=2.5"),
        (BCMLPConfig, dict(hidden_dims=(512, 0)), r"hidden_dims=\(512, 0\)"),
        (BCMLPConfig, dict(feature_dim=True), "feature_dim=True"),
    ],
)
def test_config_validation(cls, kw, match):
    with pytest.raises(ValueError, match=match):
        cls(**kw)


@pytest.mark.parametrize("name", heads.head_names())
def test_config_dict_roundtrip(name):
    cfg = heads.head_config(name, **TINY[name])
    d = cfg.to_dict()
    import json

    back = heads.head_config_from_dict(name, json.loads(json.dumps(d)))
    assert back == cfg
    with pytest.raises(ValueError, match="unknown field"):
        heads.head_config_from_dict(name, {**d, "bogus": 1})


# --- overfitting a fixed batch ------------------------------------------------------------------


def _overfit(name, steps, lr, cfg_over=None):
    cfg = heads.head_config(name, **{**TINY[name], **(cfg_over or {})})
    head = heads.make_head(name, cfg)
    g, proprio, actions = _inputs(name, 4, 1, seed=7)
    v = head.init(jax.random.key(0), g, actions, proprio=proprio)
    opt = optax.adam(lr)
    state = opt.init(v["params"])

    def loss_of(params, rng):
        return head.loss({**v, "params": params}, g, actions, rng, True, proprio=proprio)[0]

    @jax.jit
    def run(params, state, rng):
        def step(carry, key):
            params, state = carry
            loss, grads = jax.value_and_grad(loss_of)(params, key)
            updates, state = opt.update(grads, state, params)
            return (optax.apply_updates(params, updates), state), loss

        (params, state), losses = jax.lax.scan(step, (params, state), jax.random.split(rng, steps))
        return params, losses

    params, losses = run(v["params"], state, jax.random.key(1))
    return head, {**v, "params": params}, np.asarray(losses), (g, proprio, actions)


def test_bc_mlp_overfits():
    head, v, losses, (g, proprio, actions) = _overfit("bc_mlp", 300, 3e-3, dict(dropout=0.0))
    assert losses[-20:].mean() < losses[:5].mean() / 100, (losses[:5], losses[-20:])
    pred = head.sample(v, g, jax.random.key(0))
    np.testing.assert_allclose(np.asarray(pred), np.asarray(actions), atol=0.05)


def test_act_overfits():
    head, v, losses, (g, proprio, actions) = _overfit("act", 500, 1e-3, dict(dropout=0.0))
    assert losses[-20:].mean() < losses[:5].mean() / 100, (losses[:5], losses[-20:])
    # Inference (z = prior mean) reproduces the memorized chunks.
    pred = head.sample(v, g, jax.random.key(0), proprio=proprio)
    assert float(jnp.abs(pred - actions).mean()) < 0.1


def test_dp_overfits_and_samples_the_memorized_chunks():
    head, v, losses, (g, proprio, actions) = _overfit("dp", 1500, 3e-3)
    # Epsilon regression keeps an irreducible part at the noisiest steps; on 4 fixed chunks the
    # loss must still fall a lot from its ~1 start.
    assert losses[-50:].mean() < losses[:5].mean() / 10, (losses[:5], losses[-50:])
    # Both samplers must land near the memorized chunk of each condition; the yardstick is the
    # error of predicting the batch-mean chunk (~0.47). DDIM (10 of 20 steps) is deterministic and
    # coarser, so it is held to a looser bound.
    baseline = float(jnp.abs(actions - actions.mean(0)).mean())
    for sampler, n, frac in (("ddpm", None, 0.25), ("ddim", 10, 0.6)):
        h = heads.make_head("dp", dataclasses.replace(head.config, sampler=sampler, num_inference_steps=n))
        pred = jax.jit(h.sample)(v, g, jax.random.key(3))
        assert pred.shape == actions.shape
        err = float(jnp.abs(pred - actions).mean())
        assert err < frac * baseline, (sampler, err, baseline)


# --- head-specific contracts --------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _act_no_dropout():
    head = heads.make_head("act", heads.head_config("act", **{**TINY["act"], "dropout": 0.0}))
    g, proprio, actions = _inputs("act", 2, 1)
    v = head.init(jax.random.key(0), g, actions, proprio=proprio)
    return head, v, g, proprio, actions


def test_act_padding_mask_hides_padded_actions():
    head, v, g, proprio, actions = _act_no_dropout()
    pad = jnp.zeros((2, 8), bool).at[:, 5:].set(True)
    changed = actions.at[:, 5:].set(9.0)
    # train=True: the CVAE encoder sees the actions (through its key-padding mask).
    f = jax.jit(lambda a, pad: head.loss(v, g, a, jax.random.key(4), True, proprio=proprio, action_is_pad=pad))
    l0, m0 = f(actions, pad)
    l1, m1 = f(changed, pad)
    np.testing.assert_allclose(float(l0), float(l1), rtol=1e-5)  # padded steps are invisible
    np.testing.assert_allclose(float(m0["kl"]), float(m1["kl"]), rtol=1e-5)
    l2, _ = f(changed, jnp.zeros_like(pad))
    assert abs(float(l2) - float(l0)) > 1e-3  # ...but only when masked


def test_act_inference_uses_prior_mean_and_is_deterministic():
    head, v, g, proprio, actions = _act_no_dropout()
    a1 = head.sample(v, g, jax.random.key(1), proprio=proprio)
    a2 = head.sample(v, g, jax.random.key(2), proprio=proprio)
    np.testing.assert_array_equal(np.asarray(a1), np.asarray(a2))
    # Training path with the posterior forced to N(0, ~0): z ~ 0, so it must match inference.
    L = TINY["act"]["latent_dim"]
    forced = jax.tree_util.tree_map(lambda x: x, v)
    forced["params"]["vae_latent_proj"] = {
        "kernel": jnp.zeros_like(v["params"]["vae_latent_proj"]["kernel"]),
        "bias": jnp.concatenate([jnp.zeros(L), jnp.full(L, -60.0)]),
    }
    pred, (mu, logvar) = head.module.apply(
        forced, g, proprio[:, -1], actions, train=True, rngs={"latent": jax.random.key(5)}
    )
    np.testing.assert_allclose(np.asarray(mu), 0.0)
    np.testing.assert_allclose(np.asarray(pred), np.asarray(a1), rtol=1e-5, atol=1e-5)
    # ...and the unforced posterior changes the output (the latent is used).
    pred_u, _ = head.module.apply(v, g, proprio[:, -1], actions, train=True, rngs={"latent": jax.random.key(5)})
    assert float(jnp.abs(pred_u - a1).max()) > 1e-4


def test_act_kl_matches_closed_form():
    head, v, g, proprio, actions = _act_no_dropout()
    _, (mu, logvar) = head.module.apply(v, g, proprio[:, -1], actions, train=True, rngs={"latent": jax.random.key(0)})
    mu, logvar = np.asarray(mu, np.float64), np.asarray(logvar, np.float64)
    var = np.exp(logvar)
    ref_kl = np.mean(np.sum(0.5 * (var + mu**2 - 1 - logvar), axis=-1))  # KL(N(mu,var)||N(0,1))
    _, m = head.loss(v, g, actions, jax.random.key(0), True, proprio=proprio)
    np.testing.assert_allclose(float(m["kl"]), ref_kl, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(float(m["loss"]), float(m["l1"]) + 10.0 * ref_kl, rtol=1e-4)
    _, m_eval = head.loss(v, g, actions, jax.random.key(0), False, proprio=proprio)
    assert float(m_eval["kl"]) == 0.0


def test_act_decoder_input_query_pos_gives_each_chunk_position_its_own_stream():
    """With the DETR decoder input (zeros) the chunk positions differ only through which memory
    tokens they attend to: when the memory's tokens are all alike (here: input projections and
    encoder positions zeroed, so every encoder token is the same LayerNorm bias), all positions
    predict the same action, whatever the query positions. With decoder_input="query_pos" they do not."""
    g, proprio, actions = _inputs("act", 2, 1)
    outs = {}
    for kind in ("zeros", "query_pos"):
        head = heads.make_head(
            "act", heads.head_config("act", **{**TINY["act"], "dropout": 0.0, "decoder_input": kind})
        )
        v = head.init(jax.random.key(0), g, actions, proprio=proprio)
        p = dict(v["params"])
        for name in ("latent_proj", "proprio_proj", "g_proj"):
            p[name] = jax.tree_util.tree_map(jnp.zeros_like, p[name])
        p["encoder_pos"] = jnp.zeros_like(p["encoder_pos"])
        outs[kind] = np.asarray(head.sample({"params": p}, g, jax.random.key(1), proprio=proprio))
    spread = {k: float(np.abs(o - o[:, :1]).max()) for k, o in outs.items()}
    assert spread["zeros"] < 1e-5 and spread["query_pos"] > 1e-2, spread
    assert ACTConfig().decoder_input == "zeros"  # the references' default
    with pytest.raises(ValueError, match="decoder_input"):
        ACTConfig(decoder_input="ones")


@pytest.mark.parametrize(
    "sampler,eta",
    [
        ("ddpm", 0.0),
        pytest.param("ddim", 0.0, marks=pytest.mark.slow),
        pytest.param("ddim", 0.5, marks=pytest.mark.slow),
    ],
)
def test_dp_noise_given_as_input_gives_the_keyed_actions(sampler, eta):
    """`sample(noise=sampler_noise(rng))` (the ONNX export's path: the noise is an input) gives
    `sample(rng)`'s actions; DDIM with eta = 0 draws only the start; wrong noise is refused."""
    cfg = DiffusionConfig(**TINY["dp"], sampler=sampler, num_inference_steps=4, ddim_eta=eta)
    head = heads.make_head("dp", cfg)
    g, proprio, actions = _inputs("dp", 2, 2)
    v = head.init(jax.random.key(0), g, actions, proprio=proprio)
    rng = jax.random.key(7)
    noise = head.sampler_noise(rng, 2)
    assert set(noise) == ({"init"} if (sampler, eta) == ("ddim", 0.0) else {"init", "steps"})
    assert noise["init"].shape == (2, 8, A)
    if "steps" in noise:
        assert noise["steps"].shape == (4, 2, 8, A)
    keyed = jax.jit(head.sample)(v, g, rng, proprio=proprio)
    with_noise = jax.jit(lambda v, g, n: head.sample(v, g, None, proprio=proprio, noise=n))
    given = with_noise(v, g, noise)
    np.testing.assert_allclose(given, keyed, atol=1e-6)
    other = with_noise(v, g, head.sampler_noise(jax.random.key(8), 2))
    assert np.abs(np.asarray(other) - np.asarray(keyed)).max() > 1e-3
    with pytest.raises(ValueError, match="noise must be"):
        head.sample(v, g, None, proprio=proprio, noise={"init": noise["init"][:1]})
    for name in ("act", "bc_mlp"):  # deterministic heads draw nothing
        assert heads.make_head(name, heads.head_config(name).__class__(**TINY[name])).sampler_noise(rng, 2) == {}
