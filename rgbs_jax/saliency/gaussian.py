"""Force-modulated Gaussian saliency maps (paper Eq. 4, App. A.1 Eq. 6).

For the valid projected contacts ``i`` of one camera,

    S(u, v) = max_i  a_i exp(-((u - u_i)^2 + (v - v_i)^2) / (2 sigma_i^2)),

with ``f~_i = tanh(gamma f_i / F_limit_i)`` and, in ``mode="force"``, ``a_i = f~_i`` and
``sigma_i = sigma_min + f~_i (sigma_max - sigma_min)`` (``sigma_min == sigma_max`` gives the
constant-width rendering of the real robot); in ``mode="binary"`` (the Binary RGB-S ablation),
``a_i = 1`` and ``sigma_i = sigma_min``. Contacts that are invalid (off-image, behind the camera)
or have ``f_i <= 0`` (or a non-finite force) contribute nothing; with no contact the map is zero.
Pixel ``(u, v)`` is ``S[v, u]``, pixel centres at integer coordinates.

Algorithm (:func:`render_saliency`): the 2-D Gaussian is separable,
``exp(-(du^2 + dv^2) / 2s^2) = gx(u) gy(v)``, so each contact needs two 1-D vectors ``(W,)`` and
``(H,)``; a ``lax.scan`` over chunks of ``contacts_per_step`` contacts folds the outer products
``gy gx^T`` into a running ``(H, W)`` max with an unrolled elementwise ``maximum`` (one fused
loop per step). Memory is ``O(H W + M (H + W))``, compute ``O(H W M)`` multiply-max, and the result
is exact (no truncation): it equals the dense evaluation up to float32 rounding (~1e-7).
:func:`render_saliency_dense` is the obviously-correct ``O(H W M)``-memory reference.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from rgbs_jax.saliency.camera import CameraParams, _check_size
from rgbs_jax.saliency.pallas import batched_renderer
from rgbs_jax.saliency.projection import project_points

Array = jnp.ndarray

MODES = ("force", "binary")
# The paper's simulation widths (App. A.1): px of a 224 x 224 image, force-dependent between them.
SIGMA_MIN = 4.0
SIGMA_MAX = 12.0
# Contacts folded into the running max per scan step (``contacts_per_step=None``), per backend.
# CPU: XLA's CPU fusion heuristics make some chunk sizes much slower than 16. GPU: each step reads
# and writes the (H, W) running max once and does 2 flops per pixel and contact, so a few contacts
# per step are memory-bound and 64 are not; `python -m rgbs_jax.bench.saliency` measures
# 1/16/64/256 on the device (the measurements: docs/findings.md#presets-and-constants-why-they-are-what-they-are).
_CONTACTS_PER_STEP_BY_BACKEND = {"cpu": 16}
_CONTACTS_PER_STEP_OTHERWISE = 64
# How the running max is computed (``renderer=None``: the default); all give the same maps:
#   "fold": the chunked chain of maxima above (XLA);
#   "reduce": one max-reduction over the contacts of the separable products (where XLA fuses the
#     products into the reduction's input no (M, H, W) array is stored; not checked on a GPU);
#   "pallas": one Pallas kernel per (map, block of rows), each pixel written once
#     (:mod:`rgbs_jax.saliency.pallas`; Pallas' interpreter off a GPU, for tests only).
# `python -m rgbs_jax.bench.saliency` measures all three against the dense baseline.
# Fold on every backend until a GPU run of the benchmark says otherwise.
RENDERERS = ("fold", "reduce", "pallas")
_DEFAULT_RENDERER = "fold"


def default_contacts_per_step() -> int:
    """The ``contacts_per_step`` used when None is passed, for ``jax.default_backend()``."""
    return _CONTACTS_PER_STEP_BY_BACKEND.get(jax.default_backend(), _CONTACTS_PER_STEP_OTHERWISE)


def default_renderer() -> str:
    """The ``renderer`` used when None is passed."""
    return _DEFAULT_RENDERER


def _check_static(height, width, sigma_min, sigma_max, mode, contacts_per_step=1):
    height = _check_size("height", height)
    width = _check_size("width", width)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    for name, value in (("sigma_min", sigma_min), ("sigma_max", sigma_max)):
        if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool):
            raise TypeError(f"{name} must be a static Python float, got {value!r}")
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be finite and > 0 pixels, got {value!r}")
    if sigma_max < sigma_min:
        raise ValueError(f"sigma_max must be >= sigma_min, got {sigma_min=} and {sigma_max=}")
    _check_size("contacts_per_step", contacts_per_step)
    return height, width, float(sigma_min), float(sigma_max)


def _check_traced_scalars(gamma, f_limit):
    """Refuses concrete non-positive gamma / f_limit (traced values cannot be checked)."""
    for name, value in (("gamma", gamma), ("f_limit", f_limit)):
        try:
            arr = np.asarray(value, dtype=np.float64)
        except jax.errors.TracerArrayConversionError:
            continue
        if not np.all(np.isfinite(arr)) or not np.all(arr > 0):
            raise ValueError(f"{name} must be finite and > 0, got {value!r}")


def _broadcast_inputs(uv, valid, force, f_limit):
    uv = jnp.asarray(uv, jnp.float32)
    valid = jnp.asarray(valid)
    force = jnp.asarray(force, jnp.float32)
    if valid.dtype != jnp.bool_:
        raise TypeError(f"valid must be a bool array, got dtype {valid.dtype}")
    if uv.ndim < 2 or uv.shape[-1] != 2:
        raise ValueError(f"uv must have shape (..., M, 2), got {uv.shape}")
    if valid.shape != uv.shape[:-1]:
        raise ValueError(f"valid must have shape uv.shape[:-1] = {uv.shape[:-1]}, got {valid.shape}")
    try:
        force = jnp.broadcast_to(force, valid.shape)
        f_limit = jnp.broadcast_to(jnp.asarray(f_limit, jnp.float32), valid.shape)
    except ValueError:
        raise ValueError(
            f"force {jnp.shape(force)} and f_limit {jnp.shape(f_limit)} must broadcast to the "
            f"contacts' shape {valid.shape}"
        ) from None
    return uv, valid, force, f_limit


def contact_amplitude_sigma(
    valid,
    force,
    *,
    gamma=1.0,
    f_limit=1.0,
    sigma_min: float = SIGMA_MIN,
    sigma_max: float = SIGMA_MAX,
    mode: str = "force",
) -> tuple[Array, Array]:
    """Per-contact peak intensity and width (pixels). Shapes ``(..., M)`` in, ``(..., M)`` out.

    Inactive contacts (``~valid``, ``force <= 0`` or non-finite) get amplitude 0 and ``sigma_min``.
    """
    active = valid & (force > 0) & jnp.isfinite(force)
    f_norm = jnp.tanh(gamma * jnp.where(active, force, 0.0) / f_limit)  # f~ in [0, 1)
    f_norm = jnp.where(active & jnp.isfinite(f_norm), f_norm, 0.0)
    if mode == "binary":
        amp = active.astype(jnp.float32)
        sigma = jnp.full_like(amp, sigma_min)
    else:
        amp = f_norm
        sigma = sigma_min + f_norm * (sigma_max - sigma_min)
    return amp, sigma


def _separable_factors(uv, amp, inv2s2, height, width):
    """The 1-D factors of each contact's Gaussian: gx (M, W) and amp * gy (M, H), whose outer
    product is its (H, W) map. uv (M, 2), amp and inv2s2 = 1 / (2 sigma^2) (M,)."""
    xs = jnp.arange(width, dtype=jnp.float32)
    ys = jnp.arange(height, dtype=jnp.float32)
    gx = jnp.exp(-jnp.square(xs[None, :] - uv[:, 0:1]) * inv2s2[:, None])
    gy = amp[:, None] * jnp.exp(-jnp.square(ys[None, :] - uv[:, 1:2]) * inv2s2[:, None])
    return gx, gy


def _render_one(uv, amp, sigma, height, width, contacts_per_step):
    """Separable chunked running max for one map: uv (M, 2), amp/sigma (M,) -> (H, W).

    With more contacts than one chunk, the drawn ones (amplitude > 0) are moved to the front (a
    stable partition) and only the chunks that hold them are folded in (a loop with a traced trip
    count): dense simulated contacts are mostly inactive, and an inactive contact adds exact zeros
    to the running max, so skipping it changes nothing.
    """
    m = uv.shape[0]
    chunk = min(contacts_per_step, max(m, 1))
    n_steps = max(1, -(-m // chunk))
    pad = n_steps * chunk - m
    inv2s2 = 0.5 / jnp.square(sigma)
    if n_steps > 1:
        order = jnp.argsort(jnp.where(amp > 0, 0, 1), stable=True)
        uv, amp, inv2s2 = uv[order], amp[order], inv2s2[order]
    # Padding contacts have amplitude 0: they add exact zeros to the running max.
    uv = jnp.pad(uv, ((0, pad), (0, 0))).reshape(n_steps, chunk, 2)
    amp_c = jnp.pad(amp, (0, pad)).reshape(n_steps, chunk)
    inv2s2 = jnp.pad(inv2s2, (0, pad), constant_values=1.0).reshape(n_steps, chunk)

    def fold(smap, c_uv, c_amp, c_inv):
        gx, gy = _separable_factors(c_uv, c_amp, c_inv, height, width)  # (chunk, W), (chunk, H)
        for k in range(chunk):  # unrolled, so that XLA can fuse the chain into elementwise loops
            smap = jnp.maximum(smap, gy[k][:, None] * gx[k][None, :])
        return smap

    smap0 = jnp.zeros((height, width), jnp.float32)
    if n_steps == 1:
        return fold(smap0, uv[0], amp_c[0], inv2s2[0])
    n_drawn = jnp.sum(amp > 0)
    n_chunks = (n_drawn + chunk - 1) // chunk
    return jax.lax.fori_loop(0, n_chunks, lambda i, smap: fold(smap, uv[i], amp_c[i], inv2s2[i]), smap0)


def _render_reduce(uv, amp, sigma, height, width):
    """One map as a max-reduction over contacts of the separable products: (M, 2), (M,) -> (H, W)."""
    gx, gy = _separable_factors(uv, amp, 0.5 / jnp.square(sigma), height, width)
    return jnp.max(gy[:, :, None] * gx[:, None, :], axis=0, initial=0.0)


def render_saliency(
    uv,
    valid,
    force,
    *,
    height: int,
    width: int,
    sigma_min: float = SIGMA_MIN,
    sigma_max: float = SIGMA_MAX,
    gamma=1.0,
    f_limit=1.0,
    mode: str = "force",
    contacts_per_step: int | None = None,
    renderer: str | None = None,
) -> Array:
    """Renders the saliency map(s) of projected contacts (paper Eq. 4; module docstring).

    Args:
      uv: ``(..., M, 2)`` pixel coordinates ``(u, v)`` from :func:`project_points`.
      valid: ``(..., M)`` bool, contacts to draw (in front of the camera and inside the image).
      force: ``(..., M)`` (or broadcastable) force magnitudes in newtons (or contact intensities).
      height, width: map size in pixels. Static.
      sigma_min, sigma_max: kernel widths in pixels (static Python floats; paper: 4 and 12 in
        simulation; equal values give a constant width).
      gamma: force scaling (traced scalar).
      f_limit: saturation force ``F_limit`` in newtons: a scalar or one per contact/node,
        broadcastable to ``force`` (traced).
      mode: ``"force"`` (force-aware RGB-S) or ``"binary"`` (Binary RGB-S ablation). Static.
      contacts_per_step: contacts folded into the running max per scan step (static; performance
        only, the result does not depend on it). None: :func:`default_contacts_per_step`.
      renderer: one of :data:`RENDERERS` (static; performance only, the maps agree to float32
        rounding). None: :func:`default_renderer`.

    Leading axes ``...`` are independent maps (e.g. worlds x cameras), rendered with ``jax.vmap``;
    the function can equally be wrapped in ``jax.vmap``/``jax.jit`` (with the static arguments
    bound, e.g. via ``functools.partial``).

    Returns:
      ``(..., H, W)`` float32 saliency in ``[0, 1]``.
    """
    if contacts_per_step is None:
        contacts_per_step = default_contacts_per_step()
    if renderer is None:
        renderer = default_renderer()
    if renderer not in RENDERERS:
        raise ValueError(f"renderer must be one of {RENDERERS}, got {renderer!r}")
    height, width, sigma_min, sigma_max = _check_static(height, width, sigma_min, sigma_max, mode, contacts_per_step)
    _check_traced_scalars(gamma, f_limit)
    uv, valid, force, f_limit = _broadcast_inputs(uv, valid, force, f_limit)
    batch = valid.shape[:-1]
    m = valid.shape[-1]
    if m == 0:  # no contacts: Eq. 4's max over an empty set is the background, 0
        return jnp.zeros(batch + (height, width), jnp.float32)
    amp, sigma = contact_amplitude_sigma(
        valid, force, gamma=gamma, f_limit=f_limit, sigma_min=sigma_min, sigma_max=sigma_max, mode=mode
    )
    uv = jnp.where((amp > 0)[..., None] & jnp.isfinite(uv), uv, 0.0)  # no NaN from dropped contacts
    if renderer == "pallas":
        out = batched_renderer(height, width)(uv.reshape((-1, m, 2)), amp.reshape((-1, m)), sigma.reshape((-1, m)))
        return out.reshape(batch + (height, width))
    if renderer == "reduce":

        def render(a, b, c):
            return _render_reduce(a, b, c, height, width)
    else:

        def render(a, b, c):
            return _render_one(a, b, c, height, width, contacts_per_step)

    if not batch:
        return render(uv, amp, sigma)
    out = jax.vmap(render)(uv.reshape((-1, m, 2)), amp.reshape((-1, m)), sigma.reshape((-1, m)))
    return out.reshape(batch + (height, width))


def render_saliency_dense(
    uv,
    valid,
    force,
    *,
    height: int,
    width: int,
    sigma_min: float = SIGMA_MIN,
    sigma_max: float = SIGMA_MAX,
    gamma=1.0,
    f_limit=1.0,
    mode: str = "force",
) -> Array:
    """Reference for :func:`render_saliency`: Eq. 4 evaluated on a dense ``(..., M, H, W)`` array.

    Same arguments and result; memory ``O(M H W)`` per map. Benchmark baseline and test oracle.
    """
    height, width, sigma_min, sigma_max = _check_static(height, width, sigma_min, sigma_max, mode)
    _check_traced_scalars(gamma, f_limit)
    uv, valid, force, f_limit = _broadcast_inputs(uv, valid, force, f_limit)
    amp, sigma = contact_amplitude_sigma(
        valid, force, gamma=gamma, f_limit=f_limit, sigma_min=sigma_min, sigma_max=sigma_max, mode=mode
    )
    uv = jnp.where((amp > 0)[..., None] & jnp.isfinite(uv), uv, 0.0)
    u = jnp.arange(width, dtype=jnp.float32)[None, :]  # (1, W)
    v = jnp.arange(height, dtype=jnp.float32)[:, None]  # (H, 1)
    d2 = jnp.square(u - uv[..., 0, None, None]) + jnp.square(v - uv[..., 1, None, None])  # (..., M, H, W)
    g = amp[..., None, None] * jnp.exp(-d2 / (2.0 * jnp.square(sigma[..., None, None])))
    return jnp.max(g, axis=-3, initial=0.0)


def render_saliency_views(
    points,
    force,
    cameras: CameraParams,
    *,
    height: int,
    width: int,
    sigma_min: float = SIGMA_MIN,
    sigma_max: float = SIGMA_MAX,
    gamma=1.0,
    f_limit=1.0,
    mode: str = "force",
    contacts_per_step: int | None = None,
    renderer: str | None = None,
) -> Array:
    """Projects world-frame contacts into each of C cameras and renders one map per camera.

    Args:
      points: ``(M, 3)`` contact (or tactile node) positions in the world frame, metres.
      force: ``(M,)`` force magnitudes in newtons.
      cameras: :class:`CameraParams` stacked over cameras: ``K (C, 3, 3)``, ``R (C, 3, 3)``,
        ``t (C, 3)``.
      height, width, sigma_min, sigma_max, gamma, f_limit, mode, contacts_per_step, renderer: as in
        :func:`render_saliency`.

    Returns:
      ``(C, H, W)`` float32 saliency maps. Wrap in ``jax.vmap`` for a batch of worlds.
    """
    K, R, t = (jnp.asarray(a, jnp.float32) for a in cameras)
    if K.ndim != 3 or R.ndim != 3 or t.ndim != 2:
        raise ValueError(
            "cameras must be stacked over a camera axis: K (C, 3, 3), R (C, 3, 3), t (C, 3); got "
            f"K {K.shape}, R {R.shape}, t {t.shape}"
        )
    points = jnp.asarray(points, jnp.float32)
    if points.ndim != 2 or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (M, 3), got {points.shape}")
    uv, _, valid = project_points(points, K, R, t, height=height, width=width)  # (C, M, ...)
    return render_saliency(
        uv,
        valid,
        force,
        height=height,
        width=width,
        sigma_min=sigma_min,
        sigma_max=sigma_max,
        gamma=gamma,
        f_limit=f_limit,
        mode=mode,
        contacts_per_step=contacts_per_step,
        renderer=renderer,
    )
