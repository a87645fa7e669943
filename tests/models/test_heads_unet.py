"""The DP U-Net: parameter count vs the PyTorch reference's layer shapes, block outputs vs NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rgbs_jax.models import unet1d
from rgbs_jax.models.diffusion import DiffusionConfig, DiffusionHead
from rgbs_jax.policy import count_params

# --- reference count: diffusion_policy's ConditionalUnet1D (cond_predict_scale=True), summed from
# the PyTorch layer shapes (Conv1d weight (out, in, k) + bias (out); GroupNorm 2*C; Linear (o, i) + o;
# ConvTranspose1d (in, out, k) + out).


def _conv(i, o, k):
    return i * o * k + o


def _linear(i, o):
    return i * o + o


def _conv_block(i, o, k):
    return _conv(i, o, k) + 2 * o


def _res_block(i, o, cond, k):
    n = _conv_block(i, o, k) + _conv_block(o, o, k) + _linear(cond, 2 * o)
    return n + (_conv(i, o, 1) if i != o else 0)


def reference_unet_params(input_dim, global_cond_dim, down_dims=(512, 1024, 2048), k=5, dsed=128):
    cond = dsed + global_cond_dim
    total = _linear(dsed, 4 * dsed) + _linear(4 * dsed, dsed)  # diffusion_step_encoder
    all_dims = [input_dim] + list(down_dims)
    in_out = list(zip(all_dims[:-1], all_dims[1:]))
    for ind, (di, do) in enumerate(in_out):  # down_modules
        total += _res_block(di, do, cond, k) + _res_block(do, do, cond, k)
        if ind < len(in_out) - 1:
            total += _conv(do, do, 3)  # Downsample1d
    mid = all_dims[-1]
    total += 2 * _res_block(mid, mid, cond, k)  # mid_modules
    for di, do in reversed(in_out[1:]):  # up_modules
        total += _res_block(2 * do, di, cond, k) + _res_block(di, di, cond, k)
        total += di * di * 4 + di  # Upsample1d
    start = down_dims[0]
    total += _conv_block(start, start, k) + _conv(start, input_dim, 1)  # final_conv
    return total


@pytest.mark.parametrize("d_g,t_o", [(150, 5), (64 * 2 + 22, 1), (256, 2)])
def test_paper_unet_param_count_equals_reference(d_g, t_o):
    head = DiffusionHead(DiffusionConfig())  # paper defaults
    g = jax.ShapeDtypeStruct((1, t_o, d_g), jnp.float32)
    shapes = jax.eval_shape(head.init, jax.random.key(0), g)
    n = count_params(shapes)
    ref = reference_unet_params(22, d_g * t_o)
    print(f"DP U-Net params (G={d_g * t_o}): flax {n:,} reference {ref:,}")
    assert n == ref
    assert 2.4e8 < n < 2.7e8  # diffusion_policy's image U-Net: ~2.5e8


def test_tiny_unet_param_count_equals_reference():
    cfg = DiffusionConfig(action_dim=3, horizon=8, down_dims=(16, 32, 64), step_embed_dim=16)
    head = DiffusionHead(cfg)
    v = head.init(jax.random.key(0), jnp.zeros((2, 2, 7)))
    assert count_params(v) == reference_unet_params(3, 14, (16, 32, 64), 5, 16)


def test_sinusoidal_embedding_matches_numpy():
    t = np.array([0.0, 1.0, 37.0, 99.0])
    dim = 16
    half = dim // 2
    w = np.exp(-np.log(10000.0) * np.arange(half) / (half - 1))
    ref = np.concatenate([np.sin(t[:, None] * w), np.cos(t[:, None] * w)], axis=1)
    np.testing.assert_allclose(np.asarray(unet1d.sinusoidal_embedding(t, dim)), ref, atol=1e-5)


def _np_conv1d_same(x, kernel, bias):
    # x (B, T, I), kernel (K, I, O): cross-correlation with zero padding K//2 (PyTorch Conv1d).
    K = kernel.shape[0]
    p = K // 2
    xp = np.pad(x, ((0, 0), (p, p), (0, 0)))
    T = x.shape[1]
    return sum(xp[:, j : j + T] @ kernel[j] for j in range(K)) + bias


def _np_groupnorm(x, groups, scale, bias, eps=1e-5):
    B, T, C = x.shape
    xg = x.reshape(B, T, groups, C // groups)
    m = xg.mean(axis=(1, 3), keepdims=True)
    v = xg.var(axis=(1, 3), keepdims=True)
    return ((xg - m) / np.sqrt(v + eps)).reshape(B, T, C) * scale + bias


def _np_mish(x):
    return x * np.tanh(np.log1p(np.exp(x)))


def test_residual_block_matches_numpy():
    blk = unet1d.ConditionalResidualBlock1D(features=16, kernel_size=5, n_groups=8)
    x = np.random.default_rng(0).normal(size=(2, 8, 4)).astype(np.float32)
    cond = np.random.default_rng(1).normal(size=(2, 6)).astype(np.float32)
    v = blk.init(jax.random.key(0), x, cond)
    got = np.asarray(blk.apply(v, x, cond))
    p = jax.tree_util.tree_map(np.asarray, v["params"])

    def cblock(h, q):
        h = _np_conv1d_same(h, q["Conv_0"]["kernel"], q["Conv_0"]["bias"])
        return _np_mish(_np_groupnorm(h, 8, q["GroupNorm_0"]["scale"], q["GroupNorm_0"]["bias"]))

    out = cblock(x, p["Conv1dBlock_0"])
    emb = _np_mish(cond) @ p["cond_encoder"]["kernel"] + p["cond_encoder"]["bias"]
    out = emb[:, None, :16] * out + emb[:, None, 16:]
    out = cblock(out, p["Conv1dBlock_1"])
    res = x @ p["residual_conv"]["kernel"][0] + p["residual_conv"]["bias"]
    np.testing.assert_allclose(got, out + res, rtol=1e-4, atol=1e-4)


def test_unet_shapes_and_conditioning():
    net = unet1d.ConditionalUnet1D(input_dim=3, down_dims=(16, 32, 64), kernel_size=5, step_embed_dim=16)
    x = jax.random.normal(jax.random.key(0), (2, 8, 3))
    g = jax.random.normal(jax.random.key(1), (2, 10))
    v = jax.jit(net.init)(jax.random.key(2), x, jnp.array([3, 7]), g)
    apply = jax.jit(net.apply)
    y = apply(v, x, jnp.array([3, 7]), g)
    assert y.shape == (2, 8, 3) and bool(jnp.all(jnp.isfinite(y)))
    # The output depends on the condition and on the timestep.
    assert float(jnp.abs(apply(v, x, jnp.array([3, 7]), g + 1.0) - y).max()) > 1e-4
    assert float(jnp.abs(apply(v, x, jnp.array([50, 50]), g) - y).max()) > 1e-4
    # Per-sample independence: sample 0's output ignores sample 1 (GroupNorm is per sample).
    y0 = apply(v, x[:1], jnp.array([3]), g[:1])
    np.testing.assert_allclose(np.asarray(y0), np.asarray(y[:1]), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="T=6"):
        net.apply(v, x[:, :6], jnp.array([3, 7]), g)
