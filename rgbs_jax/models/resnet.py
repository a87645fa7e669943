"""ResNet-18 trunk (torchvision layout) in Flax linen, NHWC, with a configurable stem width.

The trunk is torchvision's ``resnet18`` without its global average pool and ``fc`` layer, as
diffusion_policy / LeRobot use it: ``conv1 -> bn1 -> relu -> maxpool -> layer1..layer4``, giving a
``(..., ceil(H/32), ceil(W/32), 512)`` feature map. Every padding is explicit and equals
torchvision's (7x7 conv: 3, 3x3 max pool stride 2: 1, 3x3 convs: 1, 1x1 downsample: 0), so the
converted ImageNet weights (``rgbs_jax.models.convert``) reproduce torchvision's activations.

Parameter names mirror torchvision's state-dict keys: ``conv1``, ``bn1``, ``layer{1..4}_{0,1}`` with
``conv1/bn1/conv2/bn2`` and, where the block changes shape, ``downsample_conv``/``downsample_bn``.

Normalization (``norm``):
  * ``"batch"``: BatchNorm with *frozen* statistics (the pretrained path): it always runs with
    ``use_running_average=True``, so the ``batch_stats`` collection exists (``mean``/``var`` per BN
    layer) but is never mutated, in training as in evaluation. The variables dict is
    ``{"params": ..., "batch_stats": ...}``.
  * ``"group"``: GroupNorm with ``num_groups = features // 16`` (diffusion_policy's replacement of
    BatchNorm when training from scratch). The variables dict is ``{"params": ...}``.

RGB-S early fusion (paper Sec. 3.3, Eq. 4): ``in_channels=4`` and :func:`zero_init_stem` turn an RGB
stem ``(7, 7, 3, 64)`` into ``(7, 7, 4, 64)`` whose saliency slice is exactly zero, so at
initialization the 4-channel network computes the RGB network's function for any saliency input.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from rgbs_jax.models.conv import Conv

Array = jax.Array

NORMS = ("batch", "group")
# Stage names in forward order; `stop_at` and intermediate injections refer to them.
STAGES = ("stem", "layer1", "layer2", "layer3", "layer4")
# Channels and total stride of each stage's output (for base width 64).
STAGE_CHANNELS = {"stem": 64, "layer1": 64, "layer2": 128, "layer3": 256, "layer4": 512}
STAGE_STRIDE = {"stem": 4, "layer1": 4, "layer2": 8, "layer3": 16, "layer4": 32}
BN_EPS = 1e-5  # torchvision's BatchNorm2d eps (also used for GroupNorm, torch's default)

# torchvision initializes convs with kaiming_normal_(mode="fan_out", nonlinearity="relu").
_conv_init = nn.initializers.variance_scaling(2.0, "fan_out", "normal")


def zero_init_stem(rgb_stem_kernel: Array, extra_channels: int = 1) -> Array:
    """Append zero input channels to an RGB stem kernel (ControlNet-style zero init).

    Args:
      rgb_stem_kernel: ``(7, 7, 3, 64)`` HWIO kernel of an RGB ResNet's first convolution, channel
        order R, G, B.
      extra_channels: number of zero channels appended (1 for the saliency channel S).

    Returns:
      ``(7, 7, 3 + extra_channels, 64)`` kernel: ``[..., :3, :]`` equals the input, the rest is 0.
    """
    k = jnp.asarray(rgb_stem_kernel)
    if k.ndim != 4 or k.shape[2] != 3:
        raise ValueError(f"rgb_stem_kernel must be HWIO with 3 input channels, got shape {k.shape}")
    if extra_channels < 1:
        raise ValueError(f"extra_channels must be >= 1, got {extra_channels}")
    zeros = jnp.zeros(k.shape[:2] + (extra_channels,) + k.shape[3:], k.dtype)
    return jnp.concatenate([k, zeros], axis=2)


def _norm(kind: str, features: int, name: str, dtype=jnp.float32) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm(use_running_average=True, momentum=0.9, epsilon=BN_EPS, dtype=dtype, name=name)
    if kind == "group":
        return nn.GroupNorm(num_groups=max(features // 16, 1), epsilon=BN_EPS, dtype=dtype, name=name)
    raise ValueError(f"norm must be one of {NORMS}, got {kind!r}")


EXTRA_INITS = ("zero", "kaiming")


def _stem_init(key: Array, shape, dtype=jnp.float32, extra_init: str = "zero") -> Array:
    """Stem kernel init: torchvision-style on the RGB slice; channels >= 3 exactly zero
    (``extra_init="zero"``, the paper's) or drawn like the RGB slice from another key
    (``"kaiming"``).

    The RGB slice is drawn exactly as a 3-channel stem's would be (fan_out does not depend on the
    input channels), so a 4-channel and a 3-channel trunk initialized with the same key share it.
    """
    if shape[2] <= 3:
        return _conv_init(key, shape, dtype)
    rgb = _conv_init(key, tuple(shape[:2]) + (3,) + tuple(shape[3:]), dtype)
    if extra_init == "zero":
        return zero_init_stem(rgb, shape[2] - 3)
    extra = _conv_init(jax.random.fold_in(key, 1), tuple(shape[:2]) + (shape[2] - 3,) + tuple(shape[3:]), dtype)
    return jnp.concatenate([rgb, extra], axis=2)


def _conv(features: int, kernel: int, stride: int, pad: int, name: str, init=_conv_init, dtype=jnp.float32) -> nn.Conv:
    return Conv(
        features,
        (kernel, kernel),
        strides=(stride, stride),
        padding=((pad, pad), (pad, pad)),
        use_bias=False,
        kernel_init=init,
        dtype=dtype,
        name=name,
    )


class BasicBlock(nn.Module):
    """torchvision ``BasicBlock``: two 3x3 convs with a residual (1x1 strided conv when reshaping)."""

    features: int
    stride: int = 1
    norm: str = "batch"
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: Array) -> Array:
        dt = self.dtype
        y = _conv(self.features, 3, self.stride, 1, "conv1", dtype=dt)(x)
        y = nn.relu(_norm(self.norm, self.features, "bn1", dt)(y))
        y = _conv(self.features, 3, 1, 1, "conv2", dtype=dt)(y)
        y = _norm(self.norm, self.features, "bn2", dt)(y)
        if self.stride != 1 or x.shape[-1] != self.features:
            x = _conv(self.features, 1, self.stride, 0, "downsample_conv", dtype=dt)(x)
            x = _norm(self.norm, self.features, "downsample_bn", dt)(x)
        return nn.relu(x + y)


class ResNet18(nn.Module):
    """ResNet-18 trunk without avg-pool and fc.

    Attributes:
      in_channels: input channels of the stem (3 for RGB, 4 for RGB-S with order [R, G, B, S]);
        channels beyond the first 3 start with exactly zero stem weights (:func:`zero_init_stem`).
      extra_init: ``"zero"`` (the paper's, above) or ``"kaiming"``: the channels beyond the first 3
        start like the RGB ones (torchvision's init, another key), so the trunk reads them from step 0.
      norm: ``"batch"`` (frozen statistics) or ``"group"``.
      width: base width (64 is ResNet-18; smaller values exist for fast tests only).
      dtype: computation dtype of the convolutions and norms (`rgbs_jax.models.precision`); the
        feature map comes out in it.
    """

    in_channels: int = 3
    norm: str = "batch"
    width: int = 64
    dtype: Any = jnp.float32
    extra_init: str = "zero"

    @nn.compact
    def __call__(
        self,
        x: Array,
        *,
        stop_at: str = "layer4",
        add_to: Mapping[str, Array] | None = None,
    ) -> Array:
        """Run the trunk.

        Args:
          x: ``(N, H, W, in_channels)`` float32, already normalized (ImageNet mean/std on RGB).
          stop_at: last stage to run (one of ``STAGES``); later stages are neither run nor created.
          add_to: optional ``{stage: residual}``; each residual, shaped like that stage's output
            ``(N, h, w, c)``, is added to it before the next stage (intermediate fusion).

        Returns:
          ``(N, ceil(H/s), ceil(W/s), c)`` feature map of stage ``stop_at`` (``s``, ``c`` from
          ``STAGE_STRIDE``, ``STAGE_CHANNELS``; channels scale with ``width / 64``).
        """
        if stop_at not in STAGES:
            raise ValueError(f"stop_at must be one of {STAGES}, got {stop_at!r}")
        if x.ndim != 4 or x.shape[-1] != self.in_channels:
            raise ValueError(f"ResNet18 input must be (N, H, W, {self.in_channels}), got shape {x.shape}")
        add_to = dict(add_to or {})
        unknown = set(add_to) - set(STAGES)
        if unknown:
            raise ValueError(f"add_to keys must be stage names {STAGES}, got {sorted(unknown)}")

        def inject(stage: str, h: Array) -> Array:
            if stage in add_to:
                r = add_to[stage]
                if r.shape != h.shape:
                    raise ValueError(f"add_to[{stage!r}] has shape {r.shape}, stage output is {h.shape}")
                h = h + r
            return h

        w, dt = self.width, self.dtype
        if self.extra_init not in EXTRA_INITS:
            raise ValueError(f"extra_init must be one of {EXTRA_INITS}, got {self.extra_init!r}")
        init = functools.partial(_stem_init, extra_init=self.extra_init)
        h = _conv(w, 7, 2, 3, "conv1", init=init, dtype=dt)(x)
        h = nn.relu(_norm(self.norm, w, "bn1", dt)(h))
        # torchvision: MaxPool2d(3, stride=2, padding=1); flax pads max_pool with -inf.
        h = nn.max_pool(h, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))
        h = inject("stem", h)
        if stop_at == "stem":
            return h
        for i, mult in enumerate((1, 2, 4, 8)):
            stage = f"layer{i + 1}"
            stride = 1 if i == 0 else 2
            h = BasicBlock(w * mult, stride, self.norm, dt, name=f"{stage}_0")(h)
            h = BasicBlock(w * mult, 1, self.norm, dt, name=f"{stage}_1")(h)
            h = inject(stage, h)
            if stop_at == stage:
                return h
        raise AssertionError("unreachable")


def count_params(tree: Any) -> int:
    """Number of scalars in a pytree of arrays or of ShapeDtypeStructs (e.g. from jax.eval_shape)."""
    return int(sum(math.prod(x.shape) for x in jax.tree_util.tree_leaves(tree)))
