"""Ablation variants of the saliency input (paper Table 3 RGB Overlay, Table 4 misalignment)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

Array = jnp.ndarray


def render_rgb_overlay(rgb, saliency, color=(1.0, 0.0, 0.0), alpha=1.0) -> Array:
    """Draws the saliency into the RGB image (Table 3 "RGB Overlay": 3 channels, no 4th).

    Per pixel, the colour is alpha-blended with opacity ``w = alpha * S``:
    ``out = (1 - w) rgb + w color``. The paper does not give its blend weight; with the default
    ``alpha = 1`` the opacity is the saliency itself (a saturated contact's centre is pure colour).

    Args:
      rgb: ``(..., H, W, 3)`` float image in [0, 1].
      saliency: ``(..., H, W)`` map in [0, 1] (leading axes broadcast against ``rgb``'s).
      color: RGB triple in [0, 1].
      alpha: overall opacity in [0, 1] (scalar, may be traced).

    Returns:
      ``(..., H, W, 3)`` float32 image in [0, 1].
    """
    rgb = jnp.asarray(rgb, jnp.float32)
    saliency = jnp.asarray(saliency, jnp.float32)
    if rgb.ndim < 3 or rgb.shape[-1] != 3:
        raise ValueError(f"rgb must have shape (..., H, W, 3), got {rgb.shape}")
    if saliency.ndim < 2 or saliency.shape[-2:] != rgb.shape[-3:-1]:
        raise ValueError(
            f"saliency must have shape (..., H, W) = (..., {rgb.shape[-3]}, "
            f"{rgb.shape[-2]}) matching rgb {rgb.shape}, got {saliency.shape}"
        )
    color_np = np.asarray(color, dtype=np.float64)
    if color_np.shape != (3,) or not np.all((color_np >= 0) & (color_np <= 1)):
        raise ValueError(f"color must be an RGB triple in [0, 1], got {color!r}")
    if isinstance(alpha, (int, float, np.integer, np.floating)) and not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha!r}")
    w = alpha * jnp.clip(saliency, 0.0, 1.0)[..., None]  # (..., H, W, 1)
    return (1.0 - w) * rgb + w * jnp.asarray(color_np, jnp.float32)


def shift_saliency(saliency, dx, dy) -> Array:
    """Misaligned saliency of Table 4: ``S_d(x, y) = S((x - dx) mod W, (y - dy) mod H)``.

    ``x`` is the column (width) index and ``y`` the row, so content moves ``dx`` pixels right and
    ``dy`` pixels down, wrapping around (``jnp.roll`` by ``(dy, dx)`` over the last two axes).

    Args:
      saliency: ``(..., H, W)`` map(s).
      dx, dy: integer pixel shifts (Python ints or traced int scalars, e.g. sampled per trial).

    Returns:
      ``(..., H, W)`` shifted map(s), same dtype.
    """
    saliency = jnp.asarray(saliency)
    if saliency.ndim < 2:
        raise ValueError(f"saliency must have shape (..., H, W), got {saliency.shape}")
    for name, value in (("dx", dx), ("dy", dy)):
        dtype = jnp.result_type(value)
        if isinstance(value, bool) or not jnp.issubdtype(dtype, jnp.integer):
            raise TypeError(f"{name} must be an integer pixel shift, got {value!r}")
    return jnp.roll(saliency, (dy, dx), axis=(-2, -1))
