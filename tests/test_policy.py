"""Policy = fusion + head: config validation and JSON round trip, the action-slicing contract, the
pure jit-able entry points (with a stand-in fusion and with the real "rgbs" fusion), training."""

import json

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from rgbs_jax import policy as P
from rgbs_jax.models import heads
from rgbs_jax.models.fusion import example_obs


class StandInFusion(nn.Module):
    """Test-only fusion: an MLP on [proprio, tactile] per step -> g (B, T_o, 16)."""

    @nn.compact
    def __call__(self, obs, *, train):
        x = jnp.concatenate([obs["proprio"], obs["tactile"]], axis=-1)
        x = nn.Dense(16)(x)
        x = nn.Dropout(0.1, deterministic=not train)(nn.relu(x))
        return nn.Dense(16)(x)


def _obs(B, t_o, seed=0):
    k1, k2 = jax.random.split(jax.random.key(seed))
    return {"proprio": jnp.tanh(jax.random.normal(k1, (B, t_o, 22))), "tactile": jax.random.uniform(k2, (B, t_o, 44))}


def _tiny(head, **over):
    # The tiny heads with a stand-in fusion (config.fusion None).
    return P.tiny_config(head, fusion=None, **over)


# --- config -------------------------------------------------------------------------------------


def test_paper_configs_follow_table_6():
    for head, (t_o, h, n) in {"dp": (5, 24, 16), "act": (1, 16, 8), "bc_mlp": (1, 1, 1)}.items():
        c = P.paper_config(head)
        assert (c.obs_horizon, c.action_horizon, c.n_action_steps) == (t_o, h, n)
        assert c.head_config.horizon == h and c.action_dim == 22
        assert c.fusion.name == "rgbs" and c.fusion.image_size == (224, 224)
    assert P.paper_config("dp").head_config.down_dims == (512, 1024, 2048)


@pytest.mark.parametrize(
    "kw,match",
    [
        (dict(head="gpt"), "head='gpt'"),
        (dict(obs_horizon=0), "obs_horizon=0"),
        (
            dict(obs_horizon=5, action_horizon=16, n_action_steps=16, head_config=heads.head_config("dp", horizon=16)),
            "obs_horizon - 1 \\+ n_action_steps = 20",
        ),
        (
            dict(action_horizon=16, n_action_steps=8, head_config=heads.head_config("dp")),
            "action_horizon=16 and head_config.horizon=24",
        ),
    ],
)
def test_policy_config_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        P.PolicyConfig(**{"fusion": None, **kw})


def test_policy_config_type_errors():
    with pytest.raises(TypeError, match="ACTConfig"):
        P.PolicyConfig(fusion=None, head="act", head_config=heads.head_config("dp"), action_horizon=24)
    with pytest.raises(TypeError, match="fusion must be a FusionConfig"):
        P.PolicyConfig(fusion={"name": "rgbs"})


@pytest.mark.parametrize("head", ["dp", "act", "bc_mlp"])
def test_policy_config_json_roundtrip(head):
    for cfg in (P.paper_config(head, fusion="cross_attn"), P.tiny_config(head), _tiny(head)):
        s = cfg.to_json()
        back = P.PolicyConfig.from_json(s)
        assert back == cfg
        assert json.loads(back.to_json()) == json.loads(s)
    with pytest.raises(ValueError, match="unknown field"):
        P.PolicyConfig.from_dict({**cfg.to_dict(), "lr": 1e-4})


# --- stand-in fusion: the pure entry points -------------------------------------------------------


@pytest.mark.parametrize("head", ["dp", "act", "bc_mlp"])
def test_entry_points_jit(head):
    cfg = _tiny(head)
    pol = P.Policy(cfg, StandInFusion())
    B, t_o = 3, cfg.obs_horizon
    obs = _obs(B, t_o)
    v = pol.init(jax.random.key(0), obs)
    assert set(v) == {"fusion", "head"}
    actions = jnp.tanh(jax.random.normal(jax.random.key(1), (B, cfg.action_horizon, 22)))
    batch = {"obs": obs, "action": actions}
    loss, metrics = jax.jit(pol.compute_loss)(v, batch, jax.random.key(2))
    assert loss.shape == () and bool(jnp.isfinite(loss)) and "loss" in metrics
    both = jax.jit(lambda v, o, r: (pol.predict_action_chunk(v, o, r), pol.predict_full_chunk(v, o, r)))
    chunk, full = both(v, obs, jax.random.key(3))
    assert chunk.shape == (B, cfg.n_action_steps, 22)
    assert bool(jnp.all(jnp.isfinite(chunk)))
    # The executed chunk is the predicted window from index T_o - 1 (same rng -> same window).
    s = t_o - 1
    np.testing.assert_array_equal(np.asarray(chunk), np.asarray(full[:, s : s + cfg.n_action_steps]))
    # Parameter helpers.
    params = P.Policy.params_of(v)
    assert P.count_params(params) == P.count_params(v)  # no non-param collections here
    v2 = P.Policy.with_params(v, jax.tree_util.tree_map(jnp.zeros_like, params))
    assert P.count_params(v2) == P.count_params(v)
    assert all(jax.tree_util.tree_leaves(pol.trainable_mask(params)))


def test_dp_window_starts_at_first_obs_step():
    cfg = _tiny("dp")
    assert (cfg.obs_horizon, cfg.action_horizon, cfg.n_action_steps, cfg.action_start) == (2, 8, 4, 1)


def test_bad_batches_are_refused():
    cfg = _tiny("bc_mlp")
    pol = P.Policy(cfg, StandInFusion())
    obs = _obs(2, 1)
    with pytest.raises(ValueError, match="obs_horizon=1"):
        pol.predict_action_chunk(None, _obs(2, 3), jax.random.key(0))
    with pytest.raises(ValueError, match="batch needs key 'action'"):
        pol.compute_loss(None, {"obs": obs}, jax.random.key(0))
    with pytest.raises(ValueError, match=r"batch\['action'\]"):
        pol.compute_loss(None, {"obs": obs, "action": jnp.zeros((2, 4, 22))}, jax.random.key(0))
    with pytest.raises(ValueError, match="pass fusion_module"):
        P.Policy(cfg)


def test_training_through_compute_loss_reduces_loss():
    cfg = _tiny("bc_mlp", dropout=0.0)
    pol = P.Policy(cfg, StandInFusion())
    obs = _obs(8, 1, seed=3)
    target = jnp.tanh(jax.random.normal(jax.random.key(9), (8, 1, 22)))
    batch = {"obs": obs, "action": target}
    v = pol.init(jax.random.key(0), obs)
    opt = optax.adam(3e-3)
    params = P.Policy.params_of(v)

    @jax.jit
    def train(params, rng):
        def step(carry, key):
            params, state = carry
            (loss, _), g = jax.value_and_grad(
                lambda p: pol.compute_loss(P.Policy.with_params(v, p), batch, key), has_aux=True
            )(params)
            u, state = opt.update(g, state, params)
            return (optax.apply_updates(params, u), state), loss

        return jax.lax.scan(step, (params, opt.init(params)), jax.random.split(rng, 300))

    (params, _), losses = train(params, jax.random.key(1))
    assert float(losses[-10:].mean()) < float(losses[:3].mean()) / 20


# --- the real fusion ------------------------------------------------------------------------------


def _real_end_to_end(head, fusion="rgbs"):
    cfg = P.tiny_config(head, fusion=fusion)
    cfg = cfg.replace(fusion=cfg.fusion.replace(num_cameras=1))
    pol = P.make_policy(cfg)
    B = 2
    obs = example_obs(cfg.fusion, B, cfg.obs_horizon)
    k = jax.random.split(jax.random.key(0), 3)
    obs["rgb"] = jax.random.uniform(k[0], obs["rgb"].shape)
    sal = jnp.zeros(obs["saliency"].shape).at[..., 20:30, 20:30].set(1.0)  # a contact blob
    obs["saliency"] = sal
    obs["proprio"] = jnp.tanh(jax.random.normal(k[1], obs["proprio"].shape))
    v = P.init_policy(cfg, jax.random.key(1), obs)
    batch = {"obs": obs, "action": jnp.tanh(jax.random.normal(k[2], (B, cfg.action_horizon, 22)))}
    (loss, metrics), grads = jax.jit(
        jax.value_and_grad(
            lambda p: pol.compute_loss(P.Policy.with_params(v, p), batch, jax.random.key(2)), has_aux=True
        )
    )(P.Policy.params_of(v))
    assert bool(jnp.isfinite(loss))
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in leaves)
    # Gradient reaches the fusion (the visual trunk) as well as the head.
    assert max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(grads["fusion"])) > 0
    assert max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(grads["head"])) > 0
    chunk = jax.jit(pol.predict_action_chunk)(v, obs, jax.random.key(3))
    assert chunk.shape == (B, cfg.n_action_steps, 22) and bool(jnp.all(jnp.isfinite(chunk)))
    return cfg, v


def test_real_rgbs_fusion_with_dp_end_to_end():
    cfg, v = _real_end_to_end("dp")
    assert cfg.fusion.name == "rgbs"
    assert P.PolicyConfig.from_json(cfg.to_json()) == cfg


@pytest.mark.slow
@pytest.mark.parametrize("head", ["act", "bc_mlp"])
def test_real_rgbs_fusion_with_other_heads(head):
    _real_end_to_end(head)


@pytest.mark.slow
def test_real_cross_attn_fusion_with_dp():
    _real_end_to_end("dp", fusion="cross_attn")  # a fusion with dropout


# --- temporal ensembling (ACT) -------------------------------------------------------------------


def _offline_ensemble(windows, m):
    """The original ACT's evaluation loop (imitate_episodes.py, temporal_agg): every prediction
    written into an all_time_actions table, the populated ones for step t averaged with
    exp(-m i) weights, i = 0 the oldest."""
    T, H, A = windows.shape
    table = np.full((T, T + H, A), np.nan)
    out = []
    for t in range(T):
        table[t, t : t + H] = windows[t]
        preds = table[:, t]
        preds = preds[~np.isnan(preds[:, 0])]  # oldest first
        w = np.exp(-m * np.arange(len(preds)))
        out.append((w[:, None] * preds).sum(0) / w.sum())
    return np.stack(out)


@pytest.mark.parametrize("m", [0.01, 0.5, 0.0, -0.2])
def test_temporal_ensemble_equals_the_original_acts_loop(m):
    T, H, A = 12, 5, 3
    windows = np.random.default_rng(0).normal(size=(T, H, A)).astype(np.float32)
    state = P.temporal_ensemble_init(2, H, A)
    step = jax.jit(P.temporal_ensemble_step, static_argnums=2)
    got = []
    for t in range(T):
        batch = jnp.stack([jnp.asarray(windows[t]), jnp.asarray(windows[t]) * 2])  # two worlds
        state, action = step(state, batch, m)
        got.append(np.asarray(action))
    got = np.stack(got)  # (T, 2, A)
    want = _offline_ensemble(windows.astype(np.float64), m)
    np.testing.assert_allclose(got[:, 0], want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got[:, 1], 2 * want, rtol=1e-5, atol=1e-5)
    assert not np.allclose(want, windows[:, 0])  # the ensemble is not the newest
    with pytest.raises(ValueError, match="window_actions"):
        P.temporal_ensemble_step(state, jnp.zeros((2, H + 1, A)), m)


def test_temporal_ensemble_option_of_the_act_policy():
    small = dict(
        dim_model=8, n_heads=2, dim_feedforward=16, n_encoder_layers=1, n_vae_encoder_layers=1, latent_dim=2
    )  # ACT's compilation dominates this test: the smallest transformer
    pc = _tiny("act", temporal_ensemble_coeff=0.01, **small)
    pol = P.Policy(pc, StandInFusion())
    assert (
        pol.temporal_ensemble_coeff == 0.01 and P.Policy(_tiny("act"), StandInFusion()).temporal_ensemble_coeff is None
    )
    v = pol.init(jax.random.key(0), _obs(2, 1))
    both = jax.jit(lambda v, o, k: (pol.predict_ensemble_window(v, o, k), pol.predict_action_chunk(v, o, k)))
    win, chunk = both(v, _obs(2, 1), jax.random.key(1))
    assert win.shape == (2, pc.action_horizon - pc.action_start, 22)
    np.testing.assert_allclose(win[:, : pc.n_action_steps], chunk, rtol=1e-6)
    assert P.PolicyConfig.from_json(pc.to_json()) == pc
    with pytest.raises(ValueError, match="temporal_ensemble_coeff"):
        heads.head_config("act", temporal_ensemble_coeff="0.01")


def test_temporal_ensemble_option_of_the_chunked_bc_mlp_policy():
    """BC-MLP with a chunk takes the same evaluation option as ACT: the window it averages is its
    prediction from the current step on, whose first n_action_steps are the queue's chunk."""
    pc = _tiny("bc_mlp", horizon=16, temporal_ensemble_coeff=0.01).replace(action_horizon=16, n_action_steps=8)
    pol = P.Policy(pc, StandInFusion())
    assert pol.temporal_ensemble_coeff == 0.01
    assert P.Policy(_tiny("bc_mlp"), StandInFusion()).temporal_ensemble_coeff is None
    v = pol.init(jax.random.key(0), _obs(2, 1))
    both = jax.jit(lambda v, o, k: (pol.predict_ensemble_window(v, o, k), pol.predict_action_chunk(v, o, k)))
    win, chunk = both(v, _obs(2, 1), jax.random.key(1))
    assert win.shape == (2, 16, 22)
    np.testing.assert_allclose(win[:, :8], chunk, rtol=1e-6)
    assert P.PolicyConfig.from_json(pc.to_json()) == pc
    for bad in ("0.01", True, float("nan")):
        with pytest.raises(ValueError, match="BCMLPConfig.temporal_ensemble_coeff"):
            heads.head_config("bc_mlp", temporal_ensemble_coeff=bad)
