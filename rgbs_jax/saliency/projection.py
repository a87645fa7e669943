"""Projection of world points into calibrated pinhole cameras (paper Eq. 2-3).

``[u, v, 1] ~ K (R P + t)`` with the conventions of :mod:`rgbs_jax.saliency.camera`: OpenCV camera
frame, pixel centres at integer coordinates, image bounds ``[-0.5, W - 0.5) x [-0.5, H - 0.5)``.
"""

from __future__ import annotations

import jax.numpy as jnp

from rgbs_jax import precise
from rgbs_jax.saliency.camera import CameraParams, _check_size

Array = jnp.ndarray

# Points closer to the camera plane than this (metres along the optical axis) are invalid. Keeps
# 1 / z bounded (no Inf/NaN) for points at or behind the camera.
MIN_DEPTH = 1e-6


def project_points(
    points, K, R, t, *, height: int, width: int, min_depth: float = MIN_DEPTH
) -> tuple[Array, Array, Array]:
    """Projects world points into a camera (or a batch of cameras).

    Args:
      points: ``(..., M, 3)`` world-frame positions in metres.
      K: ``(..., 3, 3)`` intrinsics in pixels.
      R: ``(..., 3, 3)`` world-to-camera rotation (OpenCV frame: +z forward, +y down).
      t: ``(..., 3)`` world-to-camera translation in metres.
      height, width: image size in pixels (static Python ints).
      min_depth: smallest camera-frame z (metres) that counts as in front of the camera.

    The leading axes of ``points`` and of ``K``/``R``/``t`` broadcast against each other, so e.g.
    points ``(M, 3)`` with cameras ``(C, 3, 3)``/``(C, 3)`` gives ``(C, M, ...)`` outputs, and points
    ``(B, 1, M, 3)`` with cameras ``(C, ...)`` gives ``(B, C, M, ...)``. Under ``jax.vmap`` each
    argument can equally be a mapped axis.

    Returns:
      uv: ``(..., M, 2)`` float32 pixel coordinates ``(u, v)`` (column, row), pixel centres at
        integers. Finite for every finite input: for points with ``z <= min_depth`` the division
        uses ``z = 1`` and the value is meaningless (``valid`` is false).
      depth: ``(..., M)`` float32 camera-frame z in metres (negative behind the camera).
      valid: ``(..., M)`` bool, true where ``z > min_depth``, ``uv`` is finite and
        ``-0.5 <= u < W - 0.5`` and ``-0.5 <= v < H - 0.5``.
    """
    height = _check_size("height", height)
    width = _check_size("width", width)
    points = jnp.asarray(points, jnp.float32)
    K = jnp.asarray(K, jnp.float32)
    R = jnp.asarray(R, jnp.float32)
    t = jnp.asarray(t, jnp.float32)
    if points.ndim < 2 or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (..., M, 3), got {points.shape}")
    if K.shape[-2:] != (3, 3):
        raise ValueError(f"K must have shape (..., 3, 3), got {K.shape}")
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"R must have shape (..., 3, 3), got {R.shape}")
    if t.shape[-1:] != (3,):
        raise ValueError(f"t must have shape (..., 3), got {t.shape}")

    # Camera axes gain a length-1 point axis so that they broadcast against (..., M, 3).
    x_cam = precise.einsum("...ij,...mj->...mi", R, points) + t[..., None, :]  # (..., M, 3)
    z = x_cam[..., 2]
    in_front = z > min_depth
    z_safe = jnp.where(in_front, z, 1.0)
    xn = x_cam[..., 0] / z_safe  # normalised image coordinates, (..., M)
    yn = x_cam[..., 1] / z_safe
    Kb = K[..., None, :, :]  # (..., 1, 3, 3)
    u = Kb[..., 0, 0] * xn + Kb[..., 0, 1] * yn + Kb[..., 0, 2]
    v = Kb[..., 1, 1] * yn + Kb[..., 1, 2]
    uv = jnp.stack([u, v], axis=-1)
    # Where invalid, keep uv finite even if x/y overflowed.
    finite = jnp.isfinite(u) & jnp.isfinite(v)
    uv = jnp.where(finite[..., None], uv, 0.0)
    valid = in_front & finite & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
    return uv, z, valid


def project_points_camera(points, camera: CameraParams, *, height: int, width: int) -> tuple[Array, Array, Array]:
    """:func:`project_points` with a :class:`CameraParams` (same shapes and broadcasting)."""
    return project_points(points, camera.K, camera.R, camera.t, height=height, width=width)
