"""Pinhole camera model: intrinsics K, extrinsics (R, t), and conversions from MuJoCo and RealSense.

Conventions (OpenCV, see DESIGN.md):

* ``x_cam = R @ x_world + t``; camera frame +x right, +y down, +z forward (metres).
* ``[u, v, 1] ~ K @ x_cam``; pixel coordinates in pixels with **pixel centres at integer
  coordinates**: the top-left pixel's centre is ``(0, 0)``, its top-left corner ``(-0.5, -0.5)``,
  and the image covers ``[-0.5, W - 0.5) x [-0.5, H - 0.5)``. ``u`` indexes columns (width),
  ``v`` rows (height): pixel ``(u, v)`` is ``image[v, u]``.

MuJoCo cameras look along their local -z axis with +y up and +x right
(:func:`opencv_extrinsics_from_mujoco` converts). MuJoCo Warp's renderer (``render_util.compute_ray``,
fovy branch) casts the ray of pixel ``(px, py)`` through the camera-frame point
``x = -hw + 2 hw (px + 0.5) / W``, ``y = hh - 2 hh (py + 0.5) / H``, ``z = -znear`` with
``hh = znear tan(fovy / 2)`` and ``hw = hh W / H``. Dividing by ``-z``, flipping y and z into the
OpenCV frame and solving for ``px`` gives

    px = f x_cv / z_cv + (W - 1) / 2,    py = f y_cv / z_cv + (H - 1) / 2,    f = (H / 2) / tan(fovy / 2),

i.e. square pixels, ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2`` in the pixel-centres-at-integers
convention: :func:`intrinsics_from_fovy`. Row 0 of MuJoCo Warp's image is ``py = 0`` (the top).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from rgbs_jax import precise

Array = jnp.ndarray


class CameraParams(NamedTuple):
    """One calibrated pinhole camera, or several stacked along leading axes.

    Attributes:
      K: ``(..., 3, 3)`` intrinsics in pixels (pixel centres at integer coordinates).
      R: ``(..., 3, 3)`` world-to-camera rotation (OpenCV camera frame).
      t: ``(..., 3)`` world-to-camera translation in metres: ``x_cam = R @ x_world + t``.
    """

    K: Array
    R: Array
    t: Array


def make_camera_params(K, R, t, *, atol: float = 1e-4) -> CameraParams:
    """Validated :class:`CameraParams` from concrete arrays (e.g. a calibration file).

    Refuses (ValueError naming the field and the value): wrong shapes, non-finite entries, ``R`` not
    a rotation (``R R^T = I`` and ``det R = +1`` within ``atol``), ``K`` not of the form
    ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` with ``fx, fy > 0``. Leading (camera) axes must agree.

    Args:
      K: ``(..., 3, 3)`` intrinsics in pixels; R: ``(..., 3, 3)``; t: ``(..., 3)`` metres.

    Returns:
      ``CameraParams`` of float32 arrays.
    """
    K_np, R_np, t_np = (np.asarray(a, dtype=np.float64) for a in (K, R, t))
    if K_np.shape[-2:] != (3, 3) or R_np.shape[-2:] != (3, 3) or t_np.shape[-1:] != (3,):
        raise ValueError(
            f"expected K (..., 3, 3), R (..., 3, 3), t (..., 3); got K {K_np.shape}, R {R_np.shape}, t {t_np.shape}"
        )
    if not (K_np.shape[:-2] == R_np.shape[:-2] == t_np.shape[:-1]):
        raise ValueError(
            f"K, R, t leading (camera) axes differ: {K_np.shape[:-2]}, {R_np.shape[:-2]}, {t_np.shape[:-1]}"
        )
    for name, arr in (("K", K_np), ("R", R_np), ("t", t_np)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} has non-finite entries: {arr.tolist()}")
    ortho = np.abs(np.einsum("...ij,...kj->...ik", R_np, R_np) - np.eye(3)).max(initial=0.0)
    det = np.linalg.det(R_np)
    if ortho > atol or np.any(np.abs(det - 1.0) > atol):
        raise ValueError(f"R is not a rotation matrix (max |R R^T - I| = {ortho:.3g}, det = {det}): {R_np.tolist()}")
    if np.any(np.abs(K_np[..., 1, 0]) > 0) or np.any(np.abs(K_np[..., 2, :2]) > 0) or np.any(K_np[..., 2, 2] != 1.0):
        raise ValueError(f"K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {K_np.tolist()}")
    if np.any(K_np[..., 0, 0] <= 0) or np.any(K_np[..., 1, 1] <= 0):
        raise ValueError(f"K's focal lengths fx, fy must be > 0, got {K_np.tolist()}")
    return CameraParams(jnp.asarray(K_np, jnp.float32), jnp.asarray(R_np, jnp.float32), jnp.asarray(t_np, jnp.float32))


def stack_cameras(cameras) -> CameraParams:
    """Stacks a sequence of single-camera :class:`CameraParams` along a new leading camera axis."""
    cameras = list(cameras)
    if not cameras:
        raise ValueError("stack_cameras needs at least one camera, got an empty sequence")
    return CameraParams(*(jnp.stack([jnp.asarray(c[i], jnp.float32) for c in cameras]) for i in range(3)))


def _check_size(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be a positive int, got {value!r} ({type(value).__name__})")
    if value <= 0:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def _check_positive_float(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return v


def _check_finite_float(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def intrinsics_matrix(fx, fy, cx, cy) -> Array:
    """Builds ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (float32, shape ``(..., 3, 3)``).

    Args:
      fx, fy: focal lengths in pixels (> 0); scalars or arrays broadcastable to each other.
      cx, cy: principal point in pixels, pixel centres at integer coordinates (an image of width W
        has its centre at ``(W - 1) / 2``).

    Concrete (non-traced) Python/NumPy inputs are validated; traced inputs are not.
    """
    for name, value in (("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy)):
        if isinstance(value, (int, float, np.integer, np.floating, np.ndarray)):
            arr = np.asarray(value, dtype=np.float64)
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite, got {value!r}")
            if name in ("fx", "fy") and not np.all(arr > 0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
    fx, fy, cx, cy = jnp.broadcast_arrays(*(jnp.asarray(a, jnp.float32) for a in (fx, fy, cx, cy)))
    zero, one = jnp.zeros_like(fx), jnp.ones_like(fx)
    rows = [
        jnp.stack([fx, zero, cx], axis=-1),
        jnp.stack([zero, fy, cy], axis=-1),
        jnp.stack([zero, zero, one], axis=-1),
    ]
    return jnp.stack(rows, axis=-2)


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> Array:
    """Intrinsics of a MuJoCo camera with vertical field of view ``fovy_deg`` rendered at W x H.

    Square pixels, ``fx = fy = (H / 2) / tan(fovy / 2)``, principal point at the image centre in the
    pixel-centres-at-integers convention: ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``. This is exactly
    the ray MuJoCo Warp casts for pixel ``(px, py)`` (through its centre ``px + 0.5`` measured from the
    image's left edge; see the module docstring), so a world point projected with this K and
    :func:`opencv_extrinsics_from_mujoco` lands on the pixel whose rendered ray passes through it.

    Args:
      fovy_deg: vertical field of view in degrees, in (0, 180) (MuJoCo's ``cam_fovy``).
      width, height: image size in pixels.

    Returns:
      ``(3, 3)`` float32 K.
    """
    width = _check_size("width", width)
    height = _check_size("height", height)
    fovy = _check_finite_float("fovy_deg", fovy_deg)
    if not 0.0 < fovy < 180.0:
        raise ValueError(f"fovy_deg must be in (0, 180) degrees, got {fovy_deg!r}")
    f = 0.5 * height / math.tan(math.radians(fovy) / 2.0)
    return intrinsics_matrix(f, f, 0.5 * (width - 1), 0.5 * (height - 1))


def realsense_intrinsics(width: int, height: int, ppx, ppy, fx, fy) -> Array:
    """K from RealSense (``rs2_intrinsics``) fields of a ``width x height`` stream.

    librealsense uses the same convention as OpenCV (``pixel = x / z * fx + ppx``, pixel centres at
    integer coordinates), so K is ``[[fx, 0, ppx], [0, fy, ppy], [0, 0, 1]]``. The principal point is
    checked to lie inside the image (a malformed calibration is refused).

    Returns:
      ``(3, 3)`` float32 K.
    """
    width = _check_size("width", width)
    height = _check_size("height", height)
    fx = _check_positive_float("fx", fx)
    fy = _check_positive_float("fy", fy)
    ppx = _check_finite_float("ppx", ppx)
    ppy = _check_finite_float("ppy", ppy)
    if not -0.5 <= ppx < width - 0.5:
        raise ValueError(f"ppx must lie inside the image [-0.5, {width - 0.5}), got {ppx!r}")
    if not -0.5 <= ppy < height - 0.5:
        raise ValueError(f"ppy must lie inside the image [-0.5, {height - 0.5}), got {ppy!r}")
    return intrinsics_matrix(fx, fy, ppx, ppy)


def centre_crop_box(
    width: int, height: int, crop_width: int | None = None, crop_height: int | None = None
) -> tuple[int, int, int, int]:
    """``(x0, y0, crop_width, crop_height)`` of a centred crop (default: the largest centred square).

    Odd margins put the extra pixel on the right/bottom (``x0 = (W - w) // 2``), as
    ``image[y0:y0 + h, x0:x0 + w]`` slicing does in the usual centre-crop code.
    """
    width = _check_size("width", width)
    height = _check_size("height", height)
    side = min(width, height)
    crop_width = _check_size("crop_width", side if crop_width is None else crop_width)
    crop_height = _check_size("crop_height", side if crop_height is None else crop_height)
    if crop_width > width or crop_height > height:
        raise ValueError(f"crop {crop_width}x{crop_height} does not fit in the image {width}x{height}")
    return (width - crop_width) // 2, (height - crop_height) // 2, crop_width, crop_height


def crop_resize_intrinsics(
    K, *, width: int, height: int, out_width: int, out_height: int, crop: tuple[int, int, int, int] | None = None
) -> Array:
    """Intrinsics after cropping ``image[y0:y0+h, x0:x0+w]`` and resizing the crop to out_w x out_h.

    Cropping shifts the principal point: ``c' = c - x0``. Resizing maps the crop's pixel-grid
    corners onto the output's (the convention of ``cv2.resize``, ``PIL.Image.resize``,
    ``jax.image.resize``: the crop's edge ``-0.5`` goes to ``-0.5`` and ``w - 0.5`` to
    ``out_w - 0.5``), so with ``s = out_w / w``: ``u' + 0.5 = s (u + 0.5)``, i.e.
    ``fx' = s fx`` and ``cx' = s (cx - x0 + 0.5) - 0.5`` (same for y with ``out_h / h``).

    Example: the D435 colour stream 640x480 centre-cropped to 480x480 (``crop=None``) and resized to
    224x224: ``crop_resize_intrinsics(K, width=640, height=480, out_width=224, out_height=224)``.

    Args:
      K: ``(..., 3, 3)`` intrinsics of the full ``width x height`` image (zero skew).
      width, height: size of the image K belongs to.
      out_width, out_height: size after resizing.
      crop: ``(x0, y0, w, h)`` crop box in integer pixels; default :func:`centre_crop_box`
        (the largest centred square).

    Returns:
      ``(..., 3, 3)`` float32 K of the cropped and resized image.
    """
    width = _check_size("width", width)
    height = _check_size("height", height)
    out_width = _check_size("out_width", out_width)
    out_height = _check_size("out_height", out_height)
    if crop is None:
        crop = centre_crop_box(width, height)
    if len(crop) != 4:
        raise ValueError(f"crop must be (x0, y0, w, h), got {crop!r}")
    x0, y0, cw, ch = crop
    for name, value in (("crop x0", x0), ("crop y0", y0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} must be a non-negative int, got {value!r}")
    cw = _check_size("crop w", cw)
    ch = _check_size("crop h", ch)
    if x0 + cw > width or y0 + ch > height:
        raise ValueError(f"crop {crop!r} exceeds the image {width}x{height}")
    K = jnp.asarray(K, jnp.float32)
    if K.shape[-2:] != (3, 3):
        raise ValueError(f"K must have shape (..., 3, 3), got {K.shape}")
    sx, sy = out_width / cw, out_height / ch
    return intrinsics_matrix(
        sx * K[..., 0, 0],
        sy * K[..., 1, 1],
        sx * (K[..., 0, 2] - x0 + 0.5) - 0.5,
        sy * (K[..., 1, 2] - y0 + 0.5) - 0.5,
    )


# OpenCV axes expressed in MuJoCo camera axes: x_cv = x_mj, y_cv = -y_mj, z_cv = -z_mj.
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0]).astype(np.float32)


def opencv_extrinsics_from_mujoco(cam_xpos, cam_xmat) -> tuple[Array, Array]:
    """World-to-camera ``(R, t)`` in the OpenCV frame from a MuJoCo camera's world pose.

    MuJoCo's ``cam_xmat`` has the camera's local axes (x right, y up, z backwards: the camera looks
    along -z) as its columns in world coordinates; OpenCV's camera frame is the same x with y and z
    flipped. Hence ``R = diag(1, -1, -1) @ cam_xmat.T`` and ``t = -R @ cam_xpos``.

    Args:
      cam_xpos: ``(..., 3)`` camera position in the world frame (metres), e.g. ``data.cam_xpos``.
      cam_xmat: ``(..., 3, 3)`` or ``(..., 9)`` (MuJoCo's flat row-major layout) camera orientation.

    Returns:
      ``R (..., 3, 3)`` and ``t (..., 3)`` float32 with ``x_cam = R @ x_world + t``. Leading axes
      broadcast, so a stack of cameras (``data.cam_xpos`` of shape ``(ncam, 3)``) converts at once.
    """
    cam_xpos = jnp.asarray(cam_xpos, jnp.float32)
    cam_xmat = jnp.asarray(cam_xmat, jnp.float32)
    if cam_xmat.shape[-1:] == (9,):
        cam_xmat = cam_xmat.reshape(cam_xmat.shape[:-1] + (3, 3))
    if cam_xmat.shape[-2:] != (3, 3):
        raise ValueError(f"cam_xmat must have shape (..., 3, 3) or (..., 9), got {cam_xmat.shape}")
    if cam_xpos.shape[-1:] != (3,):
        raise ValueError(f"cam_xpos must have shape (..., 3), got {cam_xpos.shape}")
    R = precise.einsum("ij,...kj->...ik", _MJ_TO_CV, cam_xmat)  # diag(1,-1,-1) @ cam_xmat^T
    t = -precise.einsum("...ij,...j->...i", R, cam_xpos)
    return R, t


def mujoco_camera_params(cam_xpos, cam_xmat, fovy_deg, *, width: int, height: int) -> CameraParams:
    """:class:`CameraParams` of MuJoCo camera(s) rendered at ``width x height``.

    Args:
      cam_xpos: ``(..., 3)`` camera positions (``data.cam_xpos``), metres.
      cam_xmat: ``(..., 3, 3)`` or ``(..., 9)`` camera orientations (``data.cam_xmat``).
      fovy_deg: vertical field of view in degrees: one float for all cameras, or one per camera
        (a sequence of length ``ncam`` = the last leading axis of ``cam_xpos``, ``model.cam_fovy``).

    Returns:
      ``CameraParams`` with ``K (..., 3, 3)`` (broadcast to the cameras' leading axes), ``R``, ``t``.
    """
    R, t = opencv_extrinsics_from_mujoco(cam_xpos, cam_xmat)
    fovys = np.atleast_1d(np.asarray(fovy_deg, dtype=np.float64))
    if fovys.ndim != 1:
        raise ValueError(f"fovy_deg must be a float or a 1-D sequence, got shape {fovys.shape}")
    if fovys.size == 1:
        K = intrinsics_from_fovy(float(fovys[0]), width, height)
    else:
        if R.ndim < 3 or R.shape[-3] != fovys.size:
            raise ValueError(f"fovy_deg has {fovys.size} entries but the cameras' shape is {R.shape[:-2]}")
        K = jnp.stack([intrinsics_from_fovy(float(f), width, height) for f in fovys])
    K = jnp.broadcast_to(K, R.shape)
    return CameraParams(K=K, R=R, t=t)
