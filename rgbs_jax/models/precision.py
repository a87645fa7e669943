"""Computation dtype of the networks: float32, or bfloat16 mixed precision.

A network config names its computation dtype as a string (`FusionConfig.dtype`,
`DiffusionConfig.dtype`; "float32" or "bfloat16") and its Flax modules take the array dtype
(flax's `dtype` convention): convolutions, dense layers and norms compute in it, while the
parameters stay float32. In training that is mixed precision: bfloat16 arithmetic, float32 master
weights, gradients and optimizer state (the cast sits inside the differentiated function, so the
gradient of a float32 parameter is float32). Norm statistics, the spatial softmax, the loss and the
diffusion scheduler stay float32.

For inference, `cast_layer_weights` stores the convolution and dense weights (kernels and their
biases: all but a few kilobytes of a network) in bfloat16 once, halving what each denoising step
reads and sparing the per-step casts. Those layers cast them to bfloat16 anyway, so the result
equals the bfloat16 forward pass of the float32 weights exactly; norm scales and biases stay
float32 (a norm applies them in float32).

`quantize_layer_weights` goes one step further for the diffusion U-Net (`DiffusionConfig.
inference_weights = "int8"`): each layer's kernel stored as int8 with one float32 scale per output
channel (symmetric, scale = max |w| / 127 over the channel's weights), a quarter of float32's bytes.
The layers (`models.conv.Conv`, `Dense`, `ConvTranspose`) compute with the integers in their
computation dtype (exact in bfloat16: |q| <= 127 < 2^8) and multiply the output by the scale; the
bias is stored divided by the scale, so y = s * (x * q + b / s) = x * (s q) + b. Weight-only
quantization: activations stay in the computation dtype, and layers of fewer than
`QUANT_MIN_WEIGHTS` weights (the U-Net's input and output convolutions) keep the computation dtype.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax.numpy as jnp

DTYPES = ("float32", "bfloat16")
# how inference stores the U-Net's layer weights: in the computation dtype, or int8 + scales
WEIGHT_FORMATS = ("dtype", "int8")
QUANT_SCALE = "kernel_scale"  # the per-output-channel scale beside an int8 "kernel"
_INT8_MAX = 127
# Layers with fewer kernel weights stay in the computation dtype (`quantize_layer_weights`): in
# the paper U-Net the first block's two input convolutions and the output convolution, a tiny share
# of its weights. The output convolution's error reaches the actions directly: it was most of the
# action error of quantizing every layer (measured: docs/findings.md#presets-and-constants-why-they-are-what-they-are).
QUANT_MIN_WEIGHTS = 1 << 16
_ARRAY_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def check_dtype(owner: str, value: Any) -> None:
    """Refuses a dtype name outside DTYPES (ValueError naming `owner`'s field and the value)."""
    if value not in DTYPES:
        raise ValueError(f"{owner}.dtype must be one of {list(DTYPES)}, got dtype={value!r}")


def array_dtype(name: str):
    """The jnp dtype of a DTYPES name."""
    check_dtype("precision", name)
    return _ARRAY_DTYPES[name]


def cast_layer_weights(tree: Any, name: str) -> Any:
    """The weights that layers cast to their computation dtype, cast to the dtype `name` once: in
    the nested dicts `tree`, every floating "kernel" leaf and the "bias" beside it (convolutions
    and dense layers cast both). Norm layers' "scale" / "bias" (no kernel beside them: applied in
    float32) and other leaves are unchanged."""
    dt = array_dtype(name)

    def walk(node):
        if not isinstance(node, Mapping):
            return node
        layer = "kernel" in node
        return {
            k: (
                v.astype(dt)
                if layer and k in ("kernel", "bias") and jnp.issubdtype(jnp.result_type(v), jnp.floating)
                else walk(v)
            )
            for k, v in node.items()
        }

    return walk(tree)


def _is_layer(node) -> bool:
    return (
        isinstance(node, Mapping)
        and "kernel" in node
        and jnp.issubdtype(jnp.result_type(node["kernel"]), jnp.floating)
        and jnp.ndim(node["kernel"]) >= 2
    )


def quantize_kernel(kernel) -> tuple:
    """(q int8, scale float32 (C_out,)): symmetric per-output-channel (last axis) quantization,
    kernel ~= q * scale with |kernel - q * scale| <= scale / 2 elementwise. A channel of zeros gets
    scale 1 (q = 0)."""
    k = jnp.asarray(kernel, jnp.float32)
    amax = jnp.max(jnp.abs(k), axis=tuple(range(k.ndim - 1)))
    scale = jnp.where(amax > 0, amax / _INT8_MAX, 1.0).astype(jnp.float32)
    q = jnp.clip(jnp.round(k / scale), -_INT8_MAX, _INT8_MAX).astype(jnp.int8)
    return q, scale


def dequantize_layer(node: Mapping) -> Mapping:
    """A layer's {"kernel", "bias"} as float32 weights (the inverse of `quantize_layer_weights`
    up to the quantization error); a layer that is not quantized is returned unchanged."""
    if QUANT_SCALE not in node:
        return node
    s = jnp.asarray(node[QUANT_SCALE], jnp.float32)
    out = {k: v for k, v in node.items() if k != QUANT_SCALE}
    out["kernel"] = node["kernel"].astype(jnp.float32) * s
    if "bias" in node:
        out["bias"] = node["bias"].astype(jnp.float32) * s
    return out


def quantize_layer_weights(tree: Any, name: str, min_weights: int = QUANT_MIN_WEIGHTS) -> Any:
    """Every convolution and dense layer of the nested dicts `tree` (a floating "kernel" of >= 2
    axes) with at least `min_weights` kernel weights: its kernel in int8, its per-output-channel
    scale under `QUANT_SCALE` (float32) and its bias divided by that scale, in the computation
    dtype `name` (module docstring). Smaller layers are cast to that dtype (`cast_layer_weights`;
    `QUANT_MIN_WEIGHTS` says why), norm layers and other leaves are unchanged. Only the layers of
    `models.conv` and `models.unet1d` read the scale: use it for the diffusion U-Net."""
    dt = array_dtype(name)

    def layer(node):
        if jnp.size(node["kernel"]) < min_weights:
            return cast_layer_weights(node, name)
        q, s = quantize_kernel(node["kernel"])
        out = {**node, "kernel": q, QUANT_SCALE: s}
        if "bias" in node:
            out["bias"] = (jnp.asarray(node["bias"], jnp.float32) / s).astype(dt)
        return out

    def walk(node):
        if not isinstance(node, Mapping):
            return node
        if _is_layer(node):
            return layer(node)
        return {k: walk(v) for k, v in node.items()}

    return walk(tree)


def check_weight_format(owner: str, value: Any) -> None:
    """Refuses an inference weight format outside WEIGHT_FORMATS (ValueError naming the field)."""
    if value not in WEIGHT_FORMATS:
        raise ValueError(
            f"{owner}.inference_weights must be one of {list(WEIGHT_FORMATS)}, got inference_weights={value!r}"
        )
