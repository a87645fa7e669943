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
