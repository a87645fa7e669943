"""The open-loop touch effect: how much a policy's actions depend on its touch input.

`make_open_loop_error`'s "touch_effect" is the mean |a - a_without_touch| on windows with a
contact. Checked against what must hold whatever the implementation: an RGB-S policy at
initialization computes the RGB network's function (its saliency weights are zero), so the effect
is exactly 0; with nonzero saliency weights it is not; removing touch leaves all-zero saliency maps
and the tactile vector of zero readings; vision-only reports none.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from rgbs_train_testutil import tiny_cfg, write_dataset

from rgbs_jax import train as T
from rgbs_jax.data.loader import gather_windows
from rgbs_jax.models.fusion import FUSIONS
from rgbs_jax.observation import window_saliency
from rgbs_jax.policy import Policy


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return str(write_dataset(tmp_path_factory.mktemp("touch") / "demos.zarr", image_size=40,
                             episodes=2, length=12))


def _setup(tmp_path, dataset, fusion):
    """(cfg, normalizer, device dataset, freshly initialised variables, 16 window ids)."""
    cfg = tiny_cfg(tmp_path, dataset, "eval.num_inference_steps=2", fusion=fusion, image_size=40,
                   name=f"touch_{fusion}")
    _, normalizer, dd = T.load_data(cfg, dataset)
    state, _ = T.init_train_state(cfg, Policy(cfg.policy_config), dd, normalizer, jax.random.PRNGKey(0))
    variables = T.variables_of(state.ema, state.extra)
    ids = jnp.asarray(T.open_loop_window_ids(dd, 16, 0))
    return cfg, normalizer, dd, variables, ids


@pytest.fixture(scope="module")
def rgbs(tmp_path_factory, dataset):
    return _setup(tmp_path_factory.mktemp("rgbs"), dataset, "rgbs")


_COMPILED = {}  # one jitted open-loop error per config: the tests call it many times


def _metrics(cfg, variables, dd, normalizer, ids):
    fn = _COMPILED.setdefault(id(cfg), (cfg, T.make_open_loop_error(cfg)))[1]
    return jax.device_get(fn(variables, dd, normalizer, ids, T.mean_action(dd, normalizer),
                             jax.random.PRNGKey(3)))


def _with_saliency_weights(variables, seed=1):
    """The variables with the stem's saliency input slice (input channel 3 of the 4-channel
    conv1 kernel) set to random values."""
    found = []

    def fill(path, x):
        name = jax.tree_util.keystr(path)
        if "conv1" in name and name.endswith("['kernel']") and x.ndim == 4 and x.shape[2] == 4:
            found.append(name)
            noise = 0.5 * jax.random.normal(jax.random.PRNGKey(seed), x[:, :, 3].shape, x.dtype)
            return x.at[:, :, 3].set(noise)
        return x

    out = jax.tree_util.tree_map_with_path(fill, variables)
    assert found, "no 4-channel stem kernel in the RGB-S policy"
    return out


def test_rgbs_touch_effect_is_zero_at_init_and_not_with_saliency_weights(rgbs):
    cfg, normalizer, dd, variables, ids = rgbs
    m = _metrics(cfg, variables, dd, normalizer, ids)
    assert int(m["contact_windows"]) > 0
    assert float(m["touch_effect"]) == 0.0  # zero-init saliency channel: the RGB network's function
    m2 = _metrics(cfg, _with_saliency_weights(variables), dd, normalizer, ids)
    assert float(m2["touch_effect"]) > 1e-3, m2
    assert int(m2["contact_windows"]) == int(m["contact_windows"])
    # the open-loop error itself is that of the same (touch-using) variables
    assert float(m2["mae"]) != float(m["mae"])


def test_remove_touch_reads_as_no_contact(rgbs):
    cfg, normalizer, dd, _, ids = rgbs
    raw = gather_windows(dd, ids, normalizer)
    assert bool(jnp.any(raw["obs"]["contact_mask"]))
    assert float(jnp.max(window_saliency(raw["obs"], raw["camera"], cfg.saliency, cfg.data.image_size))) > 0
    bare = T.remove_touch(raw, normalizer)
    sal = window_saliency(bare["obs"], bare["camera"], cfg.saliency, cfg.data.image_size)
    assert float(jnp.max(jnp.abs(sal))) == 0.0
    expected = normalizer.normalize("tactile", jnp.zeros_like(raw["obs"]["tactile"]))
    np.testing.assert_array_equal(np.asarray(bare["obs"]["tactile"]), np.asarray(expected))
    # everything else is untouched
    for k in ("rgb", "proprio", "contact_pos"):
        np.testing.assert_array_equal(np.asarray(bare["obs"][k]), np.asarray(raw["obs"][k]))
    np.testing.assert_array_equal(np.asarray(bare["action"]), np.asarray(raw["action"]))


def test_which_fusions_read_touch(tmp_path, dataset):
    assert not T.reads_touch("vision")
    assert all(T.reads_touch(f) for f in FUSIONS if f != "vision")
    cfg, normalizer, dd, variables, ids = _setup(tmp_path, dataset, "vision")
    assert "touch_effect" not in _metrics(cfg, variables, dd, normalizer, ids)
    # concat reads the tactile vector from its first step: a random init already depends on it
    cfg, normalizer, dd, variables, ids = _setup(tmp_path, dataset, "concat")
    assert float(_metrics(cfg, variables, dd, normalizer, ids)["touch_effect"]) > 0


def _with_out_bias(variables, value, units):
    """The variables with the bias of the visual encoder's output Linear (`ImageEncoder.out`) set to
    `value` for the first `units` units."""
    found = []

    def fill(path, x):
        name = jax.tree_util.keystr(path)
        if "visual_encoder" in name and name.endswith("['out']['bias']"):
            found.append(name)
            return x.at[:units].set(value)
        return x

    out = jax.tree_util.tree_map_with_path(fill, variables)
    assert found, "no visual encoder output bias"
    return out


def test_alive_units_count_the_encoder_units_a_bias_kills(rgbs):
    """A unit whose bias is -1e6 is 0 after the ReLU for every image (dead); +1e6 makes it positive
    for every image. The count follows exactly, and a policy with every unit dead is blind: its
    actions no longer depend on the saliency maps even with nonzero saliency weights."""
    cfg, normalizer, dd, variables, ids = rgbs
    f = cfg.policy.fusion_config.get("feature_dim", 16)
    m = _metrics(cfg, variables, dd, normalizer, ids)
    units = int(m["units"])
    assert units == f  # one encoder shared by the cameras
    assert 0 <= int(m["alive_units"]) <= units
    alive = _with_out_bias(variables, 1e6, units)
    assert int(_metrics(cfg, alive, dd, normalizer, ids)["alive_units"]) == units
    for k in (1, units // 2, units):
        dead = _with_out_bias(alive, -1e6, k)
        assert int(_metrics(cfg, dead, dd, normalizer, ids)["alive_units"]) == units - k
    blind = _with_out_bias(_with_saliency_weights(variables), -1e6, units)
    mb = _metrics(cfg, blind, dd, normalizer, ids)
    assert int(mb["alive_units"]) == 0
    assert float(mb["touch_effect"]) == 0.0


def test_touch_effect_on_correction_windows(tmp_path, dataset):
    """With a per-frame "correction" array in the dataset, "touch_effect_correction" is the touch
    effect over the open-loop windows whose current frame is a correction frame: with a
    deterministic head (BC-MLP: a window's actions do not depend on the rest of the batch) it is
    the touch effect of those windows evaluated on their own. Without the array nothing is
    computed, and the trainer logs it only where the dataset has it."""
    from rgbs_jax.data import load_dataset
    cfg = tiny_cfg(tmp_path, dataset, fusion="concat", head="bc_mlp", image_size=40, name="touch_corr")
    ds, normalizer, dd = T.load_data(cfg, dataset)
    assert "correction" not in dd.data
    state, _ = T.init_train_state(cfg, Policy(cfg.policy_config), dd, normalizer, jax.random.PRNGKey(0))
    variables = T.variables_of(state.ema, state.extra)
    ids = np.asarray(T.open_loop_window_ids(dd, 16, 0))
    fn = T.make_open_loop_error(cfg)
    mean, key = T.mean_action(dd, normalizer), jax.random.PRNGKey(3)

    def metrics(d, window_ids):
        return jax.device_get(fn(variables, d, normalizer, jnp.asarray(window_ids), mean, key))

    base = metrics(dd, ids)
    assert "touch_effect_correction" not in base and "correction_windows" not in base
    assert int(base["contact_windows"]) == len(ids)  # every window has a contact: touch_effect averages all
    # the current frame of each window (the last observed one), by hand from the index tables
    ep = np.asarray(dd.window_episode)[ids]
    current = np.asarray(dd.episode_start)[ep] + np.asarray(dd.window_start)[ids] + dd.n_obs_steps - 1
    chosen = ids[::2]
    flags = np.zeros(ds.episode_ends[-1], np.uint8)
    flags[current[::2]] = 1
    host = load_dataset(dataset)
    host.data["correction"] = flags
    corrected = T._device_dataset(cfg, host, np.arange(ds.num_episodes - cfg.data.val_episodes))
    m = metrics(corrected, ids)
    alone = metrics(corrected, np.resize(chosen, len(ids)))  # each chosen window twice: same mean, same program
    assert int(m["correction_windows"]) == len(chosen) and int(alone["correction_windows"]) == len(ids)
    np.testing.assert_allclose(float(m["touch_effect_correction"]), float(alone["touch_effect"]), rtol=1e-5)
    np.testing.assert_allclose(float(alone["touch_effect_correction"]), float(alone["touch_effect"]), rtol=1e-6)
    assert float(m["touch_effect_correction"]) > 0
    assert float(m["touch_effect_correction"]) != pytest.approx(float(m["touch_effect"]))  # a subset's mean
    np.testing.assert_allclose(float(m["touch_effect"]), float(base["touch_effect"]), rtol=1e-6)  # unchanged
    logged = T.OpenLoop(cfg, corrected, None, normalizer, T.make_mesh(None))(variables)
    assert 0 < logged["val/correction_windows_train"] < cfg.train.open_loop_windows
    assert logged["val/touch_effect_correction_train"] > 0 and "val/touch_effect_train" in logged
