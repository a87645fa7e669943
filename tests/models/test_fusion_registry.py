"""Fusion registry sweep: every entry at T_o in {1, 2, 5} under jit; parameter counts."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from rgbs_fusion_testutil import KEY, TINY  # noqa: E402
from rgbs_fusion_testutil import jit_apply as _apply  # noqa: E402
from rgbs_fusion_testutil import random_obs as _obs  # noqa: E402

from rgbs_jax.models.fusion import (
    FUSIONS,
    REQUIRED_KEYS,
    FusionConfig,
    cond_dim,
    example_obs,
    list_fusions,
    make_fusion,
)
from rgbs_jax.models.resnet import count_params

_CACHE: dict = {}


def _built(name, **kw):
    """(config, model, variables, jitted apply, obs (2, 5), g at obs), built once per module.

    Variables and g come from one jitted ``init_with_output`` on T_o = 5 observations, so each
    fusion costs two compilations in this file (that and T_o = 1).
    """
    key = (name, tuple(sorted(kw.items())))
    if key not in _CACHE:
        cfg = FusionConfig(name=name, **{**TINY, **kw})
        model = make_fusion(cfg)
        obs5 = _obs(cfg, 2, 5, seed=1)
        g5, v = jax.jit(lambda o: model.init_with_output({"params": KEY, "dropout": KEY}, o, train=False))(obs5)
        _CACHE[key] = (cfg, model, dict(v), _apply(model), obs5, g5)
    return _CACHE[key]


def test_registry_is_complete():
    assert list_fusions() == [
        "vision",
        "concat",
        "film",
        "cross_attn",
        "clip",
        "rgbs",
        "rgbs_late",
        "rgbs_mid",
        "rgb_overlay",
    ]
    assert set(REQUIRED_KEYS) == set(FUSIONS)


@pytest.mark.parametrize("name", list_fusions())
def test_every_fusion_shapes_jit_finite(name):
    cfg, model, v, apply, obs5, g5 = _built(name)
    assert set(v) == {"params", "batch_stats"}
    d = cond_dim(cfg)
    assert model.cond_dim == d
    assert g5.shape == (2, 5, d) and g5.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(g5)))
    g1 = apply(v, {k: x[:, :1] for k, x in obs5.items()}, KEY)
    assert g1.shape == (2, 1, d) and g1.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(g1)))
    # every step's token depends on that step only (clip: tactile history), the flag that
    # streaming export relies on (`Policy.per_step_conditioning`)
    assert model.per_step == (name != "clip")
    if model.per_step:
        np.testing.assert_allclose(g1, g5[:, :1], atol=2e-5, rtol=1e-5)
    # T_o = 2: traced exactly as under jit, not compiled (saves CPU time; values checked above).
    g2 = jax.eval_shape(apply, v, {k: x[:, :2] for k, x in obs5.items()}, KEY)
    assert g2.shape == (2, 2, d) and g2.dtype == jnp.float32
    last = {k: x[:, 4:5] for k, x in obs5.items()}
    g_last = apply(v, last, KEY)
    if model.per_step:
        np.testing.assert_allclose(g_last[:, 0], g5[:, 4], atol=2e-5, rtol=1e-5)
    else:  # the flag is not merely conservative: the last step alone gives another token
        assert not np.allclose(g_last[:, 0], g5[:, 4], atol=1e-4)
    # The condition depends on the image (not a constant), and on the tactile signal where used.
    other = _obs(cfg, 2, 1, seed=9)
    assert not np.allclose(apply(v, dict(last, rgb=other["rgb"]), KEY), g_last, atol=1e-6)
    if "tactile" in REQUIRED_KEYS[name]:
        assert not np.allclose(apply(v, dict(last, tactile=other["tactile"]), KEY), g_last, atol=1e-6)
    if name == "cross_attn":  # dropout is active in training only
        train = _apply(model, train=True)
        gt1, gt2 = train(v, last, jax.random.PRNGKey(1)), train(v, last, jax.random.PRNGKey(2))
        assert not np.allclose(gt1, gt2) and bool(jnp.all(jnp.isfinite(gt1)))


def test_parameter_counts_at_paper_size():
    """Printed with -s; trunks at the paper's size (224 px, 2 cameras, ResNet-18 width)."""
    rows = []
    for name in list_fusions():
        cfg = FusionConfig(name=name)
        shapes = jax.eval_shape(
            lambda o, c=cfg: make_fusion(c).init({"params": KEY, "dropout": KEY}, o, train=False),
            example_obs(cfg),
        )
        n = count_params(shapes["params"])
        rows.append((name, n, cond_dim(cfg)))
    print("\nfusion          params       D_g   (224x224, 2 cameras, shared encoder)")
    for name, n, d in rows:
        print(f"{name:<14} {n:>11,} {d:>6}")
    counts = dict((r[0], r[1]) for r in rows)
    trunk, head = 11_176_512, 512 * 32 + 32 + 64 * 64 + 64  # keypoint conv + Linear(64, 64)
    assert counts["vision"] == trunk + head
    assert counts["rgbs"] == counts["vision"] + 7 * 7 * 64  # only the saliency stem slice
    assert counts["rgbs_late"] == 2 * counts["vision"]
    assert counts["rgb_overlay"] == counts["vision"]
    assert dict((r[0], r[2]) for r in rows)["rgbs"] == 22 + 2 * 64
