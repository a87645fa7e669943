"""Saliency maps of contacts: the one function that every consumer calls (the env each step, the
trainer on stored dense contacts, the runtime on the 44 node readings), so that the rendering the
runtime sees is the rendering training used. A `SaliencyConfig` (`rgbs_jax.saliency.config`) says
how; the Gaussian renderer (`rgbs_jax.saliency.gaussian`) draws.
"""

from __future__ import annotations

import jax.numpy as jnp

from rgbs_jax.saliency.camera import CameraParams
from rgbs_jax.saliency.config import SaliencyConfig
from rgbs_jax.saliency.gaussian import render_saliency_views
from rgbs_jax.saliency.variants import shift_saliency


def saliency_from_contacts(
    positions, magnitudes, cameras: CameraParams, config: SaliencyConfig, *, image_size: int, active=None
):
    """Saliency maps of one world's contacts in each camera.

    Args:
      positions: (M, 3) world positions of the contacts or tactile nodes (m).
      magnitudes: (M,) force magnitudes (N); zero where there is no contact.
      cameras: `CameraParams` stacked over C cameras (K (C,3,3), R (C,3,3), t (C,3)).
      config: the `SaliencyConfig` (static).
      image_size: square map side (pixels, static).
      active: optional (M,) bool; inactive contacts draw nothing.

    Returns:
      (C, H, W) float32 in [0, 1]. Wrap in `jax.vmap` for worlds.
    """
    force = jnp.asarray(magnitudes, jnp.float32)
    if active is not None:
        force = jnp.where(active, force, 0.0)
    sigma_min, sigma_max = config.sigmas(image_size)
    maps = render_saliency_views(
        positions,
        force,
        cameras,
        height=image_size,
        width=image_size,
        sigma_min=sigma_min,
        sigma_max=sigma_max,
        gamma=config.gamma,
        f_limit=config.f_limit,
        mode=config.mode,
    )
    if config.shift != (0, 0):
        maps = shift_saliency(maps, config.shift[0], config.shift[1])
    return maps
