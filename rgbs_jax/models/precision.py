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
"""

from __future__ import annotations

from typing import Any, Mapping

import jax.numpy as jnp

DTYPES = ("float32", "bfloat16")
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
        return {k: (v.astype(dt) if layer and k in ("kernel", "bias")
                    and jnp.issubdtype(jnp.result_type(v), jnp.floating) else walk(v))
                for k, v in node.items()}

    return walk(tree)
