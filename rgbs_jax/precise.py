"""Matrix products at full float32 precision, for geometry.

XLA:GPU may compute float32 `dot_general`s at DEFAULT precision in TF32 (about 1e-3 relative).
For poses, projections and signed distances that is sub-millimetre error, which the tactile contact
springs turn into tenths of a newton (measured on an H100: up to 0.53 N against the NumPy model;
bench/RESULTS.md). Geometry therefore goes through these; network layers keep the default.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

HIGHEST = jax.lax.Precision.HIGHEST


def matmul(a, b) -> jax.Array:
    """`a @ b` at full float32 precision."""
    return jnp.matmul(a, b, precision=HIGHEST)


def einsum(subscripts: str, *operands) -> jax.Array:
    """`jnp.einsum` at full float32 precision."""
    return jnp.einsum(subscripts, *operands, precision=HIGHEST)


def dot_last(a, b) -> jax.Array:
    """Sum of `a * b` over the last (short, static) axis, added left to right as elementwise ops.

    A world's result is then the same bits whatever batch a `vmap` or a shard puts it in: XLA:CPU
    rounds a reduce over a short axis differently with the batch size (`jnp.sum(x * y, -1)` of
    3-vectors: 9.5e-7 apart for 4 worlds per call vs 1), so touch computed with it differed between
    1 and 4 sharded devices for the same physics (the NOTES of session 21, s21-shard)."""
    a, b = jnp.asarray(a), jnp.asarray(b)
    out = a[..., 0] * b[..., 0]
    for i in range(1, a.shape[-1]):
        out = out + a[..., i] * b[..., i]
    return out
