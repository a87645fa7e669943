"""Tiny synthetic pick_place datasets and configs for the training tests (no simulation)."""

from __future__ import annotations

import numpy as np

from envs.robot import constants as rc
from rgbs_jax.config import load_config
from rgbs_jax.data.storage import DatasetSchema, DatasetWriter

NUM_CONTACTS = 12


def write_dataset(path, image_size: int = 48, episodes: int = 3, length: int = 14, seed: int = 0, cameras=None):
    """A pick_place-schema dataset of smooth random episodes whose contacts project into view.

    cameras: (K (C, 3, 3), R (C, 3, 3), t (C, 3)) of every episode (default: two synthetic
    cameras looking along +z from 1 m, into which the random contacts project)."""
    schema = DatasetSchema(
        task="pick_place",
        camera_names=tuple(rc.CAMERA_NAMES),
        image_size=(image_size, image_size),
        num_contacts=NUM_CONTACTS,
        tactile_node_names=tuple(rc.TACTILE_NODE_NAMES),
        init_state_dim=2,
    )
    rng = np.random.default_rng(seed)
    f = image_size * 1.2
    c = (image_size - 1) / 2
    K = np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]])
    with DatasetWriter(path, schema, {"collector": "test"}) as w:
        for e in range(episodes):
            T = length + e
            phase = np.linspace(0, 1, T)[:, None]
            proprio = (np.sin(phase * 3 + rng.normal(size=(1, 22))) * 0.5).astype(np.float32)
            pos = rng.uniform(-0.2, 0.2, (T, NUM_CONTACTS, 3)).astype(np.float32)
            mag = np.abs(rng.normal(size=(T, NUM_CONTACTS))).astype(np.float32)
            mask = rng.random((T, NUM_CONTACTS)) < 0.5
            steps = {
                "rgb": rng.integers(0, 256, (T, 2, image_size, image_size, 3), dtype=np.uint8),
                "proprio": proprio,
                "action": (proprio + 0.1 * phase).astype(np.float32),
                "tactile": np.abs(rng.normal(size=(T, 44))).astype(np.float32),
                "contact_pos": pos,
                "contact_force": np.zeros((T, NUM_CONTACTS, 3), np.float32),
                "contact_mag": mag * mask,
                "contact_mask": mask,
            }
            cams = (
                (np.stack([K, K]), np.stack([np.eye(3)] * 2), np.array([[0, 0, 1.0], [0.05, 0, 1.0]]))
                if cameras is None
                else tuple(np.asarray(x, np.float64) for x in cameras)
            )
            meta = {
                "K": cams[0],
                "R": cams[1],
                "t": cams[2],
                "seed": 100 + e,
                "init_state": rng.normal(size=(2,)),
                "task": "pick_place",
            }
            w.append_episode(steps, meta)
    return path


def robot_cameras(size: int):
    """(K, R, t) of the pick_place robot's cameras at size x size px (MuJoCo's, at the model's
    initial pose): a dataset written with them has its tactile nodes in view."""
    import mujoco

    from envs.tasks import get_task
    from rgbs_jax.saliency.camera import mujoco_camera_params
    from rgbs_jax.sim.model import load_model

    m = load_model(get_task("pick_place"))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in rc.CAMERA_NAMES]
    cams = mujoco_camera_params(d.cam_xpos[ids], d.cam_xmat[ids], m.cam_fovy[ids], width=size, height=size)
    return tuple(np.asarray(x) for x in cams)


def tiny_cfg(tmp_path, dataset, *extra_sets, head="dp", fusion="rgbs", image_size=48, name="t"):
    """The CPU preset shrunk further: 48 px, batch 4, 4 steps, width-16 ResNet; every head at
    `tiny_config`'s sizes and horizons whatever the preset's are (DP: U-Net (32, 64, 128), horizon
    8 / execute 4; ACT 8 / 4; BC-MLP hidden (64, 32), 1 / 1)."""
    dp = {
        "dp": ["policy.action_horizon=8", "policy.n_action_steps=4", "policy.head_config.down_dims=[32, 64, 128]"],
        "act": ["policy.action_horizon=8", "policy.n_action_steps=4"],
        "bc_mlp": ["policy.action_horizon=1", "policy.n_action_steps=1", "policy.head_config.hidden_dims=[64, 32]"],
    }[head]
    sets = [
        f"name={name}",
        f"runs_dir={tmp_path}",
        f"data.dataset={dataset}",
        f"data.image_size={image_size}",
        f"policy.head={head}",
        f"policy.fusion={fusion}",
        "train.steps=4",
        "train.batch_size=4",
        "train.log_every=1",
        "train.save_every=2",
        "optim.warmup_steps=0",
        *dp,
        *extra_sets,
    ]
    return load_config("cpu", None, sets)


def make_checkpoint(cfg, dataset, step: int = 1, seed: int = 0):
    """A run directory with one checkpoint of freshly initialised weights (PRNGKey(seed); no
    training step compiled): config.json, normalizer.json and checkpoints/<step>/."""
    import os

    import jax

    from rgbs_jax import checkpoint as ckpt
    from rgbs_jax import train as T
    from rgbs_jax.policy import Policy

    _, normalizer, dd = T.load_data(cfg, dataset)
    state, _ = T.init_train_state(cfg, Policy(cfg.policy_config), dd, normalizer, jax.random.PRNGKey(seed))
    os.makedirs(cfg.run_dir, exist_ok=True)
    ckpt.write_json_atomic(os.path.join(cfg.run_dir, "config.json"), cfg.to_dict())
    ckpt.write_json_atomic(os.path.join(cfg.run_dir, "normalizer.json"), normalizer.to_dict())
    ckpt.save(
        ckpt.manager(cfg.run_dir),
        step,
        state,
        T.variables_of(state.ema, state.extra),
        cfg.to_dict(),
        normalizer.to_dict(),
        loss=1.0,
    )
    return cfg.run_dir
