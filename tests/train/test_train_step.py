"""One training step, EMA / schedule against formulas, on-the-fly saliency wiring, 2 + 2 == 4
bit-for-bit resume, retention, and loading a step directory alone. One tiny config for the file,
so the policy is initialised and the step compiled once (train._build memoizes them)."""

import csv
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from rgbs_train_testutil import tiny_cfg, write_dataset

from rgbs_jax import checkpoint as ckpt
from rgbs_jax import train as T
from rgbs_jax.data import load_dataset
from rgbs_jax.data.loader import gather_windows
from rgbs_jax.saliency.camera import CameraParams
from rgbs_jax.saliency.contacts import saliency_from_contacts


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return str(write_dataset(tmp_path_factory.mktemp("ds") / "demos.zarr"))


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_one_step_ema_and_schedule(tmp_path, dataset):
    cfg = tiny_cfg(tmp_path, dataset, "train.steps=4")
    _, normalizer, dd = T.load_data(cfg, dataset)
    mesh = T.make_mesh()
    dd, normalizer = T.replicate(dd, mesh), T.replicate(normalizer, mesh)
    _, init_host, step_fn = T._build(cfg, dd, normalizer, mesh)
    # the build that train(cfg) uses (a run set of one run: its own state and step, memoized)
    assert T._build(cfg, dd, normalizer, mesh, [cfg.train.seed])[2] is step_fn
    s0 = T.replicate(init_host, mesh)
    p0 = _leaves(s0.params)
    s1, m1 = step_fn(s0, dd, normalizer)
    assert int(s1.step) == 1 and np.isfinite(float(m1["train/loss"]))
    p1 = _leaves(s1.params)
    assert any(not np.array_equal(a, b) for a, b in zip(p0, p1)), "a step must change the params"
    # EMA after the first update is the params (decay 0), then decay_1 = 1 - 2 ** -0.75.
    for e, p in zip(_leaves(s1.ema), p1):
        np.testing.assert_array_equal(e, p)
    s2, m2 = step_fn(s1, dd, normalizer)
    d1 = 1.0 - 2.0**-0.75
    assert float(m2["train/ema_decay"]) == pytest.approx(d1, rel=1e-6)
    for e, e1, p in zip(_leaves(s2.ema), p1, _leaves(s2.params)):
        np.testing.assert_allclose(e, d1 * e1 + (1 - d1) * p, rtol=1e-5, atol=1e-7)
    # Cosine schedule with no warmup: lr_k = lr (1 + cos(pi k / steps)) / 2.
    lr = cfg.optim.lr
    assert float(m1["train/lr"]) == pytest.approx(lr)
    assert float(m2["train/lr"]) == pytest.approx(lr * (1 + np.cos(np.pi / 4)) / 2, rel=1e-5)
    assert float(T.lr_schedule(cfg)(4)) == pytest.approx(0.0, abs=1e-12)


def test_frozen_weights_get_no_update(tmp_path, dataset):
    cfg = tiny_cfg(tmp_path, dataset)
    params = {"a": jnp.ones(3), "b": jnp.ones(2)}
    tx = T.make_optimizer(cfg, {"a": True, "b": False})
    st = tx.init(params)
    upd, _ = tx.update({"a": jnp.ones(3), "b": jnp.ones(2)}, st, params)
    assert np.all(np.asarray(upd["b"]) == 0) and np.all(np.asarray(upd["a"]) != 0)


def test_adam_weight_decay_is_l2_on_gradient(tmp_path, dataset):
    # torch.optim.Adam(weight_decay=wd): g <- g + wd * p, then Adam; first step of Adam is -lr * sign.
    cfg = tiny_cfg(tmp_path, dataset, "optim.weight_decay=0.5", "optim.lr=0.1")
    p = {"w": jnp.array([1.0, -2.0])}
    tx = T.make_optimizer(cfg, {"w": True})
    g = {"w": jnp.array([-0.4, 0.0])}  # g + 0.5 p = [0.1, -1.0]
    upd, _ = tx.update(g, tx.init(p), p)
    np.testing.assert_allclose(np.asarray(upd["w"]), [-0.1, 0.1], rtol=1e-4)


def test_saliency_rendered_from_stored_contacts(tmp_path, dataset):
    """The training batch's saliency is saliency_from_contacts on the window's own frames and its
    episode's cameras (read here from the host arrays), centre-cropped like the RGB."""
    cfg = tiny_cfg(tmp_path, dataset, "saliency.mode=binary")
    ds = load_dataset(dataset)
    _, normalizer, dd = T.load_data(cfg, dataset)
    ids = jnp.array([0, dd.num_windows - 1, 5])
    raw = gather_windows(dd, ids, normalizer)
    batch = T.batch_from_windows(raw, cfg, jax.random.PRNGKey(0), train=False)
    H = cfg.data.image_size
    h = cfg.data.policy_image_size
    o = (H - h) // 2
    ep = np.asarray(raw["episode"])
    frames = np.clip(
        np.asarray(dd.window_start)[np.asarray(ids)][:, None] + np.arange(cfg.policy_config.obs_horizon),
        ds.episode_starts[ep][:, None],
        ds.episode_ends[ep][:, None] - 1,
    )
    for b in range(3):
        cams = CameraParams(*(jnp.asarray(ds.episodes[k][ep[b]], jnp.float32) for k in ("K", "R", "t")))
        for t in range(frames.shape[1]):
            f = frames[b, t]
            ref = saliency_from_contacts(
                ds.data["contact_pos"][f],
                ds.data["contact_mag"][f],
                cams,
                cfg.saliency,
                image_size=H,
                active=ds.data["contact_mask"][f],
            )
            np.testing.assert_allclose(
                np.asarray(batch["obs"]["saliency"][b, t]), np.asarray(ref)[:, o : o + h, o : o + h], atol=1e-6
            )
            rgb = ds.data["rgb"][f].astype(np.float32) / 255
            np.testing.assert_allclose(np.asarray(batch["obs"]["rgb"][b, t]), rgb[:, o : o + h, o : o + h], atol=1e-6)
    assert float(jnp.max(batch["obs"]["saliency"])) > 0.5, "the synthetic contacts must be visible"


def test_erase_blacks_training_rgb_only(tmp_path, dataset):
    """data.erase_prob=1: every training image gets one black square of erase_fraction x side
    (shared by the T_o frames; the crop then moves it), the saliency is the un-erased one, and the
    evaluation batch is not erased."""
    cfg = tiny_cfg(tmp_path, dataset, "data.erase_prob=1.0", "data.erase_fraction=0.25", 'data.augment="none"')
    plain = tiny_cfg(tmp_path, dataset, 'data.augment="none"')
    _, normalizer, dd = T.load_data(cfg, dataset)
    raw = gather_windows(dd, jnp.arange(4), normalizer)
    key = jax.random.PRNGKey(3)
    erased = T.batch_from_windows(raw, cfg, key, train=True)["obs"]
    clean = T.batch_from_windows(raw, plain, key, train=True)["obs"]
    np.testing.assert_array_equal(np.asarray(erased["saliency"]), np.asarray(clean["saliency"]))
    rgb, ref = np.asarray(erased["rgb"]), np.asarray(clean["rgb"])
    side = round(0.25 * cfg.data.image_size)
    changed = np.any(rgb != ref, axis=-1)  # (B, T, C, H, W)
    assert np.all(rgb[changed] == 0), "erasing only ever writes black"
    black = np.all(rgb == 0, axis=-1) & ~np.all(ref == 0, axis=-1)
    for b in range(rgb.shape[0]):
        for c in range(rgb.shape[2]):
            np.testing.assert_array_equal(black[b, 0, c], black[b, 1, c])
            ys, xs = np.nonzero(np.all(rgb[b, :, c] == 0, axis=(0, -1)))
            assert ys.max() - ys.min() + 1 == side and xs.max() - xs.min() + 1 == side
    evaluated = T.batch_from_windows(raw, cfg, key, train=False)["obs"]
    np.testing.assert_array_equal(
        np.asarray(evaluated["rgb"]), np.asarray(T.batch_from_windows(raw, plain, key, train=False)["obs"]["rgb"])
    )


def _losses(run_dir):
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        return [(int(r["step"]), r["train/loss"]) for r in csv.DictReader(f)]


def test_resume_2_plus_2_equals_4_bit_for_bit(tmp_path, dataset):
    cfg = tiny_cfg(tmp_path, dataset, name="split")
    a = T.train(cfg, stop_after=2, run_eval=False, export=False, progress=False)
    assert a["step"] == 2 and ckpt.latest_step(cfg.run_dir) == 2
    b = T.train(cfg, run_eval=False, export=False, progress=False)  # automatic resume
    assert b["step"] == 4
    ref_cfg = tiny_cfg(tmp_path, dataset, name="whole")
    T.train(ref_cfg, run_eval=False, export=False, progress=False)
    split, whole = ckpt.load_policy(cfg.run_dir), ckpt.load_policy(ref_cfg.run_dir)
    assert split.step == whole.step == 4
    for x, y in zip(_leaves(split.variables), _leaves(whole.variables)):
        np.testing.assert_array_equal(x, y)
    # the CSV holds each step once, with the same losses
    assert _losses(cfg.run_dir) == _losses(ref_cfg.run_dir)
    assert [s for s, _ in _losses(cfg.run_dir)] == [1, 2, 3, 4]


def test_retention_keeps_last_k_and_best_and_step_dir_loads_alone(tmp_path, dataset):
    cfg = tiny_cfg(tmp_path, dataset, "train.steps=6", "train.save_every=1", "train.keep=2", name="keep")
    T.train(cfg, run_eval=False, export=False, progress=False)
    kept = sorted(int(p) for p in os.listdir(os.path.join(cfg.run_dir, "checkpoints")) if p.isdigit())
    metas = {s: ckpt.read_meta(os.path.join(cfg.run_dir, "checkpoints", str(s)))["loss"] for s in kept}
    best = ckpt.best_step(cfg.run_dir)
    assert set(kept) == {5, 6} | {best} and len(kept) <= 3
    assert metas[best] == min(metas.values())
    # a copied step directory is loadable on its own
    copy = tmp_path / "copied_step"
    shutil.copytree(os.path.join(cfg.run_dir, "checkpoints", "6"), copy)
    lp = ckpt.load_policy(copy)
    ref = ckpt.load_policy(cfg.run_dir)
    assert lp.step == 6 and lp.config.to_dict() == cfg.to_dict()
    for x, y in zip(_leaves(lp.variables), _leaves(ref.variables)):
        np.testing.assert_array_equal(x, y)
    assert lp.normalizer.to_dict() == ref.normalizer.to_dict()
    assert ckpt.load_policy(cfg.run_dir, which="best").step == best
    with pytest.raises(FileNotFoundError, match="step 3"):
        ckpt.load_policy(cfg.run_dir, step=3)


def test_run_dir_with_other_config_is_refused(tmp_path, dataset):
    cfg = tiny_cfg(tmp_path, dataset, name="other")
    os.makedirs(cfg.run_dir)
    changed = tiny_cfg(tmp_path, dataset, "optim.lr=0.5", name="other")
    ckpt.write_json_atomic(os.path.join(cfg.run_dir, "config.json"), cfg.to_dict())
    with pytest.raises(ValueError, match=r"optim\.lr"):
        T.train(changed, run_eval=False, export=False, progress=False)
