"""Spatial softmax keypoint pooling (Levine et al. 2016; diffusion_policy / LeRobot / robomimic).

A feature map ``(N, H, W, C)`` becomes ``K`` keypoints: a 1x1 convolution (with bias) maps ``C`` to
``K`` channels, a softmax over the ``H * W`` positions of each channel gives an attention map, and
its expected image coordinate is the keypoint. Coordinates are ``x = linspace(-1, 1, W)`` along
width and ``y = linspace(-1, 1, H)`` along height (the first/last pixel centres sit at -1/+1),
exactly LeRobot's ``pos_grid``. The output is flattened keypoint-major, ``[x_0, y_0, x_1, y_1,
...]``, i.e. ``2K`` values in [-1, 1] (64 for the paper's K = 32).

Temperature (robomimic's option): the logits are divided by ``temperature`` before the softmax;
``learnable_temperature=True`` makes it a parameter ``temperature`` (initialized to the given value),
otherwise it is the fixed constant (LeRobot uses a fixed 1.0, the default).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from rgbs_jax.models.conv import Conv

Array = jax.Array


def keypoint_grid(height: int, width: int) -> Array:
    """``(H * W, 2)`` float32 grid of (x, y) pixel-centre coordinates in [-1, 1], row-major."""
    xs = jnp.linspace(-1.0, 1.0, width, dtype=jnp.float32)
    ys = jnp.linspace(-1.0, 1.0, height, dtype=jnp.float32)
    gx, gy = jnp.meshgrid(xs, ys)  # (H, W) each, indexing "xy" like np.meshgrid
    return jnp.stack([gx.reshape(-1), gy.reshape(-1)], axis=-1)


def expected_keypoints(logits: Array, temperature: Array | float = 1.0) -> Array:
    """Soft-argmax of each channel of ``logits``.

    Args:
      logits: ``(N, H, W, K)`` attention logits.
      temperature: positive scalar dividing the logits.

    Returns:
      ``(N, 2K)`` expected coordinates, keypoint-major ``[x_0, y_0, x_1, y_1, ...]``.
    """
    n, h, w, k = logits.shape
    flat = jnp.moveaxis(logits.reshape(n, h * w, k), 1, 2)  # (N, K, H*W)
    attention = jax.nn.softmax(flat / temperature, axis=-1)
    xy = attention @ keypoint_grid(h, w)  # (N, K, 2)
    return xy.reshape(n, 2 * k)


class SpatialSoftmax(nn.Module):
    """``(N, H, W, C) -> (N, 2K)`` keypoints in [-1, 1].

    Attributes:
      num_keypoints: K (paper: 32). ``None`` skips the 1x1 conv and uses the C input channels.
      temperature: softmax temperature (initial value when learnable).
      learnable_temperature: whether the temperature is a trained parameter.
    """

    num_keypoints: int | None = 32
    temperature: float = 1.0
    learnable_temperature: bool = False

    @nn.compact
    def __call__(self, features: Array) -> Array:
        if features.ndim != 4:
            raise ValueError(f"SpatialSoftmax input must be (N, H, W, C), got shape {features.shape}")
        if self.temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {self.temperature}")
        x = features
        if self.num_keypoints is not None:
            x = Conv(self.num_keypoints, (1, 1), name="keypoint_conv")(x)
        if self.learnable_temperature:
            temp = self.param("temperature", lambda _: jnp.asarray(self.temperature, jnp.float32))
        else:
            temp = self.temperature
        return expected_keypoints(x, temp)
