"""Computation dtype of the networks: float32, or bfloat16 mixed precision.

A network config names its computation dtype as a string (`FusionConfig.dtype`,
`DiffusionConfig.dtype`; "float32" or "bfloat16") and its Flax modules take the array dtype
(flax's `dtype` convention): convolutions, dense layers and norms compute in it, while the
parameters stay float32. In training that is mixed precision: bfloat16 arithmetic, float32 master
weights, gradients and optimizer state (the cast sits inside the differentiated function, so the
gradient of a float32 parameter is float32). Norm statistics, the spatial softmax, the loss and the
diffusion scheduler stay float32.

For inference, `cast_kernels` stores the weight matrices ("kernel" leaves: convolutions and dense
layers, all but a few kilobytes of a network) in bfloat16 once, halving what each denoising step
reads. Those layers cast their kernels to bfloat16 anyway, so the result equals the bfloat16
forward pass of the float32 weights exactly; biases and norm scales stay float32 (a norm applies
its scale in float32).
"""

from __future__ import annotations

from typing import Any

import jax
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


def cast_kernels(tree: Any, name: str) -> Any:
    """Every floating leaf named "kernel" in the nested dicts `tree` cast to the dtype `name`;
    other leaves (biases, norm scales, integers) unchanged."""
    dt = array_dtype(name)

    def cast(path, x):
        last = path[-1] if path else None
        is_kernel = getattr(last, "key", None) == "kernel"
        return x.astype(dt) if is_kernel and jnp.issubdtype(jnp.result_type(x), jnp.floating) else x

    return jax.tree_util.tree_map_with_path(cast, tree)
