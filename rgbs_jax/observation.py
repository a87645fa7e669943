"""What the policy sees: saliency maps, image preprocessing and the observation dict.

One home for the observation that training, evaluation and the exported artifact all build, so
the three cannot drift apart:

- `window_saliency`: maps of a sampled training window from its stored dense contacts (the
  trainer re-renders them with the run's `SaliencyConfig`, so the rendering and misalignment
  ablations need no re-collection);
- `node_saliency`: maps from the 44 tactile node readings placed by forward kinematics (the
  exported artifact and the real-robot runtime, which have no dense contacts);
- `policy_obs`: images and normalized vectors -> the policy's input dict: the crop (random in
  training, centre otherwise) applied to RGB and saliency alike, and the RGB overlay for the
  `rgb_overlay` fusion. Evaluation takes its maps from the env, which renders them like
  `window_saliency` from the same contacts;
- `without_touch`: the saliency maps and tactile readings of the flagged samples as the sensors
  read them without any contact (evaluation's "occluded_no_touch" condition, applied to the
  policy's input only; the trainer's `remove_touch` is the same for stored windows).

Pure functions of arrays and static configs; nothing here imports the trainer.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from rgbs_jax import kinematics
from rgbs_jax.data.augment import AugmentConfig, augment_images
from rgbs_jax.saliency.camera import CameraParams
from rgbs_jax.saliency.config import SaliencyConfig
from rgbs_jax.saliency.contacts import saliency_from_contacts
from rgbs_jax.saliency.variants import render_rgb_overlay


def window_saliency(obs: dict, camera: dict, saliency: SaliencyConfig, image_size: int) -> jax.Array:
    """(B, T_o, C, H, W) saliency of a sampled batch from its stored dense contacts.

    obs: {"contact_pos": (B, T_o, P, 3) m, "contact_mag": (B, T_o, P) N, "contact_mask":
    (B, T_o, P) bool}; camera: {"K", "R": (B, C, 3, 3), "t": (B, C, 3)} of each window's episode.
    """

    def one(pos, mag, active, K, R, t):
        return saliency_from_contacts(pos, mag, CameraParams(K, R, t), saliency, image_size=image_size, active=active)

    over_time = jax.vmap(one, in_axes=(0, 0, 0, None, None, None))
    return jax.vmap(over_time)(
        obs["contact_pos"], obs["contact_mag"], obs["contact_mask"], camera["K"], camera["R"], camera["t"]
    )


def node_saliency(
    chain, joints: jax.Array, tactile: jax.Array, cameras: CameraParams, saliency: SaliencyConfig, image_size: int
) -> jax.Array:
    """(T, C, S, S) saliency of the 44 tactile nodes, placed by forward kinematics.

    joints: (T, 22) rad; tactile: (T, 44) N; chain: `rgbs_jax.kinematics` chain of the robot.
    """

    def one(q, force):
        positions = kinematics.tactile_node_positions(chain, q)  # (44, 3) world, m
        return saliency_from_contacts(positions, force, cameras, saliency, image_size=image_size)

    return jax.vmap(one)(joints, tactile)


def without_touch(saliency: jax.Array, tactile: jax.Array, remove: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(saliency, tactile) with the touch of the samples where `remove` is True taken away: their
    maps all zero and their tactile readings zero (what the sensors read without contact), the
    others unchanged.

    saliency: (B, ...) maps in [0, 1]; tactile: (B, ...) raw readings in N (before normalization,
    so that a removed reading normalizes as a reading of 0 N does); remove: (B,) bool. Apply it
    before `policy_obs`, so that every fusion (the saliency channel, the tactile vector, the RGB
    overlay drawn from the maps) gets no touch.
    """
    remove = jnp.asarray(remove, bool)
    if remove.ndim != 1 or remove.shape[0] != saliency.shape[0] or remove.shape[0] != tactile.shape[0]:
        raise ValueError(
            f"remove must be (B,) with B the batch of saliency {tuple(saliency.shape)} and tactile "
            f"{tuple(tactile.shape)}, got shape {tuple(remove.shape)}"
        )

    def drop(x):
        return jnp.where(remove.reshape((-1,) + (1,) * (x.ndim - 1)), jnp.zeros_like(x), x)

    return drop(saliency), drop(tactile)


def policy_obs(
    rgb, saliency, proprio, tactile, *, augment: AugmentConfig, fusion: str | None, rng, train: bool
) -> dict:
    """The policy's observation from images and normalized vectors.

    Args:
      rgb: (B, T_o, C, H, W, 3) float32 in [0, 1]; saliency: (B, T_o, C, H, W) in [0, 1].
      proprio: (B, T_o, 22), tactile: (B, T_o, 44), normalized.
      augment: the run's `AugmentConfig` (`DataConfig.augment_config()`).
      fusion: the fusion's name (`rgb_overlay` draws the saliency into the RGB).
      rng: augmentation key (unused when train is False).
      train: random crop / shift (one offset per sample, shared by its T_o frames) if True, the
        centre crop otherwise.

    Returns:
      {"rgb": (B, T_o, C, h, w, 3), "saliency": (B, T_o, C, h, w), "proprio", "tactile"} with
      (h, w) the policy's image size.
    """
    rgb, saliency = augment_images(rng, rgb, saliency, augment, train, shared_axes=(1,))
    if fusion == "rgb_overlay":
        rgb = render_rgb_overlay(rgb, saliency)
    return {"rgb": rgb, "saliency": saliency, "proprio": proprio, "tactile": tactile}
