"""Disk -> device batch -> saliency (the saliency package's renderer) -> augmentation, end to end.

A contact at a known world point must light the pixel that an independent NumPy projection
(OpenCV model, x_cam = R x + t, [u, v, 1] ~ K x_cam) gives, under the RGB pixel marked there,
before and after augmentation.
"""

import jax
import jax.numpy as jnp
import numpy as np
from rgbs_data_testutil import make_episode, tiny_schema

from rgbs_jax.data.augment import AugmentConfig, augment_images
from rgbs_jax.data.loader import gather_windows, make_device_dataset
from rgbs_jax.data.storage import DatasetSchema, DatasetWriter, load_dataset
from rgbs_jax.saliency.camera import CameraParams
from rgbs_jax.saliency.config import SaliencyConfig
from rgbs_jax.saliency.contacts import saliency_from_contacts

S = 32  # image side


def _schema():
    base = tiny_schema()
    return DatasetSchema(
        task=base.task,
        camera_names=base.camera_names,
        image_size=(S, S),
        num_contacts=4,
        tactile_node_names=base.tactile_node_names,
        init_state_dim=base.init_state_dim,
    )


def _project(K, R, t, x):
    uvw = K @ (R @ x + t)
    return uvw[:2] / uvw[2]


def test_contacts_render_under_marked_pixels_through_augmentation(tmp_path):
    schema = _schema()
    rng = np.random.default_rng(0)
    path = tmp_path / "ds.zarr"
    K = np.array([[30.0, 0, (S - 1) / 2], [0, 30.0, (S - 1) / 2], [0, 0, 1]])
    R = np.stack([np.eye(3), np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])])  # second camera looks along +x
    t = np.array([[0.0, 0, 1.0], [0.0, 0, 1.0]])
    with DatasetWriter(path, schema) as w:
        for seed in range(2):
            steps, meta = make_episode(seed, 12, schema)
            T = 12
            # one active contact per step, in front of both cameras; the other slots are inactive
            pts = np.stack([rng.uniform(-0.25, 0.25, T), rng.uniform(-0.25, 0.25, T), rng.uniform(-0.25, 0.25, T)], -1)
            steps["contact_pos"][:, 0] = pts
            steps["contact_mag"][:] = 0.0
            steps["contact_mag"][:, 0] = 2.0
            steps["contact_mask"][:] = False
            steps["contact_mask"][:, 0] = True
            steps["rgb"] = np.minimum(steps["rgb"], 200)
            for step in range(T):
                for c in range(2):
                    u, v = np.round(_project(K, R[c], t[c], pts[step])).astype(int)
                    steps["rgb"][step, c, v, u] = 255  # marker under the contact
            meta.update(K=np.stack([K, K]), R=R, t=t)
            w.append_episode(steps, meta)
    ds = load_dataset(path)
    dd = make_device_dataset(ds, n_obs_steps=2, horizon=4, n_action_steps=2)
    batch = gather_windows(dd, jnp.arange(dd.num_windows))
    cfg = SaliencyConfig()
    cams = CameraParams(batch["camera"]["K"], batch["camera"]["R"], batch["camera"]["t"])

    def render(pos, mag, mask, cam):  # one world, one obs step -> (C, S, S)
        return saliency_from_contacts(pos, mag, cam, cfg, image_size=S, active=mask)

    obs = batch["obs"]
    per_step = jax.vmap(render, in_axes=(0, 0, 0, None))
    sal = jax.jit(jax.vmap(per_step))(obs["contact_pos"], obs["contact_mag"], obs["contact_mask"], cams)
    assert sal.shape == (dd.num_windows, 2, 2, S, S)  # (B, T_o, C, H, W)
    for rgb, s in [(obs["rgb"], sal)] + [
        augment_images(
            jax.random.PRNGKey(k), obs["rgb"], sal, AugmentConfig(kind=kind, crop_ratio=0.9), True, shared_axes=(1,)
        )
        for k, kind in enumerate(["crop", "shift"])
    ]:
        peak = np.asarray(s).reshape(*s.shape[:3], -1).argmax(-1)
        marked = np.asarray(rgb).min(-1) >= 1.0  # the 255 markers (float 1.0)
        mark_idx = marked.reshape(*marked.shape[:3], -1).argmax(-1)
        assert marked.reshape(*marked.shape[:3], -1).sum(-1).min() == 1
        np.testing.assert_array_equal(peak, mark_idx)
