"""The policy's training batch from sampled windows (`rgbs_jax.data.sample_batch`,
`gather_windows`): saliency rendered from the stored contacts, observation noise, random erasing
and the augmentation of `policy_obs`. Shared by the step, the open-loop diagnostics and VT-CLIP
stage 1."""

from __future__ import annotations

import jax

from rgbs_jax.config import TrainConfig
from rgbs_jax.data.augment import erase_images
from rgbs_jax.observation import policy_obs, window_saliency


def batch_from_windows(raw: dict, cfg: TrainConfig, rng, train: bool = True) -> dict:
    """A `sample_batch` result -> the policy's training batch {"obs", "action"[, "action_is_pad"]}.

    ACT's L1 is masked on padded actions (the paper's "L1 masked action reconstruction loss"); DP
    and BC-MLP regress every position, as diffusion_policy.
    """
    o = raw["obs"]
    sal = window_saliency(o, raw["camera"], cfg.saliency, cfg.data.image_size)
    proprio = o["proprio"]
    if train and cfg.data.proprio_noise > 0:  # observation noise: the targets stay clean
        noise = jax.random.normal(jax.random.fold_in(rng, 1), proprio.shape, proprio.dtype)
        proprio = proprio + cfg.data.proprio_noise * noise
    rgb = o["rgb"]
    if train and cfg.data.erase_prob > 0:  # random erasing of the RGB only (DataConfig)
        rgb = erase_images(
            jax.random.fold_in(rng, 2),
            rgb,
            prob=cfg.data.erase_prob,
            fraction=cfg.data.erase_fraction,
            shared_axes=(1,),
        )
    obs = policy_obs(
        rgb,
        sal,
        proprio,
        o["tactile"],
        augment=cfg.data.augment_config(),
        fusion=cfg.policy.fusion,
        rng=rng,
        train=train,
    )
    batch = {"obs": obs, "action": raw["action"]}
    if cfg.policy.head == "act":
        batch["action_is_pad"] = raw["is_pad"]
    return batch
