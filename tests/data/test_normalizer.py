"""Min-max normalizer: reference formula, constant columns, non-finite refusal, serialisation."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from rgbs_data_testutil import make_episode, tiny_schema

from rgbs_jax.data.normalizer import Normalizer, fit_normalizer, load_normalizer, save_normalizer
from rgbs_jax.data.storage import DatasetWriter, load_dataset


def _data(seed=0):
    rng = np.random.default_rng(seed)
    action = rng.uniform(-3.0, 5.0, size=(50, 22)).astype(np.float32)
    action[:, 4] = 0.75  # constant column
    action[:, 9] = -2.0 + rng.uniform(0, 1e-6, size=50).astype(np.float32)  # below range_eps
    proprio = rng.normal(size=(50, 22)).astype(np.float32) * 10
    tactile = rng.exponential(size=(50, 44)).astype(np.float32)
    tactile[:, 0] = 0.0  # a node that never touches
    return {"action": action, "proprio": proprio, "tactile": tactile}


def test_matches_reference_and_constant_columns_round_trip_exactly():
    data = _data()
    norm = fit_normalizer(data)
    for key, x in data.items():
        lo, hi = x.min(0).astype(np.float64), x.max(0).astype(np.float64)
        const = hi - lo < 1e-4
        ref = np.where(const, x - lo, (x - lo) / np.where(const, 1, hi - lo) * 2 - 1)  # independent formula
        y = np.asarray(norm.normalize(key, jnp.asarray(x)))
        np.testing.assert_allclose(y, ref, atol=2e-6, err_msg=key)
        np.testing.assert_allclose(y[:, ~const].min(0), -1, atol=1e-6)
        np.testing.assert_allclose(y[:, ~const].max(0), 1, atol=1e-6)
        back = np.asarray(norm.unnormalize(key, jnp.asarray(y)))
        np.testing.assert_allclose(back, x, rtol=1e-5, atol=1e-5 * np.abs(x).max())
    a = data["action"]
    y = np.asarray(norm.normalize("action", jnp.asarray(a)))
    assert (y[:, 4] == 0).all()  # constant column -> exactly 0
    assert (np.asarray(norm.unnormalize("action", jnp.zeros((3, 22))))[:, 4] == np.float32(0.75)).all()
    assert (np.asarray(norm.unnormalize("action", jnp.asarray(y)))[:, 4] == np.float32(0.75)).all()
    assert (np.asarray(norm.normalize("tactile", jnp.asarray(data["tactile"])))[:, 0] == 0).all()


def test_jit_and_pytree():
    data = _data(1)
    norm = fit_normalizer(data, keys=("action",))
    x = jnp.asarray(data["action"][:7])
    f = jax.jit(lambda n, v: n.unnormalize("action", n.normalize("action", v)))
    np.testing.assert_allclose(f(norm, x), x, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(
        jax.jit(lambda n, v: n.normalize("action", v))(norm, x), norm.normalize("action", x), atol=1e-6
    )
    leaves = jax.tree_util.tree_leaves(norm)
    assert len(leaves) == 4 and all(leaf.shape == (22,) for leaf in leaves)


def test_dict_round_trip_is_exact_and_json():
    norm = fit_normalizer(_data(2))
    d = json.loads(json.dumps(norm.to_dict()))
    back = Normalizer.from_dict(d)
    assert back.range_eps == norm.range_eps and back.keys == norm.keys
    for key in norm.keys:
        for stat in ("min", "max", "scale", "offset"):
            np.testing.assert_array_equal(back.stats[key][stat], norm.stats[key][stat])
    with pytest.raises(ValueError, match="format"):
        Normalizer.from_dict({"format": "something", "version": 1})


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_refused_naming_key_and_dimension(bad):
    data = _data(3)
    data["tactile"][7, 3] = bad
    with pytest.raises(ValueError, match=r"'tactile' dimension 3 has non-finite value .* \(frame 7\)"):
        fit_normalizer(data)


def test_bad_arguments():
    norm = fit_normalizer(_data(), keys=("action",))
    with pytest.raises(KeyError, match="no key 'proprio'"):
        norm.normalize("proprio", jnp.zeros(22))
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 22\)"):
        norm.normalize("action", jnp.zeros(21))
    with pytest.raises(ValueError, match="no key 'velocity'"):
        fit_normalizer(_data(), keys=("velocity",))
    with pytest.raises(ValueError, match="non-empty float array"):
        fit_normalizer({"action": np.zeros((0, 22), np.float32)}, keys=("action",))


def test_stored_with_dataset_and_refused_when_stale(tmp_path):
    path = tmp_path / "ds.zarr"
    with DatasetWriter(path, tiny_schema()) as w:
        for s in range(2):
            w.append_episode(*make_episode(s, 5))
    norm = fit_normalizer(load_dataset(path))
    save_normalizer(path, norm)
    back = load_normalizer(path)
    for key in ("proprio", "action", "tactile"):
        np.testing.assert_array_equal(back.stats[key]["offset"], norm.stats[key]["offset"])
    ds = load_dataset(path)
    np.testing.assert_array_equal(back.stats["action"]["max"], ds.data["action"].max(0))
    with DatasetWriter(path, tiny_schema()) as w:
        w.append_episode(*make_episode(9, 4))
    with pytest.raises(ValueError, match="fitted on 2 episodes / 10 frames .* now has 3 / 14: refit"):
        load_normalizer(path)


def test_min_range_widens_narrow_observation_columns():
    data = _data()
    data["proprio"][:, 3] = 0.1 + np.linspace(0, 6e-4, 50, dtype=np.float32)  # a joint that hardly moves
    plain = fit_normalizer(data)
    norm = fit_normalizer(data, min_range={"proprio": 0.2, "tactile": 1.0})
    # A 0.02 rad deviation of that joint: ~67 normalized units plainly, 0.2 with the floor.
    x = np.asarray(data["proprio"][:1]).copy()
    x[0, 3] = 0.1 + 3e-4 + 0.02
    assert float(plain.normalize("proprio", x)[0, 3]) > 60
    np.testing.assert_allclose(float(norm.normalize("proprio", x)[0, 3]), 0.2, atol=1e-3)
    # Wide columns, the centre of narrow ones and the un-floored key are unchanged.
    wide = np.ptp(data["proprio"], axis=0) >= 0.2
    np.testing.assert_allclose(
        np.asarray(norm.stats["proprio"]["scale"])[wide], np.asarray(plain.stats["proprio"]["scale"])[wide]
    )
    np.testing.assert_allclose(
        float(np.asarray(norm.normalize("proprio", data["proprio"]))[:, 3].mean()), 0.0, atol=1e-4
    )
    for k in ("scale", "offset"):
        np.testing.assert_array_equal(np.asarray(norm.stats["action"][k]), np.asarray(plain.stats["action"][k]))
    # The never-touching tactile node: range 1 N around 0, so 0.5 N reads as 1.
    assert float(norm.normalize("tactile", np.full((1, 44), 0.5, np.float32))[0, 0]) == pytest.approx(1.0)
    # The widened stats survive serialisation.
    back = Normalizer.from_dict(json.loads(json.dumps(norm.to_dict())))
    np.testing.assert_allclose(np.asarray(back.normalize("proprio", x)), np.asarray(norm.normalize("proprio", x)))
    with pytest.raises(ValueError, match="min_range"):
        fit_normalizer(data, min_range={"proprio": -1.0})
    with pytest.raises(ValueError, match="min_range"):
        fit_normalizer(data, min_range={"contacts": 1.0})
