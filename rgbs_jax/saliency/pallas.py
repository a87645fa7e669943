"""The saliency renderer as one Pallas kernel (issue 15): every map's pixels written once.

:func:`render_maps_pallas` computes the same running max of separable Gaussians as the XLA
renderer in :mod:`rgbs_jax.saliency.gaussian` (which stays the reference it is tested against),

    S[v, u] = max_k  a_k gy_k(v) gx_k(u),   gy_k(v) = exp(-(v - v_k)^2 c_k),  gx_k(u) = exp(-(u - u_k)^2 c_k),

with ``c_k = 1 / (2 sigma_k^2)``, but as one kernel: one program per (map, block of rows) holds its
``(block_rows, W)`` tile in registers, loops over the map's drawn contacts (those with amplitude > 0,
moved to the front beforehand, so that the many inactive simulated contacts cost nothing) and
stores the tile once: the only memory traffic is the output and the contacts' 4 numbers each. Why:
the XLA renderer takes many times the time of writing its output once on a GPU, so its chain of
maxima is not one pass over the map (how XLA splits it was not profiled; the measurement is in
docs/findings.md, "Presets and constants").

On a GPU the kernel lowers through Triton, whose blocks must have power-of-two sides: the tile is
``block_rows x next_power_of_2(W)`` and the padded rows and columns are sliced off. Elsewhere (CPU
tests) it runs in Pallas' interpreter (``interpret=True``), slowly but with the same semantics.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pl_triton

Array = jnp.ndarray

# Rows of one program's tile: 16 x 256 float32 (224^2 maps) is 32 values per thread of 4 warps.
BLOCK_ROWS = 16


def _kernel(params_ref, out_ref, *, block_rows: int, block_cols: int):
    """One (block_rows, block_cols) tile of one map. params_ref: (4, Mp) rows u, v, amp, c."""
    row0 = pl.program_id(1) * block_rows
    ys = (row0 + jnp.arange(block_rows, dtype=jnp.int32)).astype(jnp.float32)
    xs = jnp.arange(block_cols, dtype=jnp.int32).astype(jnp.float32)
    n_drawn = jnp.sum((params_ref[2, :] > 0).astype(jnp.int32))  # drawn contacts come first

    def fold(k, tile):
        u = params_ref[0, pl.ds(k, 1)]  # (1,) each: Triton tensors, broadcast below
        v = params_ref[1, pl.ds(k, 1)]
        amp = params_ref[2, pl.ds(k, 1)]
        c = params_ref[3, pl.ds(k, 1)]
        dy, dx = ys - v, xs - u  # products, not jnp.square: the fewest primitives for Triton
        gy = amp * jnp.exp(-(dy * dy) * c)  # (block_rows,)
        gx = jnp.exp(-(dx * dx) * c)  # (block_cols,)
        return jnp.maximum(tile, gy[:, None] * gx[None, :])

    tile = jnp.zeros((block_rows, block_cols), jnp.float32)
    out_ref[...] = jax.lax.fori_loop(0, n_drawn, fold, tile)


def pack_contacts(uv, amp, sigma) -> Array:
    """``(N, M, 2)``, ``(N, M)``, ``(N, M)`` -> ``(N, 4, Mp)`` rows u, v, amp, 1/(2 sigma^2).

    Drawn contacts (amp > 0) first, in their order (a stable partition); ``Mp`` is M padded to a
    power of two with zeros (amplitude 0: the kernel stops at the last drawn contact, before them).
    """
    m = amp.shape[-1]
    order = jnp.argsort(jnp.where(amp > 0, 0, 1), axis=-1, stable=True)

    def take(a):
        return jnp.take_along_axis(a, order, axis=-1)

    rows = jnp.stack([take(uv[..., 0]), take(uv[..., 1]), take(amp), take(0.5 / jnp.square(sigma))], axis=1).astype(
        jnp.float32
    )  # (N, 4, M)
    return jnp.pad(rows, ((0, 0), (0, 0), (0, pl.next_power_of_2(m) - m)))


@functools.cache
def batched_renderer(height: int, width: int, interpret: bool | None = None):
    """:func:`render_maps_pallas` at one size as a function of ``(uv, amp, sigma)`` whose ``jax.vmap``
    folds the mapped axis into the maps' axis (``jax.custom_batching.custom_vmap``): one kernel grid
    of ``(maps, row blocks)`` however many vmaps wrap it (worlds, seeds, ...), where Pallas' own
    batching rule would add a grid axis per vmap (Triton allows three)."""

    @jax.custom_batching.custom_vmap
    def render(uv, amp, sigma):
        return render_maps_pallas(uv, amp, sigma, height=height, width=width, interpret=interpret)

    @render.def_vmap
    def _vmap_rule(axis_size, in_batched, uv, amp, sigma):
        args = [a if b else jnp.broadcast_to(a, (axis_size,) + a.shape) for a, b in zip((uv, amp, sigma), in_batched)]
        n = args[1].shape[1]
        flat = [a.reshape((axis_size * n,) + a.shape[2:]) for a in args]
        out = render(*flat)  # itself batched again if an outer vmap wraps this one
        return out.reshape((axis_size, n) + out.shape[1:]), True

    return render


@functools.partial(jax.jit, static_argnames=("height", "width", "interpret"))
def render_maps_pallas(uv, amp, sigma, *, height: int, width: int, interpret: bool | None = None) -> Array:
    """Maps of N independent contact sets: uv ``(N, M, 2)``, amp and sigma ``(N, M)`` -> ``(N, H, W)``.

    ``amp`` and ``sigma`` are :func:`rgbs_jax.saliency.gaussian.contact_amplitude_sigma`'s (inactive
    contacts have amplitude 0 and finite ``uv``). ``interpret``: None runs Pallas' interpreter
    everywhere but on a GPU.
    """
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    n = amp.shape[0]
    params = pack_contacts(uv, amp, sigma)
    mp = params.shape[-1]
    block_rows = min(BLOCK_ROWS, pl.next_power_of_2(height))
    block_cols = pl.next_power_of_2(width)
    row_blocks = -(-height // block_rows)
    squeezed = pl.squeezed if hasattr(pl, "squeezed") else None
    out = pl.pallas_call(
        functools.partial(_kernel, block_rows=block_rows, block_cols=block_cols),
        out_shape=jax.ShapeDtypeStruct((n, row_blocks * block_rows, block_cols), jnp.float32),
        grid=(n, row_blocks),
        in_specs=[pl.BlockSpec((squeezed, 4, mp), lambda i, j: (i, 0, 0))],
        out_specs=pl.BlockSpec((squeezed, block_rows, block_cols), lambda i, j: (i, j, 0)),
        interpret=interpret,
        # Triton, not Mosaic GPU (the GPU default of newer jax): the kernel is plain tile arithmetic
        compiler_params=pl_triton.CompilerParams(num_warps=4, num_stages=1),
    )(params)
    return out[:, :height, :width]
