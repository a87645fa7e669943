"""VT-CLIP pretraining (loss, windows, train step) and its hand-over to the ``clip`` fusion."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from rgbs_jax.models.clip import (
    VTClip,
    clip_loss,
    graft_vtclip,
    init_clip_state,
    make_clip_train_step,
    tactile_windows,
)
from rgbs_jax.models.fusion import FusionConfig, make_fusion

KEY = jax.random.PRNGKey(0)


def _np_clip_loss(zi, zt, scale):
    logits = scale * zi @ zt.T

    def ce(lg):
        lg = lg - lg.max(axis=1, keepdims=True)
        logp = lg - np.log(np.exp(lg).sum(axis=1, keepdims=True))
        return -np.mean(np.diag(logp))

    return 0.5 * (ce(logits) + ce(logits.T))


def test_clip_loss_matches_numpy_and_limits():
    rng = np.random.default_rng(0)
    zi = rng.normal(size=(6, 8))
    zt = rng.normal(size=(6, 8))
    zi /= np.linalg.norm(zi, axis=1, keepdims=True)
    zt /= np.linalg.norm(zt, axis=1, keepdims=True)
    got = float(clip_loss(jnp.asarray(zi, jnp.float32), jnp.asarray(zt, jnp.float32), 3.0))
    np.testing.assert_allclose(got, _np_clip_loss(zi, zt, 3.0), rtol=1e-5)
    # Perfectly aligned pairs with a large scale: loss -> 0; zero scale: loss = log N.
    z = jnp.eye(6, 8)
    assert float(clip_loss(z, z, 100.0)) < 1e-6
    np.testing.assert_allclose(float(clip_loss(z, z, 0.0)), np.log(6), rtol=1e-6)
    with pytest.raises(ValueError, match="embeddings"):
        clip_loss(z, z[:5], 1.0)


def test_tactile_windows_match_loop():
    x = jax.random.normal(KEY, (2, 4, 3))
    w = np.asarray(tactile_windows(x, 3))
    assert w.shape == (2, 4, 3, 3)
    xn = np.asarray(x)
    for t in range(4):
        for j in range(3):
            np.testing.assert_array_equal(w[:, t, j], xn[:, max(t - 2 + j, 0)])
    with pytest.raises(ValueError, match="window"):
        tactile_windows(x, 0)


def test_vtclip_training_reduces_loss_and_hands_over_to_fusion():
    model = VTClip(num_cameras=1, width=16, embed_dim=32, proj_dim=16, tactile_hidden=32)
    k1, k2, k3 = jax.random.split(KEY, 3)
    # Distinct per-sample colours (i.i.d. noise images would have nearly equal pooled features).
    colour = jax.random.uniform(k3, (8, 1, 1, 1, 3))
    batch = {
        "rgb": 0.7 * colour + 0.3 * jax.random.uniform(k1, (8, 1, 64, 64, 3)),
        "tactile": jax.random.normal(k2, (8, 5, 44)),
    }
    opt = optax.adam(1e-3)
    state = init_clip_state(model, opt, KEY, batch)
    assert float(jnp.exp(state.variables["params"]["log_logit_scale"])) == pytest.approx(1 / 0.07, rel=1e-5)
    step = jax.jit(make_clip_train_step(model, opt))
    stats0 = state.variables["batch_stats"]
    losses = []
    for _ in range(20):
        state, m = step(state, batch)
        losses.append(float(m["loss"]))
    print(f"\nVT-CLIP loss over 20 steps on one batch: {losses[0]:.3f} -> {losses[-1]:.3f} (log 8 = {np.log(8):.3f})")
    assert losses[-1] < 0.5 * losses[0]
    assert int(state.step) == 20
    for a, b in zip(jax.tree_util.tree_leaves(state.variables["batch_stats"]), jax.tree_util.tree_leaves(stats0)):
        np.testing.assert_array_equal(a, b)  # frozen BN statistics

    # Stage 2: the clip fusion holds the encoders; grafted, its features equal VTClip.encode's.
    cfg = FusionConfig(
        name="clip",
        num_cameras=1,
        image_size=(64, 64),
        resnet_width=16,
        clip_embed_dim=32,
        clip_proj_dim=16,
        clip_tactile_hidden=32,
    )
    fusion = make_fusion(cfg)
    obs = {
        "rgb": batch["rgb"][:2, None],  # (B=2, T_o=1, C=1, H, W, 3)
        "proprio": jnp.linspace(-1, 1, 2 * 22).reshape(2, 1, 22),
        "tactile": batch["tactile"][:2, 4:5],  # T_o = 1: window = 5 copies of this step
    }
    v = fusion.init(jax.random.PRNGKey(9), obs, train=False)
    v = graft_vtclip(v, state.variables)
    g = fusion.apply(v, obs, train=False)
    window = jnp.repeat(obs["tactile"], 5, axis=1)  # (2, 5, 44)
    ev, et = model.apply(state.variables, obs["rgb"][:, 0], window, method=VTClip.encode)
    np.testing.assert_allclose(g[:, 0, :32], ev, atol=1e-5)
    np.testing.assert_allclose(g[:, 0, 32:64], et, atol=1e-5)
    np.testing.assert_allclose(g[:, 0, 64:], obs["proprio"][:, 0], atol=1e-6)
    # Frozen: no gradient reaches the VT-CLIP encoders through the fusion.
    grads = jax.grad(lambda p: fusion.apply({**v, "params": p}, obs, train=False).sum())(v["params"])
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree_util.tree_leaves(grads["vtclip"]))
    with pytest.raises(ValueError, match="shape"):
        bad = jax.tree_util.tree_map(lambda a: a, state.variables)
        bad["params"]["tactile"]["fc0"]["kernel"] = jnp.zeros((3, 3))
        graft_vtclip(v, bad)
