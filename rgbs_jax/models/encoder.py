"""Per-camera visual encoder: ResNet-18 trunk -> spatial softmax (K keypoints) -> Linear -> ReLU.

This is the paper's RGB-S encoder (Sec. 3.3) and its vision-only / intermediate-fusion variants:

  * ``mode="rgb"``: 3-channel trunk on the ImageNet-normalized RGB image.
  * ``mode="early"`` (RGB-S, ours): 4-channel trunk on ``[R, G, B, S]``: R, G, B normalized with the
    ImageNet mean/std, S the raw saliency in [0, 1]. The saliency slice of the stem kernel starts at
    exactly zero (``ResNet18``'s stem init, :func:`rgbs_jax.models.resnet.zero_init_stem`), so at
    init the output does not depend on S and equals the RGB encoder's with the same RGB weights.
  * ``mode="mid"`` (intermediate fusion, App. C): 3-channel trunk; a lightweight conv branch maps
    S (1 channel) to the channels and resolution of the output of stage ``mid_stage`` and is added
    there through a zero-initialized 1x1 projection (ControlNet-style residual).

Inputs to :class:`ImageEncoder` are images ``(N, H, W, 3)`` float32 in [0, 1], RGB order, and
saliency ``(N, H, W)`` float32 in [0, 1]; output ``(N, feature_dim)`` (ReLU, so >= 0).
:class:`MultiCameraEncoder` adds a camera axis ``C`` and shares or separates weights per camera.
"""

from __future__ import annotations

import math
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from rgbs_jax.models.conv import Conv
from rgbs_jax.models.resnet import STAGE_CHANNELS, STAGE_STRIDE, STAGES, ResNet18
from rgbs_jax.models.spatial_softmax import SpatialSoftmax

Array = jax.Array

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
MODES = ("rgb", "early", "mid")
# What follows the output Linear of an image encoder: "relu" (paper Sec. 3.3, LeRobot) or "none"
# (robomimic's VisualCore).
FEATURE_ACTIVATIONS = ("relu", "none")
# Trunk stages an encoder's spatial softmax may read (``ImageEncoder.last_stage``).
LAST_STAGES = ("layer3", "layer4")


def normalize_rgb(rgb: Array) -> Array:
    """ImageNet mean/std normalization of ``(..., H, W, 3)`` RGB in [0, 1]."""
    mean = jnp.asarray(IMAGENET_MEAN, jnp.float32)
    std = jnp.asarray(IMAGENET_STD, jnp.float32)
    return (rgb - mean) / std


def rgbs_input(rgb: Array, saliency: Array) -> Array:
    """Build the 4-channel RGB-S input ``(..., H, W, 4)``, channel order [R, G, B, S].

    Args:
      rgb: ``(..., H, W, 3)`` float32 in [0, 1], RGB order; ImageNet-normalized here.
      saliency: ``(..., H, W)`` float32 in [0, 1]; passed through unnormalized.
    """
    if rgb.shape[:-1] != saliency.shape or rgb.shape[-1] != 3:
        raise ValueError(
            f"rgb must be (..., H, W, 3) and saliency (..., H, W) with the same leading shape, "
            f"got rgb {rgb.shape} and saliency {saliency.shape}"
        )
    return jnp.concatenate([normalize_rgb(rgb), saliency[..., None].astype(jnp.float32)], axis=-1)


class SaliencyBranch(nn.Module):
    """Intermediate-fusion branch: ``(N, H, W, 1)`` saliency -> residual at one trunk stage.

    ``log2(stride)`` 3x3 stride-2 convs (padding 1, so sizes follow the trunk's ceil(H/2) halving)
    with ReLU, doubling in width up to the stage's channels (at least 16), then a zero-initialized
    1x1 conv, so the residual is exactly 0 at init while its gradient is not.
    """

    channels: int
    stride: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, s: Array) -> Array:
        n_down = int(round(math.log2(self.stride)))
        h = s
        for i in range(n_down):
            width = self.channels if i == n_down - 1 else max(16, self.channels // 2 ** (n_down - 1 - i))
            h = Conv(width, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)), dtype=self.dtype, name=f"conv{i}")(h)
            h = nn.relu(h)
        return Conv(
            self.channels,
            (1, 1),
            kernel_init=nn.initializers.zeros,
            bias_init=nn.initializers.zeros,
            dtype=self.dtype,
            name="zero_proj",
        )(h)


class ImageEncoder(nn.Module):
    """One camera: ``(N, H, W, 3)`` RGB [+ ``(N, H, W)`` saliency] -> ``(N, feature_dim)``.

    Attributes:
      mode: ``"rgb"``, ``"early"`` (4-channel RGB-S stem) or ``"mid"`` (intermediate fusion).
      norm: ``"batch"`` (frozen statistics) or ``"group"``.
      num_keypoints: spatial-softmax K (paper 32 -> 64-d).
      feature_dim: output width of the Linear + ReLU after the spatial softmax (LeRobot: 2K = 64).
      learnable_temperature / temperature: spatial-softmax temperature.
      mid_stage: stage whose output receives the saliency residual in ``"mid"`` mode.
      last_stage: the trunk stage whose map the spatial softmax reads (``"layer4"``, stride 32:
        the paper's and LeRobot's; ``"layer3"``, stride 16, gives a 61 px image a 4 x 4 map
        instead of 2 x 2, and later stages are not created).
      width: ResNet base width (64 = ResNet-18; smaller only for fast tests).
      dtype: computation dtype of the trunk (and saliency branch); the spatial softmax and the
        output layer compute in float32.
      saliency_init: ``"early"`` mode's stem weights on S: ``"zero"`` (the paper's) or
        ``"kaiming"`` (drawn like the RGB ones; ``ResNet18.extra_init``).
      feature_activation: after the output Linear, ``"relu"`` (the paper's Sec. 3.3 and
        LeRobot's DiffusionRgbEncoder) or ``"none"`` (robomimic's VisualCore: the projection
        alone, so no output unit can die; see :data:`FEATURE_ACTIVATIONS`).
      saliency_scale: the saliency map is multiplied by this before it enters the network
        (``"early"`` and ``"mid"``): 1 feeds S in [0, 1] as it is; ``1 / 0.226`` (the mean of
        ImageNet's RGB std) gives S the scale of the normalized RGB channels beside it. 0 stays
        0, so the zero-init stem still makes the encoder the RGB one at init.
    """

    mode: str = "rgb"
    norm: str = "batch"
    num_keypoints: int = 32
    feature_dim: int = 64
    learnable_temperature: bool = False
    temperature: float = 1.0
    mid_stage: str = "layer1"
    last_stage: str = "layer4"
    width: int = 64
    dtype: Any = jnp.float32
    saliency_init: str = "zero"
    feature_activation: str = "relu"
    saliency_scale: float = 1.0

    @nn.compact
    def __call__(self, rgb: Array, saliency: Array | None = None) -> Array:
        if self.last_stage not in LAST_STAGES:
            raise ValueError(f"last_stage must be one of {LAST_STAGES}, got {self.last_stage!r}")
        if self.feature_activation not in FEATURE_ACTIVATIONS:
            raise ValueError(
                f"feature_activation must be one of {FEATURE_ACTIVATIONS}, got {self.feature_activation!r}"
            )
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if rgb.ndim != 4 or rgb.shape[-1] != 3:
            raise ValueError(f"rgb must be (N, H, W, 3), got shape {rgb.shape}")
        if self.mode != "rgb":
            if saliency is None:
                raise ValueError(f"mode={self.mode!r} needs a saliency map (N, H, W)")
            if saliency.shape != rgb.shape[:-1]:
                raise ValueError(f"saliency must be {rgb.shape[:-1]}, got {saliency.shape}")
        add_to = None
        if self.mode != "rgb" and self.saliency_scale != 1.0:
            saliency = saliency * jnp.asarray(self.saliency_scale, saliency.dtype)
        if self.mode == "early":
            x = rgbs_input(rgb, saliency)
            trunk = ResNet18(
                in_channels=4,
                norm=self.norm,
                width=self.width,
                dtype=self.dtype,
                extra_init=self.saliency_init,
                name="trunk",
            )
        else:
            x = normalize_rgb(rgb)
            trunk = ResNet18(in_channels=3, norm=self.norm, width=self.width, dtype=self.dtype, name="trunk")
            if self.mode == "mid":
                if STAGES.index(self.mid_stage) >= STAGES.index(self.last_stage):
                    raise ValueError(
                        f"mid_stage must be a stage before last_stage={self.last_stage!r} "
                        f"({STAGES[: STAGES.index(self.last_stage)]}), got {self.mid_stage!r}"
                    )
                ch = STAGE_CHANNELS[self.mid_stage] * self.width // 64
                branch = SaliencyBranch(ch, STAGE_STRIDE[self.mid_stage], self.dtype, name="saliency_branch")
                add_to = {self.mid_stage: branch(saliency[..., None].astype(self.dtype))}
        h = trunk(x.astype(self.dtype), stop_at=self.last_stage, add_to=add_to).astype(jnp.float32)
        kp = SpatialSoftmax(self.num_keypoints, self.temperature, self.learnable_temperature, name="spatial_softmax")(h)
        f = nn.Dense(self.feature_dim, name="out")(kp)
        return nn.relu(f) if self.feature_activation == "relu" else f


class MultiCameraEncoder(nn.Module):
    """``(N, C, H, W, 3)`` [+ ``(N, C, H, W)``] -> ``(N, C * feature_dim)``, cameras concatenated.

    ``share=True`` runs one :class:`ImageEncoder` (``encoder``) on all cameras, folded into the batch;
    ``share=False`` gives camera ``c`` its own weights (``encoder_{c}``), as LeRobot's
    ``use_separate_rgb_encoder_per_camera``. The other fields are :class:`ImageEncoder`'s.
    """

    num_cameras: int
    share: bool = True
    mode: str = "rgb"
    norm: str = "batch"
    num_keypoints: int = 32
    feature_dim: int = 64
    learnable_temperature: bool = False
    temperature: float = 1.0
    mid_stage: str = "layer1"
    last_stage: str = "layer4"
    width: int = 64
    dtype: Any = jnp.float32
    saliency_init: str = "zero"
    feature_activation: str = "relu"
    saliency_scale: float = 1.0

    @nn.compact
    def __call__(self, rgb: Array, saliency: Array | None = None) -> Array:
        if rgb.ndim != 5 or rgb.shape[1] != self.num_cameras:
            raise ValueError(f"rgb must be (N, {self.num_cameras}, H, W, 3), got shape {rgb.shape}")
        n, c = rgb.shape[:2]
        kw = dict(
            mode=self.mode,
            norm=self.norm,
            num_keypoints=self.num_keypoints,
            feature_dim=self.feature_dim,
            learnable_temperature=self.learnable_temperature,
            temperature=self.temperature,
            mid_stage=self.mid_stage,
            last_stage=self.last_stage,
            width=self.width,
            dtype=self.dtype,
            saliency_init=self.saliency_init,
            feature_activation=self.feature_activation,
            saliency_scale=self.saliency_scale,
        )
        if self.share:
            flat_s = None if saliency is None else saliency.reshape((n * c,) + saliency.shape[2:])
            f = ImageEncoder(**kw, name="encoder")(rgb.reshape((n * c,) + rgb.shape[2:]), flat_s)
            return f.reshape(n, c * self.feature_dim)
        feats = [
            ImageEncoder(**kw, name=f"encoder_{i}")(rgb[:, i], None if saliency is None else saliency[:, i])
            for i in range(c)
        ]
        return jnp.concatenate(feats, axis=-1)
