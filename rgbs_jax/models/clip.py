"""VT-CLIP: contrastive vision-tactile pretraining for the ``clip`` fusion baseline (paper App. D).

Stage 1 (this module): a vision encoder (one ResNet-18 per camera view, global-average-pooled
512-d features concatenated and projected to 256-d) and a tactile encoder (a flattened tactile
history window of length 5, three-layer MLP with Mish, 256-d) are each projected to a 128-d
L2-normalized space and trained with the symmetric CLIP loss (Radford et al. 2021) with a learnable
logit scale (initialized to 1/0.07, clipped at 100).

Stage 2 (``rgbs_jax.models.fusion``, entry ``clip``): the two 256-d encoder outputs are frozen
features (``stop_gradient``; exclude them from the optimizer with ``fusion.trainable_mask``) that are
concatenated with proprioception per observation step. :func:`graft_vtclip` copies stage-1
parameters into a ``clip`` fusion's variables.

Shapes: ``rgb`` ``(N, C, H, W, 3)`` float32 in [0, 1] (RGB order; ImageNet-normalized inside),
``tactile_window`` ``(N, window, tactile_dim)`` (oldest first, already normalized).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax

from rgbs_jax.models.encoder import normalize_rgb
from rgbs_jax.models.resnet import ResNet18
from rgbs_jax.models.unet1d import mish

Array = jax.Array


def tactile_windows(tactile: Array, window: int) -> Array:
    """Causal tactile history windows for every step.

    Args:
      tactile: ``(B, T, D)`` readings, oldest first.
      window: window length L.

    Returns:
      ``(B, T, L, D)``: entry ``[:, t]`` holds steps ``t-L+1 .. t``; steps before 0 repeat step 0
      (edge padding, as the policy's observation queue is filled with copies of the first step).
    """
    if tactile.ndim != 3:
        raise ValueError(f"tactile must be (B, T, D), got shape {tactile.shape}")
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    t = tactile.shape[1]
    idx = jnp.arange(t)[:, None] + jnp.arange(window)[None, :] - (window - 1)  # (T, L)
    return tactile[:, jnp.clip(idx, 0, t - 1)]


class _PooledResNet18(nn.Module):
    """``(N, H, W, 3)`` normalized RGB -> ``(N, 512)`` global-average-pooled ResNet-18 features."""

    norm: str = "batch"
    width: int = 64

    @nn.compact
    def __call__(self, x: Array) -> Array:
        h = ResNet18(in_channels=3, norm=self.norm, width=self.width, name="trunk")(x)
        return h.mean(axis=(1, 2))


class ClipVisionEncoder(nn.Module):
    """``(N, C, H, W, 3)`` -> ``(N, embed_dim)``: per-camera ResNet-18 + avg-pool, concat, Linear."""

    num_cameras: int
    embed_dim: int = 256
    norm: str = "batch"
    width: int = 64

    @nn.compact
    def __call__(self, rgb: Array) -> Array:
        if rgb.ndim != 5 or rgb.shape[1] != self.num_cameras or rgb.shape[-1] != 3:
            raise ValueError(f"rgb must be (N, {self.num_cameras}, H, W, 3), got shape {rgb.shape}")
        x = normalize_rgb(rgb)
        feats = []
        for c in range(self.num_cameras):
            feats.append(_PooledResNet18(self.norm, self.width, name=f"camera_{c}")(x[:, c]))
        return nn.Dense(self.embed_dim, name="proj")(jnp.concatenate(feats, axis=-1))


class ClipTactileEncoder(nn.Module):
    """``(N, window, D)`` -> ``(N, embed_dim)``: flatten, Dense-Mish-Dense-Mish-Dense."""

    embed_dim: int = 256
    hidden: int = 256

    @nn.compact
    def __call__(self, tactile_window: Array) -> Array:
        if tactile_window.ndim != 3:
            raise ValueError(f"tactile_window must be (N, window, D), got shape {tactile_window.shape}")
        h = tactile_window.reshape(tactile_window.shape[0], -1)
        h = mish(nn.Dense(self.hidden, name="fc0")(h))
        h = mish(nn.Dense(self.hidden, name="fc1")(h))
        return nn.Dense(self.embed_dim, name="fc2")(h)


class VTClip(nn.Module):
    """Vision and tactile encoders plus CLIP projection heads.

    ``encode`` gives the 256-d features the policy uses; ``__call__`` gives the normalized 128-d
    embeddings and the logit scale for :func:`clip_loss`.
    """

    num_cameras: int
    embed_dim: int = 256
    proj_dim: int = 128
    tactile_hidden: int = 256
    norm: str = "batch"
    width: int = 64

    def setup(self):
        self.vision = ClipVisionEncoder(self.num_cameras, self.embed_dim, self.norm, self.width)
        self.tactile = ClipTactileEncoder(self.embed_dim, self.tactile_hidden)
        self.vision_head = nn.Dense(self.proj_dim)
        self.tactile_head = nn.Dense(self.proj_dim)
        self.log_logit_scale = self.param("log_logit_scale", lambda _: jnp.asarray(jnp.log(1.0 / 0.07), jnp.float32))

    def encode(self, rgb: Array, tactile_window: Array) -> tuple[Array, Array]:
        """``(N, embed_dim)`` vision and tactile features."""
        return self.vision(rgb), self.tactile(tactile_window)

    def __call__(self, rgb: Array, tactile_window: Array) -> tuple[Array, Array, Array]:
        v, t = self.encode(rgb, tactile_window)
        zv = _l2_normalize(self.vision_head(v))
        zt = _l2_normalize(self.tactile_head(t))
        scale = jnp.exp(jnp.minimum(self.log_logit_scale, jnp.log(100.0)))
        return zv, zt, scale


def _l2_normalize(x: Array, eps: float = 1e-8) -> Array:
    return x / jnp.sqrt(jnp.sum(x * x, axis=-1, keepdims=True) + eps)


def clip_loss(image_emb: Array, tactile_emb: Array, logit_scale: Array | float) -> Array:
    """Symmetric InfoNCE: mean of image->tactile and tactile->image cross-entropies.

    Args:
      image_emb, tactile_emb: ``(N, d)`` L2-normalized embeddings; row i of each is a positive pair.
      logit_scale: scalar multiplying the cosine similarities.
    """
    if image_emb.shape != tactile_emb.shape or image_emb.ndim != 2:
        raise ValueError(f"embeddings must both be (N, d), got {image_emb.shape} and {tactile_emb.shape}")
    logits = logit_scale * image_emb @ tactile_emb.T  # (N, N)
    labels = jnp.arange(logits.shape[0])
    li = optax.softmax_cross_entropy_with_integer_labels(logits, labels).mean()
    lt = optax.softmax_cross_entropy_with_integer_labels(logits.T, labels).mean()
    return 0.5 * (li + lt)


@flax.struct.dataclass
class ClipTrainState:
    """Stage-1 training state: ``variables`` is ``{"params", "batch_stats"?}``."""

    variables: Any
    opt_state: Any
    step: Array


def init_clip_state(
    model: VTClip, optimizer: optax.GradientTransformation, rng: Array, batch: Mapping[str, Array]
) -> ClipTrainState:
    """Initialize ``model`` on an example ``batch`` (``{"rgb", "tactile"}``, see :func:`make_clip_train_step`)."""
    variables = model.init(rng, batch["rgb"], batch["tactile"])
    return ClipTrainState(variables, optimizer.init(variables["params"]), jnp.zeros((), jnp.int32))


def make_clip_train_step(model: VTClip, optimizer: optax.GradientTransformation) -> Callable:
    """Pure ``step(state, batch) -> (state, {"loss"})``; jit it at the call site.

    ``batch``: ``"rgb"`` ``(N, C, H, W, 3)`` in [0, 1], ``"tactile"`` ``(N, window, D)`` (pairs by
    row, e.g. from :func:`tactile_windows`). BatchNorm statistics stay frozen (never updated).
    """

    def loss_fn(params, other, batch):
        zv, zt, scale = model.apply({"params": params, **other}, batch["rgb"], batch["tactile"])
        return clip_loss(zv, zt, scale)

    def step(state: ClipTrainState, batch: Mapping[str, Array]):
        params = state.variables["params"]
        other = {k: v for k, v in state.variables.items() if k != "params"}
        loss, grads = jax.value_and_grad(loss_fn)(params, other, batch)
        updates, opt_state = optimizer.update(grads, state.opt_state, params)
        params = optax.apply_updates(params, updates)
        new = ClipTrainState({"params": params, **other}, opt_state, state.step + 1)
        return new, {"loss": loss}

    return step


def graft_vtclip(fusion_variables: Mapping[str, Any], clip_variables: Mapping[str, Any], name: str = "vtclip") -> dict:
    """Copy stage-1 ``VTClip`` variables into a ``clip`` fusion's variables (under ``name``).

    Only entries the fusion holds (the encoders, not the projection heads) are copied; every one
    must exist in ``clip_variables`` with the same shape, else ValueError.
    """

    def copy(dst, src, where):
        if isinstance(dst, Mapping):
            if not isinstance(src, Mapping):
                raise ValueError(f"{where}: missing in the VT-CLIP variables")
            out = {}
            for k, v in dst.items():
                if k not in src:
                    raise ValueError(f"{where}/{k}: missing in the VT-CLIP variables")
                out[k] = copy(v, src[k], f"{where}/{k}")
            return out
        if jnp.shape(src) != jnp.shape(dst):
            raise ValueError(f"{where}: VT-CLIP shape {jnp.shape(src)} != fusion shape {jnp.shape(dst)}")
        return jnp.asarray(src, dst.dtype)

    out = {}
    for col, tree in fusion_variables.items():
        tree = dict(tree)
        if name in tree:
            if col not in clip_variables:
                raise ValueError(f"VT-CLIP variables have no {col!r} collection")
            tree[name] = copy(tree[name], clip_variables[col], f"{col}:{name}")
        out[col] = tree
    return out
