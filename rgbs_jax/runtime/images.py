"""Camera images at native resolution -> the policy's square input (centre crop, area resize).

The crop is `rgbs_jax.saliency.camera.centre_crop_box` (the largest centred square, extra pixel of
an odd margin on the right/bottom) and the resize maps the crop's pixel-grid corners onto the
output's, the convention `crop_resize_intrinsics` assumes, so the saliency projected with the
adjusted intrinsics lines up with the image. Resizing is area averaging (each output pixel is the
mean of the input area it covers, fractional pixels weighted by overlap: OpenCV's INTER_AREA when
shrinking; for integer factors exactly the block mean, PIL's BOX filter), separable, in float64.
"""

from __future__ import annotations

import numpy as np

from rgbs_jax.saliency.camera import centre_crop_box


def area_weights(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) matrix of area-resize weights (rows sum to 1).

    Output pixel i covers input interval [i s, (i + 1) s) with s = n_in / n_out; its weight on input
    pixel j is the overlap of [j, j + 1) with that interval, divided by s. For upsampling (s < 1)
    this is the overlap-weighted (nearest-like) interpolation of the same formula.
    """
    if n_in < 1 or n_out < 1:
        raise ValueError(f"area_weights needs n_in, n_out >= 1, got n_in={n_in}, n_out={n_out}")
    s = n_in / n_out
    lo = np.arange(n_out, dtype=np.float64)[:, None] * s
    hi = lo + s
    j = np.arange(n_in, dtype=np.float64)[None, :]
    overlap = np.clip(np.minimum(hi, j + 1.0) - np.maximum(lo, j), 0.0, None)
    return overlap / overlap.sum(axis=1, keepdims=True)


def _area_resize_axis(x: np.ndarray, n_out: int) -> np.ndarray:
    """Area resize along axis 0 through the integral image: O(n) per line, equal to
    `area_weights(n, n_out) @ x` (the input is piecewise constant; its integral is piecewise linear)."""
    n = x.shape[0]
    c = np.zeros((n + 1,) + x.shape[1:], np.float64)
    np.cumsum(x, axis=0, out=c[1:])
    b = np.arange(n_out + 1, dtype=np.float64) * (n / n_out)  # footprint boundaries
    j = np.minimum(np.floor(b).astype(np.int64), n - 1)
    f = (b - j).reshape((-1,) + (1,) * (x.ndim - 1))
    integral = c[j] + f * x[j]  # integral of x over [0, b)
    return (integral[1:] - integral[:-1]) * (n_out / n)


def preprocess_image(image, size: int, *, name: str = "image") -> np.ndarray:
    """uint8 (H, W, 3) camera image -> uint8 (size, size, 3), centre-cropped and area-resized.

    Args:
      image: native-resolution RGB image, uint8 (H, W, 3) (RGB order, as RealSense colour streams
        deliver with `rs.format.rgb8`).
      size: the policy's image side (pixels).
      name: used in error messages (e.g. "rgb['front']").

    Returns:
      uint8 (size, size, 3), rounded to nearest. Rounding to uint8 matches training, where images
      are stored as uint8 and divided by 255 inside the program.
    """
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise TypeError(f"{name} must be a uint8 (H, W, 3) image, got dtype {img.dtype}")
    if img.ndim != 3 or img.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (H, W, 3), got {img.shape}")
    h, w = img.shape[:2]
    if min(h, w) < size:
        raise ValueError(
            f"{name} of {w}x{h} pixels is smaller than the policy's {size}x{size} "
            "input (upsampling a camera image is refused)"
        )
    x0, y0, cw, ch = centre_crop_box(w, h)
    crop = img[y0 : y0 + ch, x0 : x0 + cw].astype(np.float64)
    out = _area_resize_axis(crop, size)  # rows: (size, cw, 3)
    out = _area_resize_axis(out.transpose(1, 0, 2), size).transpose(1, 0, 2)  # (size, size, 3)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
