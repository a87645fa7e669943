"""Visuo-tactile fusion mechanisms: observation dict -> one global-condition token per step.

Interface shared with the policy heads::

    obs = {
      "rgb":      (B, T_o, C, H, W, 3) float32 in [0, 1]   # C cameras, RGB order
      "saliency": (B, T_o, C, H, W)    float32 in [0, 1]   # rendered tactile saliency
      "proprio":  (B, T_o, P=22)       float32, normalized to [-1, 1]
      "tactile":  (B, T_o, M=44)       float32, normalized
    }
    g = make_fusion(config).apply(variables, obs, train=...)   # (B, T_o, cond_dim(config))

Only the keys a fusion reads (``REQUIRED_KEYS[name]``) must be present; their shapes are checked
(ValueError naming the key and shape). Registry (``FUSIONS``), with ``D_g`` for C cameras and visual
feature width F (``feature_dim``):

  ``vision``      RGB encoder; g = [proprio, vis]                            D_g = P + C F
  ``rgb_overlay`` ``vision`` on an RGB image with tactile drawn in (made beforehand by
                  ``rgbs_jax.saliency.render_rgb_overlay``; pass it as ``obs["rgb"]``)  P + C F
  ``concat``      g = [proprio, vis, tactile]                                P + C F + M
  ``film``        tactile FiLM on proprio and on vis, g = [FiLM(proprio), FiLM(vis), tactile]
                  (App. D: gamma, beta = Linear(Mish(f_t)), x' = gamma * x + beta)  P + C F + M
  ``cross_attn``  Perceiver-style: 4 latents cross-attend to C visual, 4 tactile, 3 state tokens
                  (128-d, 4 heads), latent self-attention, FFN (dropout 0.1), mean-pool, concat with
                  skip projections of proprio and tactile, Linear -> 256 (App. D)    D_g = 256
  ``clip``        frozen VT-CLIP features (``rgbs_jax.models.clip``): [vision 256, tactile 256 of
                  the last 5 tactile steps, proprio]                          D_g = 512 + P
  ``rgbs``        ours, early fusion: 4-channel stem on [R, G, B, S], zero-init S weights  P + C F
  ``rgbs_late``   separate RGB and saliency (S repeated to 3 channels) encoders per camera,
                  pooled features concatenated: g = [proprio, vis_rgb, vis_s]  P + 2 C F
  ``rgbs_mid``    saliency conv branch added to an intermediate trunk stage through a
                  zero-initialized 1x1 projection (App. C)                    P + C F

Variables: ``{"params": ..., "batch_stats": ...}`` with ``norm="batch"`` (BatchNorm with frozen
statistics: ``batch_stats`` holds each BN's ``mean``/``var`` and is never mutated, so ``apply``
needs no ``mutable``), ``{"params": ...}`` with ``norm="group"``. ``cross_attn`` with
``train=True`` needs ``rngs={"dropout": key}``. Use :func:`init_fusion` to initialize (and load
pretrained ResNet-18 weights, when ``config.pretrained`` names a file).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from collections.abc import Mapping
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from envs.robot import constants as rc
from rgbs_jax.models import precision
from rgbs_jax.models.clip import VTClip, tactile_windows
from rgbs_jax.models.encoder import FEATURE_ACTIVATIONS, LAST_STAGES, ImageEncoder, MultiCameraEncoder
from rgbs_jax.models.resnet import EXTRA_INITS, NORMS, STAGES
from rgbs_jax.models.unet1d import mish

Array = jax.Array
log = logging.getLogger(__name__)

OBS_KEYS = ("rgb", "saliency", "proprio", "tactile")
RGB_INIT_PRETRAINED = "pretrained:"  # FusionConfig.rgb_init's prefix of a weights path


@dataclasses.dataclass(frozen=True)
class FusionConfig:
    """Fusion and visual-encoder settings; defaults are the paper's (Sec. 3.3, App. A, C, D).

    Attributes:
      name: registry key (see ``list_fusions()``).
      num_cameras: C (paper 2).
      image_size: (H, W) in pixels (paper 224 x 224).
      proprio_dim: P (22 = 6 arm + 16 hand joints).
      tactile_dim: M (44 = 32 taxels + 12 FSR).
      feature_dim: per-camera visual feature after spatial softmax -> Linear -> ReLU (LeRobot's
        diffusion encoder uses 2K = 64).
      num_keypoints: spatial-softmax K (32 -> 64-d keypoint vector).
      learnable_temperature, temperature: spatial-softmax temperature (fixed 1.0 as in LeRobot).
      share_encoder_across_cameras: one encoder for all cameras (LeRobot's default) or one each.
      norm: "batch" (frozen BatchNorm, the pretrained path) or "group" (GroupNorm, features // 16
        groups, for training from scratch).
      pretrained: path of torchvision ResNet-18 weights (.pth needs torch; .npz/.safetensors from
        ``python -m rgbs_jax.models.convert``). None: random init (a notice is logged).
      rgb_init: where every ResNet-18 trunk's RGB weights start: "random" (init from the params
        key; the committed tables' runs) or "pretrained:PATH", PATH a trunk directory made by
        ``python -m rgbs_jax.pretrain`` (in-domain keypoint pretraining, the stand-in for
        ImageNet; its width and norm must equal ``resnet_width`` / ``norm``) or a torchvision
        resnet18 weight file (.pth/.npz/.safetensors; needs norm "batch" and width 64). The
        saliency weights stay exactly zero either way (``saliency_init`` "zero"), so at init the
        encoder computes the RGB-only encoder's function with the same weights.
      mid_stage: trunk stage receiving the saliency residual in ``rgbs_mid`` (before
        ``last_stage``).
      last_stage: the trunk stage whose feature map every image encoder's spatial softmax reads:
        "layer4" (stride 32, the paper's and LeRobot's) or "layer3" (stride 16: a 4 x 4 map at 61
        px instead of 2 x 2, and no layer4 is created).
      resnet_width: ResNet base width; 64 is ResNet-18 (smaller values only for fast tests).
      attn_*: ``cross_attn`` sizes (App. D).
      clip_*: ``clip`` sizes (App. D).
      dtype: computation dtype of the ResNet trunks, "float32" or "bfloat16" (mixed precision,
        ``rgbs_jax.models.precision``); the rest of the fusion computes in float32.
      saliency_init: the RGB-S stem's weights on the saliency channel (``rgbs``): "zero" (the
        paper's Eq. 4, the encoder starts as the RGB one) or "kaiming" (drawn like the RGB
        weights). From a random-init trunk the zero slice is hardly learned (bench/RESULTS.md,
        session 15); pretrained weights are grafted with the zero slice, so they need "zero".
      feature_activation: after each image encoder's output Linear: "relu" (the paper's Sec.
        3.3, LeRobot's) or "none" (robomimic's; no output unit can die: with "relu" most of the
        CPU preset's 16 units end up dead, bench/RESULTS.md session 16).
      saliency_scale: the factor on the saliency map where it enters an encoder (``rgbs``,
        ``rgbs_mid``): 1 (S in [0, 1] as rendered, the committed runs') or e.g. 1 / 0.226, the
        scale of the ImageNet-normalized RGB channels beside it (under Adam a weight moves about
        lr per step whatever its input's scale, so a channel 10x smaller than its neighbours
        learns its contribution 10x slower; bench/raw/2026-12-18-cpu-session22/s22-encoder).
        Zero stays zero, so the zero-init stem still starts as the RGB encoder.
    """

    name: str = "rgbs"
    num_cameras: int = 2
    image_size: tuple[int, int] = (rc.IMAGE_SIZE, rc.IMAGE_SIZE)
    proprio_dim: int = rc.NUM_JOINTS
    tactile_dim: int = rc.NUM_TACTILE_NODES
    feature_dim: int = 64
    num_keypoints: int = 32
    learnable_temperature: bool = False
    temperature: float = 1.0
    share_encoder_across_cameras: bool = True
    norm: str = "batch"
    pretrained: str | None = None
    rgb_init: str = "random"
    mid_stage: str = "layer1"
    last_stage: str = "layer4"
    resnet_width: int = 64
    attn_dim: int = 128
    attn_heads: int = 4
    attn_latents: int = 4
    attn_tactile_tokens: int = 4
    attn_state_tokens: int = 3
    attn_dropout: float = 0.1
    attn_out_dim: int = 256
    clip_embed_dim: int = 256
    clip_proj_dim: int = 128
    clip_tactile_window: int = 5
    clip_tactile_hidden: int = 256
    dtype: str = "float32"
    saliency_init: str = "zero"
    feature_activation: str = "relu"
    saliency_scale: float = 1.0

    def __post_init__(self):
        precision.check_dtype("FusionConfig", self.dtype)
        if self.feature_activation is None:  # `--set ...feature_activation=none` parses to None
            object.__setattr__(self, "feature_activation", "none")
        if self.feature_activation not in FEATURE_ACTIVATIONS:
            raise ValueError(
                f"FusionConfig.feature_activation must be one of {list(FEATURE_ACTIVATIONS)}, "
                f"got {self.feature_activation!r}"
            )
        if self.saliency_init not in EXTRA_INITS:
            raise ValueError(
                f"FusionConfig.saliency_init must be one of {list(EXTRA_INITS)}, got {self.saliency_init!r}"
            )
        if self.name not in FUSIONS:
            raise ValueError(f"FusionConfig.name must be one of {list_fusions()}, got {self.name!r}")
        if isinstance(self.image_size, list):
            object.__setattr__(self, "image_size", tuple(self.image_size))
        if (
            not isinstance(self.image_size, tuple)
            or len(self.image_size) != 2
            or not all(isinstance(s, int) and s >= 33 for s in self.image_size)
        ):
            # < 33 px gives a 1x1 ResNet map: the spatial softmax would output a constant.
            raise ValueError(
                f"FusionConfig.image_size must be (H, W) ints >= 33 (the trunk map is ceil(H/32) x "
                f"ceil(W/32) and spatial softmax needs >= 2 cells), got {self.image_size!r}"
            )
        for f in (
            "num_cameras",
            "proprio_dim",
            "tactile_dim",
            "feature_dim",
            "num_keypoints",
            "attn_dim",
            "attn_heads",
            "attn_latents",
            "attn_tactile_tokens",
            "attn_state_tokens",
            "attn_out_dim",
            "clip_embed_dim",
            "clip_proj_dim",
            "clip_tactile_window",
            "clip_tactile_hidden",
        ):
            v = getattr(self, f)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"FusionConfig.{f} must be a positive int, got {v!r}")
        if self.norm not in NORMS:
            raise ValueError(f"FusionConfig.norm must be one of {NORMS}, got {self.norm!r}")
        if not isinstance(self.resnet_width, int) or self.resnet_width < 16 or self.resnet_width % 16:
            raise ValueError(f"FusionConfig.resnet_width must be a multiple of 16, got {self.resnet_width!r}")
        if self.pretrained is not None:
            if self.norm != "batch":
                raise ValueError(
                    f"FusionConfig.pretrained={self.pretrained!r} holds BatchNorm weights; it needs "
                    f"norm='batch', got norm={self.norm!r}"
                )
            if self.resnet_width != 64:
                raise ValueError(f"FusionConfig.pretrained needs resnet_width=64, got resnet_width={self.resnet_width}")
            if self.saliency_init != "zero":
                raise ValueError(
                    f"FusionConfig.pretrained={self.pretrained!r} is grafted with zero saliency stem "
                    f"weights; it needs saliency_init='zero', got {self.saliency_init!r}"
                )
        if not isinstance(self.rgb_init, str) or not (
            self.rgb_init == "random"
            or (self.rgb_init.startswith(RGB_INIT_PRETRAINED) and len(self.rgb_init) > len(RGB_INIT_PRETRAINED))
        ):
            raise ValueError(f"FusionConfig.rgb_init must be 'random' or 'pretrained:PATH', got {self.rgb_init!r}")
        if self.rgb_init != "random":
            if self.pretrained is not None:
                raise ValueError(
                    f"FusionConfig.rgb_init={self.rgb_init!r} and pretrained="
                    f"{self.pretrained!r} both name trunk weights; set one"
                )
            if self.saliency_init != "zero":
                raise ValueError(
                    f"FusionConfig.rgb_init={self.rgb_init!r} keeps the saliency stem "
                    f"weights at zero; it needs saliency_init='zero', got "
                    f"{self.saliency_init!r}"
                )
        if not (isinstance(self.temperature, (int, float)) and self.temperature > 0):
            raise ValueError(f"FusionConfig.temperature must be > 0, got {self.temperature!r}")
        if isinstance(self.saliency_scale, bool) or not (
            isinstance(self.saliency_scale, (int, float)) and 0 < self.saliency_scale < float("inf")
        ):
            raise ValueError(f"FusionConfig.saliency_scale must be a finite number > 0, got {self.saliency_scale!r}")
        if self.last_stage not in LAST_STAGES:
            raise ValueError(f"FusionConfig.last_stage must be one of {list(LAST_STAGES)}, got {self.last_stage!r}")
        if self.mid_stage not in STAGES[: STAGES.index(self.last_stage)]:
            raise ValueError(
                f"FusionConfig.mid_stage must be one of {STAGES[: STAGES.index(self.last_stage)]} "
                f"(the stages before last_stage={self.last_stage!r}), got {self.mid_stage!r}"
            )
        if self.attn_dim % self.attn_heads:
            raise ValueError(f"FusionConfig.attn_dim={self.attn_dim} must be divisible by attn_heads={self.attn_heads}")
        if not 0.0 <= self.attn_dropout < 1.0:
            raise ValueError(f"FusionConfig.attn_dropout must be in [0, 1), got {self.attn_dropout!r}")

    def replace(self, **kw) -> FusionConfig:
        return dataclasses.replace(self, **kw)


# ----------------------------------------------------------------------------- helpers


def check_obs(config: FusionConfig, obs: Mapping[str, Array], keys: tuple[str, ...]) -> tuple[int, int]:
    """Check ``obs[k]`` shapes for ``k`` in ``keys``; returns (B, T_o). ValueError names the key."""
    h, w = config.image_size
    c = config.num_cameras
    trailing = {
        "rgb": (c, h, w, 3),
        "saliency": (c, h, w),
        "proprio": (config.proprio_dim,),
        "tactile": (config.tactile_dim,),
    }
    bt = None
    for k in keys:
        if k not in obs:
            raise ValueError(f"fusion {config.name!r} needs obs[{k!r}]; got keys {sorted(obs)}")
        x = obs[k]
        shape = tuple(jnp.shape(x))
        want = trailing[k]
        if len(shape) != 2 + len(want) or shape[2:] != want:
            raise ValueError(f"obs[{k!r}] must be (B, T_o, {', '.join(map(str, want))}), got shape {shape}")
        if not jnp.issubdtype(jnp.result_type(x), jnp.floating):
            raise TypeError(f"obs[{k!r}] must be floating point, got dtype {jnp.result_type(x)}")
        if bt is None:
            bt = shape[:2]
        elif shape[:2] != bt:
            raise ValueError(f"obs[{k!r}] has (B, T_o) = {shape[:2]}, other keys have {bt}")
    return bt


def _flat(x: Array) -> Array:
    """(B, T, ...) -> (B * T, ...)."""
    return x.reshape((-1,) + x.shape[2:])


def _encoder(config: FusionConfig, mode: str, name: str) -> MultiCameraEncoder:
    return MultiCameraEncoder(
        num_cameras=config.num_cameras,
        share=config.share_encoder_across_cameras,
        mode=mode,
        norm=config.norm,
        num_keypoints=config.num_keypoints,
        feature_dim=config.feature_dim,
        learnable_temperature=config.learnable_temperature,
        temperature=config.temperature,
        mid_stage=config.mid_stage,
        last_stage=config.last_stage,
        width=config.resnet_width,
        dtype=precision.array_dtype(config.dtype),
        saliency_init=config.saliency_init,
        feature_activation=config.feature_activation,
        saliency_scale=config.saliency_scale,
        name=name,
    )


class _Fusion(nn.Module):
    """Base: subclasses define ``keys``, ``output_dim(config)`` and ``fuse(flat obs, train)``."""

    config: FusionConfig
    keys: tuple[str, ...] = ()
    # g[:, t] depends on step t's observation only (see `Policy.per_step_conditioning`)
    per_step = True

    @staticmethod
    def output_dim(config: FusionConfig) -> int:
        raise NotImplementedError

    @property
    def cond_dim(self) -> int:
        """D_g, the width of one condition token."""
        return self.output_dim(self.config)

    @nn.compact
    def __call__(self, obs: Mapping[str, Array], *, train: bool) -> Array:
        """``obs`` (see module doc) -> ``g`` ``(B, T_o, cond_dim)`` float32."""
        b, t = check_obs(self.config, obs, self.keys)
        flat = {k: _flat(jnp.asarray(obs[k], jnp.float32)) for k in self.keys}
        if "tactile" in self.keys:
            flat["tactile_history"] = jnp.asarray(obs["tactile"], jnp.float32)
        g = self.fuse(flat, train)
        return g.reshape(b, t, g.shape[-1])

    def fuse(self, obs: Mapping[str, Array], train: bool) -> Array:
        raise NotImplementedError


# ----------------------------------------------------------------------------- fusions


class VisionFusion(_Fusion):
    """RGB only: g = [proprio, vis]."""

    keys: tuple[str, ...] = ("rgb", "proprio")

    @staticmethod
    def output_dim(config):
        return config.proprio_dim + config.num_cameras * config.feature_dim

    def fuse(self, obs, train):
        vis = _encoder(self.config, "rgb", "visual_encoder")(obs["rgb"])
        return jnp.concatenate([obs["proprio"], vis], axis=-1)


class RGBOverlayFusion(VisionFusion):
    """``vision`` on RGB images with tactile contacts drawn in (``saliency.render_rgb_overlay``)."""


class ConcatFusion(_Fusion):
    """g = [proprio, vis, tactile] (paper Fig. 8a)."""

    keys: tuple[str, ...] = ("rgb", "proprio", "tactile")

    @staticmethod
    def output_dim(config):
        return config.proprio_dim + config.num_cameras * config.feature_dim + config.tactile_dim

    def fuse(self, obs, train):
        vis = _encoder(self.config, "rgb", "visual_encoder")(obs["rgb"])
        return jnp.concatenate([obs["proprio"], vis, obs["tactile"]], axis=-1)


class FiLM(nn.Module):
    """Tactile-conditioned feature-wise modulation: ``gamma(f) * x + beta(f)``,
    ``[gamma, beta] = Linear(Mish(f))`` (App. D)."""

    @nn.compact
    def __call__(self, x: Array, cond: Array) -> Array:
        d = x.shape[-1]
        gb = nn.Dense(2 * d, name="proj")(mish(cond))
        gamma, beta = gb[..., :d], gb[..., d:]
        return gamma * x + beta


class FiLMFusion(_Fusion):
    """g = [FiLM_s(proprio; tactile), FiLM_v(vis; tactile), tactile]."""

    keys: tuple[str, ...] = ("rgb", "proprio", "tactile")

    @staticmethod
    def output_dim(config):
        return config.proprio_dim + config.num_cameras * config.feature_dim + config.tactile_dim

    def fuse(self, obs, train):
        vis = _encoder(self.config, "rgb", "visual_encoder")(obs["rgb"])
        f = obs["tactile"]
        state = FiLM(name="film_state")(obs["proprio"], f)
        vis = FiLM(name="film_visual")(vis, f)
        return jnp.concatenate([state, vis, f], axis=-1)


class CrossAttnFusion(_Fusion):
    """Perceiver-style latent cross-attention over visual, tactile and state tokens (App. D)."""

    keys: tuple[str, ...] = ("rgb", "proprio", "tactile")

    @staticmethod
    def output_dim(config):
        return config.attn_out_dim

    def fuse(self, obs, train):
        cfg = self.config
        d, n = cfg.attn_dim, obs["proprio"].shape[0]
        vis = _encoder(cfg, "rgb", "visual_encoder")(obs["rgb"])  # (N, C F)
        vis_tok = nn.Dense(d, name="visual_proj")(vis.reshape(n, cfg.num_cameras, cfg.feature_dim))
        tac_tok = nn.Dense(cfg.attn_tactile_tokens * d, name="tactile_proj")(obs["tactile"])
        st_tok = nn.Dense(cfg.attn_state_tokens * d, name="state_proj")(obs["proprio"])
        tokens = jnp.concatenate(
            [vis_tok, tac_tok.reshape(n, cfg.attn_tactile_tokens, d), st_tok.reshape(n, cfg.attn_state_tokens, d)],
            axis=1,
        )  # (N, C + 4 + 3, d)
        # One learnable embedding per view (visual tokens) and per modality token.
        emb = self.param("token_embed", nn.initializers.normal(0.02), (tokens.shape[1], d))
        tokens = tokens + emb
        lat = self.param("latents", nn.initializers.normal(0.02), (cfg.attn_latents, d))
        lat = jnp.broadcast_to(lat, (n,) + lat.shape)
        det = not train
        kv = nn.LayerNorm(name="ln_tokens")(tokens)
        lat = lat + nn.MultiHeadDotProductAttention(cfg.attn_heads, qkv_features=d, name="cross_attn")(
            nn.LayerNorm(name="ln_cross")(lat), kv
        )
        lat = lat + nn.MultiHeadDotProductAttention(cfg.attn_heads, qkv_features=d, name="self_attn")(
            nn.LayerNorm(name="ln_self")(lat)
        )
        h = nn.gelu(nn.Dense(4 * d, name="ffn_in")(nn.LayerNorm(name="ln_ffn")(lat)))
        h = nn.Dropout(cfg.attn_dropout)(h, deterministic=det)
        lat = lat + nn.Dropout(cfg.attn_dropout)(nn.Dense(d, name="ffn_out")(h), deterministic=det)
        pooled = lat.mean(axis=1)  # (N, d)
        skip_s = nn.Dense(d, name="state_skip")(obs["proprio"])
        skip_t = nn.Dense(d, name="tactile_skip")(obs["tactile"])
        return nn.Dense(cfg.attn_out_dim, name="out")(jnp.concatenate([pooled, skip_s, skip_t], axis=-1))


class ClipFusion(_Fusion):
    """Frozen VT-CLIP vision and tactile features + proprio (App. D, stage 2)."""

    keys: tuple[str, ...] = ("rgb", "proprio", "tactile")
    per_step = False  # the tactile encoder reads the last clip_tactile_window steps

    @staticmethod
    def output_dim(config):
        return 2 * config.clip_embed_dim + config.proprio_dim

    def fuse(self, obs, train):
        cfg = self.config
        vtclip = VTClip(
            num_cameras=cfg.num_cameras,
            embed_dim=cfg.clip_embed_dim,
            proj_dim=cfg.clip_proj_dim,
            tactile_hidden=cfg.clip_tactile_hidden,
            norm=cfg.norm,
            width=cfg.resnet_width,
            name="vtclip",
        )
        windows = _flat(tactile_windows(obs["tactile_history"], cfg.clip_tactile_window))  # (N, L, M)
        v, t = vtclip.encode(obs["rgb"], windows)
        v, t = jax.lax.stop_gradient(v), jax.lax.stop_gradient(t)  # frozen feature extractors
        return jnp.concatenate([v, t, obs["proprio"]], axis=-1)


class RGBSFusion(_Fusion):
    """Ours: early fusion through a zero-initialized 4th stem channel; g = [proprio, vis]."""

    keys: tuple[str, ...] = ("rgb", "saliency", "proprio")

    @staticmethod
    def output_dim(config):
        return config.proprio_dim + config.num_cameras * config.feature_dim

    def fuse(self, obs, train):
        vis = _encoder(self.config, "early", "visual_encoder")(obs["rgb"], obs["saliency"])
        return jnp.concatenate([obs["proprio"], vis], axis=-1)


class RGBSLateFusion(_Fusion):
    """Late fusion (App. C): separate RGB and saliency encoders; g = [proprio, vis_rgb, vis_s].

    The saliency map is repeated to 3 channels and goes through the same RGB encoder interface
    (including the ImageNet normalization), so both encoders can start from the same weights.
    """

    keys: tuple[str, ...] = ("rgb", "saliency", "proprio")

    @staticmethod
    def output_dim(config):
        return config.proprio_dim + 2 * config.num_cameras * config.feature_dim

    def fuse(self, obs, train):
        vis = _encoder(self.config, "rgb", "visual_encoder")(obs["rgb"])
        s3 = jnp.repeat(obs["saliency"][..., None], 3, axis=-1)
        sal = _encoder(self.config, "rgb", "saliency_encoder")(s3)
        return jnp.concatenate([obs["proprio"], vis, sal], axis=-1)


class RGBSMidFusion(_Fusion):
    """Intermediate fusion (App. C): saliency branch -> zero-init 1x1 conv -> added at ``mid_stage``."""

    keys: tuple[str, ...] = ("rgb", "saliency", "proprio")

    @staticmethod
    def output_dim(config):
        return config.proprio_dim + config.num_cameras * config.feature_dim

    def fuse(self, obs, train):
        vis = _encoder(self.config, "mid", "visual_encoder")(obs["rgb"], obs["saliency"])
        return jnp.concatenate([obs["proprio"], vis], axis=-1)


FUSIONS: dict[str, type[_Fusion]] = {
    "vision": VisionFusion,
    "concat": ConcatFusion,
    "film": FiLMFusion,
    "cross_attn": CrossAttnFusion,
    "clip": ClipFusion,
    "rgbs": RGBSFusion,
    "rgbs_late": RGBSLateFusion,
    "rgbs_mid": RGBSMidFusion,
    "rgb_overlay": RGBOverlayFusion,
}
REQUIRED_KEYS = {k: v.keys for k, v in FUSIONS.items()}


def list_fusions() -> list[str]:
    """Registry keys, in registration order."""
    return list(FUSIONS)


def make_fusion(config: FusionConfig) -> _Fusion:
    """The fusion module for ``config.name``; ``module.apply(variables, obs, train=...)``."""
    if not isinstance(config, FusionConfig):
        raise TypeError(f"make_fusion needs a FusionConfig, got {type(config).__name__}")
    return FUSIONS[config.name](config)


def cond_dim(config: FusionConfig) -> int:
    """D_g: the width of each of the T_o condition tokens that ``config``'s fusion returns."""
    return FUSIONS[config.name].output_dim(config)


def example_obs(config: FusionConfig, batch: int = 1, obs_steps: int = 1) -> dict[str, Array]:
    """Zero observations of the right shapes (for ``init`` and shape checks)."""
    h, w = config.image_size
    c = config.num_cameras
    return {
        "rgb": jnp.zeros((batch, obs_steps, c, h, w, 3), jnp.float32),
        "saliency": jnp.zeros((batch, obs_steps, c, h, w), jnp.float32),
        "proprio": jnp.zeros((batch, obs_steps, config.proprio_dim), jnp.float32),
        "tactile": jnp.zeros((batch, obs_steps, config.tactile_dim), jnp.float32),
    }


@functools.lru_cache(maxsize=16)
def _jitted_init(config: FusionConfig):
    """The fusion's jitted ``init`` (rng, obs) -> variables, one per config (a FusionConfig is a
    frozen dataclass whose list fields __post_init__ turns into tuples, so it is hashable), so
    that initializing several seeds or runs of one config compiles once (13 s per call for the
    tests' tiny RGB-S on the 2-core CPU when it compiled every time).
    ``rng`` is the params key itself, so init_fusion(cfg, k) == model.init({"params": k, ...})."""
    model = make_fusion(config)
    return jax.jit(lambda r, o: model.init({"params": r, "dropout": jax.random.fold_in(r, 1)}, o, train=False))


def init_fusion(config: FusionConfig, rng: Array, obs: Mapping[str, Array] | None = None) -> dict:
    """Initialize a fusion's variables; load pretrained ResNet-18 trunks if ``config.pretrained``.

    ``config.rgb_init = "pretrained:PATH"`` grafts the trunk PATH names (``load_rgb_init``)
    likewise. Every ResNet-18 in the module (``rgbs_late`` and ``clip`` hold several) receives the
    same weights; 4-channel stems get them on R, G, B and zeros on S. Without a file the
    trunks keep their random init and a notice is logged. Nothing is downloaded.

    Returns ``{"params", "batch_stats"}`` (norm="batch") or ``{"params"}`` (norm="group").
    """
    from rgbs_jax.models.convert import graft_resnet18, load_torchvision_resnet18

    # rgb_init's weights are read and checked first: a missing or damaged file fails at once.
    trunk, source = load_rgb_init(config) if config.rgb_init != "random" else (None, None)
    obs = example_obs(config) if obs is None else obs
    variables = _jitted_init(config)(rng, obs)
    variables = jax.tree_util.tree_map(lambda x: x, dict(variables))
    if trunk is not None:
        variables, n = graft_resnet18(variables, trunk)
        log.info("rgb_init: loaded %s into %d trunk(s) of fusion %r", source, n, config.name)
        return variables
    if config.pretrained is None:
        log.warning(
            "FusionConfig.pretrained is None: ResNet-18 trunks of fusion %r use random init "
            "(give a torchvision resnet18 .pth/.npz/.safetensors file for ImageNet weights)",
            config.name,
        )
        return variables
    trunk = load_torchvision_resnet18(config.pretrained)
    variables, n = graft_resnet18(variables, trunk)
    log.info("loaded ImageNet ResNet-18 weights from %s into %d trunk(s)", config.pretrained, n)
    return variables


def rgb_init_path(config: FusionConfig) -> str | None:
    """The weights path of ``config.rgb_init`` ("pretrained:PATH" -> PATH; "random" -> None)."""
    if config.rgb_init == "random":
        return None
    return config.rgb_init[len(RGB_INIT_PRETRAINED) :]


def load_rgb_init(config: FusionConfig) -> tuple[dict, str]:
    """The trunk variables ``config.rgb_init`` names, checked against the fusion's trunk, and a
    line saying what they are (path, sha256 of the weights, the pretraining's held-out error).

    A directory is a ``python -m rgbs_jax.pretrain`` checkpoint (``rgbs_jax.pretrain.load_trunk``:
    checksums verified; its width and norm must equal the fusion's); a file is torchvision's
    resnet18 (``load_torchvision_resnet18``; norm "batch", width 64). A missing path raises
    FileNotFoundError with the one command that makes it.
    """
    import os

    from rgbs_jax.models.convert import _file_sha256_hex, load_torchvision_resnet18

    path = rgb_init_path(config)
    if os.path.isdir(path):
        from rgbs_jax import pretrain  # pylint: disable=import-outside-toplevel

        trunk, meta = pretrain.load_trunk(path)
        t = meta["trunk"]
        for field, want, got in (("resnet_width", config.resnet_width, t["width"]), ("norm", config.norm, t["norm"])):
            if want != got:
                raise ValueError(
                    f"FusionConfig.rgb_init={config.rgb_init!r} is a trunk of {field}="
                    f"{got!r}; the fusion has {field}={want!r}"
                )
        made_at = meta.get("pretrain", {}).get("image_size")
        expect = round(config.image_size[0] / meta.get("pretrain", {}).get("crop_ratio", 1.0))
        if made_at is not None and made_at != expect:
            log.warning(
                "rgb_init trunk %s was pretrained on %d px frames; this fusion sees %s px",
                path,
                made_at,
                config.image_size,
            )
        res = meta.get("result", {})
        err = (
            f", held-out keypoint error {res['heldout_px']:.2f} px (mean predictor "
            f"{res['heldout_mean_predictor_px']:.2f} px)"
            if "heldout_px" in res
            else ""
        )
        sha = _file_sha256_hex(os.path.join(path, pretrain.TRUNK_FILE))
        return trunk, f"pretrained trunk {path} (sha256 {sha[:12]}{err})"
    if os.path.isfile(path):
        if config.norm != "batch" or config.resnet_width != 64:
            raise ValueError(
                f"FusionConfig.rgb_init={config.rgb_init!r} is a torchvision resnet18 "
                f"file (BatchNorm, width 64); the fusion has norm={config.norm!r}, "
                f"resnet_width={config.resnet_width}"
            )
        return load_torchvision_resnet18(path), f"torchvision resnet18 {path} (sha256 {_file_sha256_hex(path)[:12]})"
    size = round(config.image_size[0] / 0.95)
    raise FileNotFoundError(
        f"FusionConfig.rgb_init: {path} does not exist; make it with `python -m rgbs_jax.pretrain "
        f"--image-size {size} --width {config.resnet_width} --out {path}` (or set "
        f"policy.fusion_config.rgb_init=random)"
    )


def encode_with_image_features(fusion: nn.Module, variables, obs: Mapping[str, Array]) -> tuple[Array, list[Array]]:
    """``fusion.apply(variables, obs, train=False)`` (the condition tokens g) and, from the same
    pass, the output features of every :class:`ImageEncoder` inside it: one ``(N, feature_dim)``
    array per encoder instance (N = B * T_o * cameras for a shared encoder, B * T_o per camera
    otherwise), in the order Flax stores them; empty for a fusion without one (``clip``). With
    ``feature_activation="relu"`` these are the ReLU's outputs, so a unit that is 0 on every
    sample is dead: its pre-activation is negative everywhere and it gets no gradient, so it
    stays dead."""
    g, inter = fusion.apply(
        variables,
        obs,
        train=False,
        capture_intermediates=lambda m, method: isinstance(m, ImageEncoder) and method == "__call__",
    )
    return g, jax.tree_util.tree_leaves(inter.get("intermediates", {}))


def alive_units(features: list[Array]) -> tuple[Array, int]:
    """(units positive for at least one sample, all units) over the encoders of
    ``encode_with_image_features``: the visual encoder's live output units (a ReLU unit that is 0
    for every input is dead). With ``feature_activation="none"`` units cannot die; the count then only says how many
    are positive somewhere."""
    if not features:
        return jnp.zeros((), jnp.int32), 0
    alive = sum(jnp.sum(jnp.any(f > 0, axis=0)) for f in features)
    return alive.astype(jnp.int32), sum(int(f.shape[-1]) for f in features)


def trainable_mask(config: FusionConfig, params: Mapping[str, Any]) -> Any:
    """Pytree of bools like ``params``: False for frozen parts (the VT-CLIP encoders of ``clip``).

    Use with ``optax.masked`` / ``optax.multi_transform`` so frozen weights get no update (and no
    weight decay); ``stop_gradient`` alone would still let decoupled weight decay shrink them.
    """
    frozen = {"vtclip"} if config.name == "clip" else set()

    def mark(tree, is_frozen):
        if isinstance(tree, Mapping):
            return {k: mark(v, is_frozen or k in frozen) for k, v in tree.items()}
        return not is_frozen

    return mark(params, False)
