"""Conditional 1-D temporal U-Net: the noise-prediction network of Diffusion Policy.

A Flax port of diffusion_policy's `ConditionalUnet1D` (Chi et al. 2023,
diffusion_policy/model/diffusion/conditional_unet1d.py; the same network is LeRobot's
`DiffusionConditionalUnet1d`) with FiLM scale-and-bias conditioning (`cond_predict_scale=True`, as
its image configs). Layout is time-major, (B, T, C): Flax convolutions are channels-last, so no
transposes are needed. Layer for layer the parameter shapes equal the PyTorch module's (up to the
kernel layout), which `tests/models/test_heads_unet.py` checks by counting.

    sample (B, T, A) --------------------------------------------------------------+
    timestep (B,) -> sinusoidal(128) -> Linear(512) Mish Linear(128) --+             |
    global_cond (B, G) ------------------------------------------------+-> cond (B, 128 + G)
    down: for each d in down_dims: ResBlock(., d), ResBlock(d, d), [conv stride 2]   |
    mid:  ResBlock(D, D) x 2                                                         |
    up:   concat skip, ResBlock(2d', d), ResBlock(d, d), [transposed conv x2]        |
    final: Conv1dBlock(d0, d0), Conv 1x1 -> (B, T, A)  <------------------------------+

Each ResBlock: Conv-GroupNorm-Mish, then FiLM (out = scale * out + bias, scale/bias = Linear(Mish
(cond))), then Conv-GroupNorm-Mish, plus a 1x1-conv residual when the width changes. T must be
divisible by 2 ** (len(down_dims) - 1).

Precision: `dtype` is the computation dtype of every convolution, dense layer and GroupNorm
(flax's convention; parameters stay float32 unless the caller casts them, as
`Policy.inference_variables` does for bfloat16 inference, or quantizes to int8 with
`DiffusionConfig.inference_weights = "int8"`: every layer here reads an int8 kernel and its scale). GroupNorm statistics are always taken in
float32 (flax), the step embedding is computed in float32, and the output is returned in float32
so that the diffusion scheduler's arithmetic stays in float32.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from rgbs_jax.models import precision
from rgbs_jax.models.conv import Conv, ConvPatches, ConvTranspose, Dense

Array = jax.Array

# PyTorch's GroupNorm epsilon (flax's default is 1e-6).
_GN_EPS = 1e-5
CONV1D = ("xla", "patches")  # how the 1-D convolutions are computed (`ConditionalUnet1D.conv1d`)


def _conv_cls(conv1d: str):
    if conv1d not in CONV1D:
        raise ValueError(f"conv1d must be one of {CONV1D}, got {conv1d!r}")
    return Conv if conv1d == "xla" else ConvPatches


def mish(x: Array) -> Array:
    """Mish(x) = x * tanh(softplus(x))."""
    return x * jnp.tanh(jax.nn.softplus(x))


def sinusoidal_embedding(t: Array, dim: int) -> Array:
    """diffusion_policy's SinusoidalPosEmb: t (B,) -> (B, dim) = [sin(t w), cos(t w)],
    w_k = exp(-k log(10000) / (dim/2 - 1)), k = 0..dim/2-1."""
    if dim % 2 or dim < 4:
        raise ValueError(f"step embedding dim must be even and >= 4, got dim={dim}")
    half = dim // 2
    freqs = jnp.exp(jnp.arange(half, dtype=jnp.float32) * -(math.log(10000.0) / (half - 1)))
    args = jnp.asarray(t, jnp.float32)[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.sin(args), jnp.cos(args)], axis=-1)


class Conv1dBlock(nn.Module):
    """Conv1d (same padding) -> GroupNorm -> Mish. (B, T, C_in) -> (B, T, features)."""

    features: int
    kernel_size: int
    n_groups: int = 8
    dtype: Any = jnp.float32
    conv1d: str = "xla"

    @nn.compact
    def __call__(self, x: Array) -> Array:
        p = self.kernel_size // 2
        x = _conv_cls(self.conv1d)(
            self.features, (self.kernel_size,), padding=((p, p),), dtype=self.dtype, name="Conv_0"
        )(x)
        x = nn.GroupNorm(num_groups=self.n_groups, epsilon=_GN_EPS, dtype=self.dtype)(x)
        return mish(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks with FiLM conditioning in between and a residual connection.

    x (B, T, C_in), cond (B, D_cond) -> (B, T, features).
    """

    features: int
    kernel_size: int = 3
    n_groups: int = 8
    cond_predict_scale: bool = True
    dtype: Any = jnp.float32
    conv1d: str = "xla"

    @nn.compact
    def __call__(self, x: Array, cond: Array | None, film: Array | None = None) -> Array:
        """`film`: this block's FiLM projection (B, n) computed outside (`film_tables`); then
        `cond` is not used and the block's `cond_encoder` is not applied."""
        out = Conv1dBlock(self.features, self.kernel_size, self.n_groups, self.dtype, self.conv1d)(x)
        n = 2 * self.features if self.cond_predict_scale else self.features
        if film is None:
            film = Dense(n, dtype=self.dtype, name="cond_encoder")(mish(cond))
        embed = film[:, None, :]  # (B, 1, n)
        if self.cond_predict_scale:
            # torch reshapes to (B, 2, C, 1): the first C outputs are the scale, the rest the bias.
            scale, bias = embed[..., : self.features], embed[..., self.features :]
            out = scale * out + bias
        else:
            out = out + embed
        out = Conv1dBlock(self.features, self.kernel_size, self.n_groups, self.dtype, self.conv1d)(out)
        res = (
            x
            if x.shape[-1] == self.features
            else _conv_cls(self.conv1d)(self.features, (1,), dtype=self.dtype, name="residual_conv")(x)
        )
        return out + res


class ConditionalUnet1D(nn.Module):
    """Epsilon (or sample) predictor eps(x_t, t | global_cond).

    Attributes:
      input_dim: action dimension A.
      down_dims: channel widths of the levels, paper [512, 1024, 2048].
      kernel_size: temporal kernel, paper 5.
      n_groups: GroupNorm groups, paper 8.
      step_embed_dim: diffusion-step embedding width, paper 128.
      cond_predict_scale: FiLM with scale and bias (True) or bias only.
      dtype: computation dtype (module docstring); the output is float32.
      conv1d: "xla" (lax's convolution: cuDNN on a GPU) or "patches" (patches x kernel, one matrix
        product per convolution, `rgbs_jax.models.conv.ConvPatches`); the same parameters.
    """

    input_dim: int
    down_dims: Sequence[int] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    cond_predict_scale: bool = True
    dtype: Any = jnp.float32
    conv1d: str = "xla"

    @nn.compact
    def __call__(self, sample: Array, timestep: Array, global_cond: Array | None, film: dict | None = None) -> Array:
        """sample (B, T, A), timestep (B,) or scalar int/float, global_cond (B, G) -> (B, T, A).

        `film`: {block name: (B, n)} every residual block's FiLM projection of (step embedding,
        global condition), precomputed by `film_tables` (then `timestep` and `global_cond` are
        not used: the step MLP and the blocks' `cond_encoder` layers are skipped)."""
        B, T, _ = sample.shape
        n_down = len(self.down_dims)
        if T % (2 ** (n_down - 1)):
            raise ValueError(
                f"sample length T={T} must be divisible by "
                f"2**(len(down_dims)-1)={2 ** (n_down - 1)} for down_dims="
                f"{tuple(self.down_dims)}"
            )
        dt = self.dtype
        if film is None:
            timestep = jnp.broadcast_to(jnp.asarray(timestep), (B,))
            d = self.step_embed_dim
            emb = sinusoidal_embedding(timestep, d)
            emb = Dense(4 * d, dtype=dt, name="step_mlp_0")(emb)
            emb = Dense(d, dtype=dt, name="step_mlp_1")(mish(emb))
            cond = jnp.concatenate([emb, global_cond.reshape(B, -1).astype(dt)], axis=-1)
        else:
            cond = None

        def block(f, name):
            mod = ConditionalResidualBlock1D(
                f, self.kernel_size, self.n_groups, self.cond_predict_scale, dt, self.conv1d, name=name
            )
            return lambda x, c: mod(x, c, None if film is None else film[name])

        conv = _conv_cls(self.conv1d)
        x = sample.astype(dt)
        skips = []
        for i, dim in enumerate(self.down_dims):
            x = block(dim, f"down_{i}_res_0")(x, cond)
            x = block(dim, f"down_{i}_res_1")(x, cond)
            skips.append(x)
            if i < n_down - 1:
                x = conv(dim, (3,), strides=(2,), padding=((1, 1),), dtype=dt, name=f"down_{i}_pool")(x)
        mid = self.down_dims[-1]
        x = block(mid, "mid_0")(x, cond)
        x = block(mid, "mid_1")(x, cond)
        # As the reference: the deepest skip joins the mid output; levels n-2..0 are upsampled into.
        for j, dim in enumerate(reversed(self.down_dims[:-1])):
            x = jnp.concatenate([x, skips.pop()], axis=-1)
            x = block(dim, f"up_{j}_res_0")(x, cond)
            x = block(dim, f"up_{j}_res_1")(x, cond)
            # torch ConvTranspose1d(dim, dim, 4, stride 2, padding 1): lax padding k - 1 - p = 2.
            x = ConvTranspose(
                dim,
                (4,),
                strides=(2,),
                padding=((2, 2),),
                dtype=dt,
                always_patches=self.conv1d == "patches",
                name=f"up_{j}_upsample",
            )(x)
        x = Conv1dBlock(self.down_dims[0], self.kernel_size, self.n_groups, dt, self.conv1d, name="final_block")(x)
        return conv(self.input_dim, (1,), dtype=dt, name="final_conv")(x).astype(jnp.float32)


def film_tables(module: ConditionalUnet1D, params, timesteps: Array, global_cond: Array) -> tuple[dict, dict]:
    """Every residual block's FiLM projection, split into what depends on the denoising step and
    what depends on the observation, for a whole reverse chain at once.

    A block's projection is Linear(Mish(concat(step embedding, global condition))), i.e.
    W_t Mish(emb(t)) + W_g Mish(g) + b with W = [W_t; W_g]: the first part depends on the step
    only (the same for the whole batch), the second on the observation only (the same for every
    step). Computing both once before the chain takes the step MLP and the FiLM weights (9 % of
    the paper U-Net's parameters) out of the loop; `ConditionalUnet1D(..., film=...)` then adds
    the two parts per step.

    Args:
      module: the U-Net.
      params: its parameters (the "params" collection).
      timesteps: (n,) the chain's timesteps.
      global_cond: (B, G).

    Returns:
      (per_step {block name: (n, n_out)}, per_obs {block name: (B, n_out)}); block name's FiLM at
      step k is per_step[name][k] + per_obs[name].
    """
    return (film_step_part(module, params, timesteps), film_obs_part(module, params, global_cond))


def _film_kernels(params):
    """(block name, cond_encoder kernel, bias) of every residual block (float weights: an int8
    layer is dequantized, once per chunk)."""
    for name, p in params.items():
        if isinstance(p, Mapping) and "cond_encoder" in p:
            layer = precision.dequantize_layer(p["cond_encoder"])
            yield name, layer["kernel"], layer["bias"]


def film_step_part(module: ConditionalUnet1D, params, timesteps: Array) -> dict:
    """{block name: (n, n_out)} W_t Mish(emb(t)) for each of the n timesteps (`film_tables`)."""
    dt, d = module.dtype, module.step_embed_dim
    emb = sinusoidal_embedding(jnp.asarray(timesteps), d)
    emb = Dense(4 * d, dtype=dt).apply({"params": params["step_mlp_0"]}, emb)
    e = mish(Dense(d, dtype=dt).apply({"params": params["step_mlp_1"]}, mish(emb)))
    return {
        name: nn.Dense(k.shape[1], dtype=dt, use_bias=False).apply({"params": {"kernel": k[:d]}}, e)
        for name, k, _ in _film_kernels(params)
    }


def film_obs_part(module: ConditionalUnet1D, params, global_cond: Array) -> dict:
    """{block name: (B, n_out)} W_g Mish(g) + b of the global condition g (`film_tables`)."""
    dt, d = module.dtype, module.step_embed_dim
    g = mish(global_cond.reshape(global_cond.shape[0], -1).astype(dt))
    return {
        name: nn.Dense(k.shape[1], dtype=dt).apply({"params": {"kernel": k[d:], "bias": b}}, g)
        for name, k, b in _film_kernels(params)
    }
