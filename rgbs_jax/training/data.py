"""A run's data: the dataset on disk (collected by the scripted expert when missing or short,
`ensure_dataset`), its training episodes on the device with the normalizer fitted on them
(`load_data`) and the held-out episodes (`heldout_dataset`)."""

from __future__ import annotations

import os

import numpy as np

from rgbs_jax.config import TrainConfig
from rgbs_jax.data import fit_normalizer, load_dataset, make_device_dataset
from rgbs_jax.data.lerobot import with_node_contacts
from rgbs_jax.data.normalizer import DEFAULT_KEYS
from rgbs_jax.data.storage import DatasetReader

DEVICE_KEYS = ("rgb", "proprio", "action", "tactile", "contact_pos", "contact_mag", "contact_mask")
# Per-frame dataset arrays put on device too when the dataset has them: "correction" (True while
# the expert corrects from touch), to check the decision windows of the open-loop metrics
# (`rgbs_jax.diagnostics`).
OPTIONAL_DEVICE_KEYS = ("correction",)
# SIM_IMPORT: the simulator (rgbs_jax.sim, rgbs_jax.evaluate: MuJoCo, MJX and MuJoCo Warp) is
# imported in the functions that collect or evaluate, not at import: it is most of the import
# time of the package, which `--print-config`, `--help` and a training job without evaluation
# never use.


def ensure_dataset(cfg: TrainConfig) -> str:
    """The dataset path. When it holds fewer than `cfg.num_demos + data.val_episodes` episodes
    (or is missing) the scripted expert collects the rest there first (collection resumes: the
    stored episodes are kept). A dataset named by `data.dataset` that is smaller is used as it is,
    with a notice."""
    path = cfg.dataset_path
    n = cfg.num_demos + cfg.data.val_episodes
    have = DatasetReader(path).num_episodes if os.path.exists(os.path.join(path, "zarr.json")) else 0
    if have >= n:
        return path
    if have and cfg.data.dataset is not None:
        print(
            f"note: dataset {path} holds {have} episodes, fewer than data.num_demos + "
            f"data.val_episodes = {n}; training on what it holds"
        )
        return path
    try:
        from rgbs_jax import collect as collect_lib  # lazily: the collector is a separate module
    except ImportError as e:
        raise FileNotFoundError(
            f"dataset {path!r} is missing and rgbs_jax.collect is not available to collect it ({e})"
        ) from None
    from rgbs_jax.sim import make_env  # SIM_IMPORT

    worlds = min(cfg.data.collect_worlds, n - have)
    held = f" (+{cfg.data.val_episodes} held out)" if cfg.data.val_episodes else ""
    what = f"has {have} episodes" if have else "missing"
    print(
        f"dataset {path} {what}: collecting up to {cfg.num_demos}{held} demonstrations of "
        f"{cfg.task} at {cfg.data.image_size} px in {worlds} worlds ({cfg.expert} expert)"
    )
    env = make_env(
        cfg.task,
        num_worlds=worlds,
        image_size=cfg.data.image_size,
        tactile=True,
        render=True,
        episode_steps=cfg.data.collect_steps,
        physics=cfg.physics,
    )
    collect_lib.collect(env, path, n, seed=cfg.train.seed, expert=cfg.data.expert, noise_share=cfg.data.aim_noise_share)
    return path


def load_data(cfg: TrainConfig, path: str, normalizer=None):
    """(host Dataset, Normalizer, DeviceDataset of the training episodes on the default device).

    With `data.saliency_source = "nodes"` the dataset's dense contacts are replaced by the 44
    FK-placed tactile nodes (`data.lerobot.with_node_contacts`) before anything else reads it.

    The last `data.val_episodes` episodes are held out (`heldout_dataset`); the normalizer (when
    not given) is fitted on the training episodes only.
    """
    ds = load_dataset(path)
    if cfg.data.saliency_source == "nodes":  # saliency from the 44 FK-placed tactile nodes
        ds = with_node_contacts(ds)
    h, w = ds.schema.image_size
    if (h, w) != (cfg.data.image_size, cfg.data.image_size):
        raise ValueError(
            f"dataset {path} has images of {h}x{w} px but config field data.image_size={cfg.data.image_size}"
        )
    if ds.schema.task != cfg.task:
        raise ValueError(f"dataset {path} holds task {ds.schema.task!r} but config field task={cfg.task!r}")
    n_train = ds.num_episodes - cfg.data.val_episodes
    if n_train < 1:
        raise ValueError(
            f"config field data.val_episodes={cfg.data.val_episodes} leaves no training "
            f"episode: dataset {path} has {ds.num_episodes}"
        )
    if normalizer is None:
        end = int(ds.episode_ends[n_train - 1])
        normalizer = fit_normalizer(
            {k: ds.data[k][:end] for k in DEFAULT_KEYS if k in ds.data},
            min_range={"proprio": cfg.data.proprio_min_range, "tactile": cfg.data.tactile_min_range},
        )
    dd = device_dataset(cfg, ds, np.arange(n_train))
    return ds, normalizer, dd


def device_dataset(cfg: TrainConfig, ds, episodes):
    """DeviceDataset of `episodes` of the host dataset `ds`, windowed by the policy's horizons."""
    pc = cfg.policy_config
    keys = DEVICE_KEYS + tuple(k for k in OPTIONAL_DEVICE_KEYS if k in ds.data)
    # ACT trains on every frame as the original (its L1 masks the padded chunk end); DP / BC-MLP
    # keep diffusion_policy's pad_after = n_action_steps - 1
    pad_after = pc.action_horizon - 1 if cfg.policy.head == "act" else None
    return make_device_dataset(
        ds,
        n_obs_steps=pc.obs_horizon,
        horizon=pc.action_horizon,
        n_action_steps=pc.n_action_steps,
        episodes=episodes,
        keys=keys,
        pad_after=pad_after,
    )


def heldout_dataset(cfg: TrainConfig, ds):
    """DeviceDataset of the held-out episodes (the last `data.val_episodes`), or None."""
    n = cfg.data.val_episodes
    if n == 0:
        return None
    return device_dataset(cfg, ds, np.arange(ds.num_episodes - n, ds.num_episodes))
