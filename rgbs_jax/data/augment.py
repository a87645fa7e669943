"""Image augmentation that keeps each camera's RGB and saliency aligned.

Two kinds, both as in the literature the paper builds on:
  "crop"  diffusion_policy / robomimic: a random crop of crop_ratio x (H, W) in training, the
          centre crop of the same size at evaluation (paper default 0.95).
  "shift" DrQ: pad by `pad` pixels (RGB replicates its edge; saliency pads with 0, since padded
          pixels are no real scene points and carry no contact) and crop back to (H, W) at a
          random offset in training; the identity at evaluation.
  "none"  the identity in both modes.

Independently of these, `erase_images` is random erasing (Cutout, DeVries & Taylor 2017; Zhong et
al. 2020) of the RGB only: with a probability per image, a black square at a uniform position. It is
off in the paper's protocol (its occlusion masks are used only at evaluation). It was meant to
give a policy a reason to read its saliency channel when vision fails; on the CPU preset it did
not (bench/RESULTS.md, session 15).

For every image (one camera of one sample) one offset (oy, ox) is drawn and applied to both its RGB
(H, W, 3) and its saliency (H, W): out[i, j] = in[i + oy, j + ox]. Offsets are independent across
all leading axes except those named in `shared_axes` (e.g. the observation-time axis, so that the
T_o frames of one sample are cropped alike). Output size is the same in train and eval mode.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import jax
import jax.numpy as jnp

KINDS = ("crop", "shift", "none")


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Image augmentation settings (hashable: pass as a static argument to jit).

    Attributes:
      kind: "crop", "shift" or "none" (module docstring).
      crop_ratio: crop side / image side for "crop", in (0, 1].
      pad: padding [px] for "shift", >= 0.
    """

    kind: str = "crop"
    crop_ratio: float = 0.95
    pad: int = 4

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"AugmentConfig.kind must be one of {KINDS}, got {self.kind!r}")
        if not (isinstance(self.crop_ratio, (int, float)) and 0 < self.crop_ratio <= 1):
            raise ValueError(f"AugmentConfig.crop_ratio must be in (0, 1], got {self.crop_ratio!r}")
        if not isinstance(self.pad, int) or isinstance(self.pad, bool) or self.pad < 0:
            raise ValueError(f"AugmentConfig.pad must be an int >= 0, got {self.pad!r}")


def crop_size(cfg: AugmentConfig, image_size: tuple[int, int]) -> tuple[int, int]:
    """(h, w) of augmented images of size (H, W) [px], identical in train and eval mode."""
    h, w = image_size
    if cfg.kind != "crop":
        return int(h), int(w)
    return max(1, int(round(cfg.crop_ratio * h))), max(1, int(round(cfg.crop_ratio * w)))


def _crop_one(rgb, sal, oy, ox, h, w):
    rgb = jax.lax.dynamic_slice(rgb, (oy, ox, 0), (h, w, rgb.shape[-1]))
    sal = None if sal is None else jax.lax.dynamic_slice(sal, (oy, ox), (h, w))
    return rgb, sal


def augment_images(
    rng: jax.Array,
    rgb: jax.Array,
    saliency: jax.Array | None,
    cfg: AugmentConfig,
    train: bool,
    shared_axes: Sequence[int] = (),
) -> tuple[jax.Array, jax.Array | None]:
    """Crops / shifts RGB and saliency of each camera identically.

    Args:
      rng: PRNG key (unused when train is False).
      rgb: (..., H, W, 3) any dtype.
      saliency: (..., H, W) with the same leading axes as rgb, or None.
      cfg: AugmentConfig.
      train: random offsets if True; centre crop / identity if False.
      shared_axes: leading axes (non-negative indices into rgb.shape[:-3]) along which offsets are
        shared, e.g. (1,) for (B, T_o, C, H, W, 3) so that all frames of a sample shift together.

    Returns:
      (rgb (..., h, w, 3), saliency (..., h, w) or None) with (h, w) = crop_size(cfg, (H, W)).
    """
    if rgb.ndim < 3 or rgb.shape[-1] != 3:
        raise ValueError(f"rgb must have shape (..., H, W, 3), got {rgb.shape}")
    lead, (H, W) = rgb.shape[:-3], rgb.shape[-3:-1]
    if saliency is not None and saliency.shape != (*lead, H, W):
        raise ValueError(f"saliency must have shape {(*lead, H, W)} to match rgb {rgb.shape}, got {saliency.shape}")
    bad = [a for a in shared_axes if not 0 <= a < len(lead)]
    if bad:
        raise ValueError(f"shared_axes must index the leading axes {lead} of rgb, got {tuple(shared_axes)}")
    if cfg.kind == "none":
        return rgb, saliency
    h, w = crop_size(cfg, (H, W))
    if cfg.kind == "shift":
        p = cfg.pad
        rgb = jnp.pad(rgb, [(0, 0)] * len(lead) + [(p, p), (p, p), (0, 0)], mode="edge")
        if saliency is not None:
            saliency = jnp.pad(saliency, [(0, 0)] * len(lead) + [(p, p), (p, p)])
        max_y, max_x = 2 * p, 2 * p
    else:
        max_y, max_x = H - h, W - w
    if not train:
        # the centre crop, a static slice: no per-image gather (which jax2onnx 0.17.1 lowers to a
        # GatherND of the wrong output shape, rgbs_jax.onnx_export)
        y0, x0 = max_y // 2, max_x // 2
        out_rgb = rgb[..., y0 : y0 + h, x0 : x0 + w, :]
        return out_rgb, None if saliency is None else saliency[..., y0 : y0 + h, x0 : x0 + w]
    draw = tuple(1 if a in shared_axes else n for a, n in enumerate(lead))
    ky, kx = jax.random.split(rng)
    oy = jnp.broadcast_to(jax.random.randint(ky, draw, 0, max_y + 1), lead)
    ox = jnp.broadcast_to(jax.random.randint(kx, draw, 0, max_x + 1), lead)
    # one image per row: vmap over the flattened leading axes
    rgb_f = rgb.reshape((-1, *rgb.shape[len(lead) :]))
    sal_f = None if saliency is None else saliency.reshape((-1, *saliency.shape[len(lead) :]))
    crop = jax.vmap(lambda r, s, y, x: _crop_one(r, s, y, x, h, w))
    out_rgb, out_sal = crop(rgb_f, sal_f, oy.reshape(-1), ox.reshape(-1))
    out_rgb = out_rgb.reshape((*lead, h, w, rgb.shape[-1]))
    out_sal = None if out_sal is None else out_sal.reshape((*lead, h, w))
    return out_rgb, out_sal


def erase_images(
    rng: jax.Array,
    rgb: jax.Array,
    *,
    prob: float,
    fraction: float,
    shared_axes: Sequence[int] = (),
) -> jax.Array:
    """Random erasing: each image, with probability `prob`, gets a black square at a random place.

    Args:
      rng: PRNG key.
      rgb: (..., H, W, 3) any dtype; erased pixels become 0 (black).
      prob: probability in [0, 1] that an image is erased.
      fraction: the square's side / the image's side (per axis, as the evaluation's occlusion
        rectangles), in (0, 1]; its position is uniform over the places it fits entirely.
      shared_axes: leading axes along which the draw is shared (e.g. (1,) for
        (B, T_o, C, H, W, 3): the T_o frames of a sample are erased alike, so that one frame
        cannot fill in another).

    Returns:
      rgb with the erased squares black (same shape and dtype). Saliency is never erased: the
      point is that touch stays when vision does not.
    """
    if rgb.ndim < 3 or rgb.shape[-1] != 3:
        raise ValueError(f"rgb must have shape (..., H, W, 3), got {rgb.shape}")
    if isinstance(prob, bool) or not isinstance(prob, (int, float)) or not 0 <= prob <= 1:
        raise ValueError(f"erase prob must be a number in [0, 1], got {prob!r}")
    if isinstance(fraction, bool) or not isinstance(fraction, (int, float)) or not 0 < fraction <= 1:
        raise ValueError(f"erase fraction must be a number in (0, 1], got {fraction!r}")
    lead, (H, W) = rgb.shape[:-3], rgb.shape[-3:-1]
    bad = [a for a in shared_axes if not 0 <= a < len(lead)]
    if bad:
        raise ValueError(f"shared_axes must index the leading axes {lead} of rgb, got {tuple(shared_axes)}")
    if prob == 0:
        return rgb
    sh, sw = max(1, round(fraction * H)), max(1, round(fraction * W))
    draw = tuple(1 if a in shared_axes else n for a, n in enumerate(lead))
    kon, ky, kx = jax.random.split(rng, 3)
    on = jax.random.bernoulli(kon, prob, draw)
    y0 = jax.random.randint(ky, draw, 0, H - sh + 1)
    x0 = jax.random.randint(kx, draw, 0, W - sw + 1)
    rows = jnp.arange(H)
    cols = jnp.arange(W)
    expand = lambda a: a[..., None, None]  # noqa: E731  (..., 1, 1) against (H, W)
    inside = (
        (rows[:, None] >= expand(y0))
        & (rows[:, None] < expand(y0) + sh)
        & (cols[None, :] >= expand(x0))
        & (cols[None, :] < expand(x0) + sw)
        & expand(on)
    )
    inside = jnp.broadcast_to(inside, (*lead, H, W))
    return jnp.where(inside[..., None], jnp.zeros((), rgb.dtype), rgb)
