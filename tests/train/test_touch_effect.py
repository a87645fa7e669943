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
from rgbs_decision_testutil import write_decision_dataset
from rgbs_train_testutil import tiny_cfg, write_dataset

from rgbs_jax import train as T
from rgbs_jax.data.loader import gather_windows
from rgbs_jax.models.fusion import FUSIONS
from rgbs_jax.observation import window_saliency
from rgbs_jax.policy import Policy


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return str(write_dataset(tmp_path_factory.mktemp("touch") / "demos.zarr", image_size=40, episodes=2, length=12))


def _setup(tmp_path, dataset, fusion):
    """(cfg, normalizer, device dataset, freshly initialised variables, 16 window ids)."""
    cfg = tiny_cfg(
        tmp_path, dataset, "eval.num_inference_steps=2", fusion=fusion, image_size=40, name=f"touch_{fusion}"
    )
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
    return jax.device_get(fn(variables, dd, normalizer, ids, T.mean_action(dd, normalizer), jax.random.PRNGKey(3)))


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
    f = cfg.policy_config.fusion.feature_dim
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


@pytest.fixture(scope="module")
def decided(tmp_path_factory):
    """(cfg (BC-MLP + concat: deterministic, reads touch), normalizer, device dataset of the
    training episodes, variables, built episodes) on a dataset of hand-built touch-expert episodes
    (`rgbs_decision_testutil`: 1, 0 and 2 corrections; the last one held out)."""
    path, built = write_decision_dataset(tmp_path_factory.mktemp("decided") / "demos.zarr")
    cfg = tiny_cfg(
        tmp_path_factory.mktemp("decided_runs"),
        str(path),
        fusion="concat",
        head="bc_mlp",
        image_size=40,
        name="touch_dec",
    )
    assert cfg.data.val_episodes == 1
    _, normalizer, dd = T.load_data(cfg, str(path))
    assert "correction" in dd.data
    state, _ = T.init_train_state(cfg, Policy(cfg.policy_config), dd, normalizer, jax.random.PRNGKey(0))
    return cfg, normalizer, dd, T.variables_of(state.ema, state.extra), built


def test_hold_baseline_repeats_the_previous_action(decided):
    """ "hold_mae" is the MAE of repeating frame t - 1's action (t the current frame; the first
    frame's own action at an episode's start) over the window, by hand from the host arrays; the
    per-window outputs average to the scalars."""
    cfg, normalizer, dd, variables, _ = decided
    ids = np.asarray(T.open_loop_window_ids(dd, cfg.train.open_loop_windows, 0))  # the decision tests' size
    ids[0] = 0  # the first window: current frame 0 of episode 0 (pad_before = T_o - 1)
    m = _metrics(cfg, variables, dd, normalizer, jnp.asarray(ids))
    actions = np.asarray(dd.data["action"])
    ep = np.asarray(dd.window_episode)[ids]
    start = np.asarray(dd.episode_start)[ep]
    current = np.asarray(dd.window_start)[ids] + dd.n_obs_steps - 1
    assert current[0] == start[0] == 0
    prev = normalizer.normalize("action", actions[np.maximum(current - 1, start)])
    target = np.asarray(gather_windows(dd, jnp.asarray(ids), normalizer)["action"])
    np.testing.assert_allclose(float(m["hold_mae"]), np.mean(np.abs(np.asarray(prev)[:, None] - target)), rtol=1e-5)
    for k in ("mae", "mean_mae", "hold_mae"):
        np.testing.assert_allclose(np.mean(m[f"window_{k}"]), float(m[k]), rtol=1e-5)
    c = np.asarray(m["window_contact"])
    np.testing.assert_allclose(np.mean(np.asarray(m["window_effect"])[c]), float(m["touch_effect"]), rtol=1e-5)


def test_open_loop_on_decision_windows(decided):
    """With the touch expert's dataset, OpenLoop also logs the decision windows
    (`diagnostics.dd_decision_windows`): their counts, and (a deterministic head: a window's actions
    do not depend on the rest of the batch) their touch effect and action error equal those of the
    same windows evaluated on their own."""
    from rgbs_jax import diagnostics as D

    cfg, normalizer, dd, variables, built = decided
    sets = D.dd_decision_windows(dd, D.decision_spec("pick_place"))
    before = dd.n_action_steps
    assert sets["correct"].size and sets["accept"].size
    assert sets["correct"].size <= 1 * before and sets["accept"].size <= 2 * before  # 1 correction, 2 accepts
    open_loop = T.OpenLoop(cfg, dd, None, normalizer, T.make_mesh(None))
    # the same `make_open_loop_error(cfg)` as the other tests' (one program: every call has n windows)
    open_loop.fn = _COMPILED.setdefault(id(cfg), (cfg, T.make_open_loop_error(cfg)))[1]
    logged = open_loop(variables)
    n = cfg.train.open_loop_windows
    assert sets["correct"].size + sets["accept"].size <= n
    for name, ids in sets.items():
        assert logged[f"val/decision_{name}_windows_train"] == ids.size
        alone = _metrics(cfg, variables, dd, normalizer, jnp.asarray(np.resize(ids, n)))
        np.testing.assert_allclose(
            logged[f"val/touch_effect_decision_{name}_train"], float(alone["touch_effect"]), rtol=1e-5
        )
        np.testing.assert_allclose(logged[f"val/open_loop_mae_decision_{name}_train"], float(alone["mae"]), rtol=1e-5)
        np.testing.assert_allclose(
            logged[f"val/hold_action_mae_decision_{name}_train"], float(alone["hold_mae"]), rtol=1e-5
        )
    assert logged["val/touch_effect_decision_correct_train"] > 0
    assert "val/hold_action_mae_train" in logged and "val/touch_effect_train" in logged


@pytest.mark.slow  # compiles the open-loop error once more (~1 min on a loaded 2-core CPU)
def test_diagnostics_of_a_run_directory(tmp_path, decided):
    """`python -m rgbs_jax.diagnostics RUN_DIR` on a checkpoint of the decided dataset: the decision
    counts by split, and every decision window measured (the split's `dd_decision_windows`)."""
    import json

    from rgbs_train_testutil import make_checkpoint

    from rgbs_jax import diagnostics as D

    cfg, _, dd, _, built = decided
    run = make_checkpoint(cfg, cfg.data.dataset)
    out = tmp_path / "diag.json"
    assert D.main([run, "--windows", "8", "--batch", "8", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    train, held = res["splits"]["train"], res["splits"]["heldout"]
    assert train["decisions"] == {"correct": 1, "accept": 2, "forced_accept": 0}
    assert held["decisions"] == {"correct": 2, "accept": 1, "forced_accept": 0}
    sets = D.dd_decision_windows(dd, D.decision_spec("pick_place"))
    assert train["decision_correct"]["windows"] == sets["correct"].size
    assert train["decision_accept"]["windows"] == sets["accept"].size
    assert train["all"]["windows"] == 8 and res["before"] == dd.n_action_steps
    for r in (train["decision_correct"], held["decision_correct"]):
        assert r["touch_effect"] > 0 and r["mae"] > 0 and r["hold_mae"] >= 0
