"""Several seeds in one program (`train.seed_states`, `make_seeds_step`): each seed of the stacked
state follows exactly the run that seed would make on its own (same batches, same updates, up to
float rounding of the batched convolutions), and `unstack_state` gives back one run's state."""

import jax
import numpy as np
import pytest
from rgbs_train_testutil import tiny_cfg, write_dataset

from rgbs_jax import train as T
from rgbs_jax.policy import Policy


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return str(write_dataset(tmp_path_factory.mktemp("ds") / "demos.zarr"))


def test_seed_axis_matches_separate_runs(tmp_path, dataset):
    cfg = tiny_cfg(tmp_path, dataset, "train.steps=3")
    _, normalizer, dd = T.load_data(cfg, dataset)
    policy = Policy(cfg.policy_config)
    seeds = [3, 7]
    stacked, tx = T.seed_states(cfg, policy, dd, normalizer, seeds)
    assert jax.tree_util.tree_leaves(stacked.params)[0].shape[0] == 2
    step = T.make_train_step(cfg, policy, tx)
    seeds_step = jax.jit(T.make_seeds_step(step))
    one_step = jax.jit(step)
    singles = [T.init_train_state(cfg, policy, dd, normalizer, jax.random.PRNGKey(s))[0] for s in seeds]
    for i, s in enumerate(singles):   # the stacked initial state is each seed's own
        for a, b in zip(jax.tree_util.tree_leaves(T.unstack_state(stacked, i)), jax.tree_util.tree_leaves(s)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    rows = []
    for _ in range(3):
        stacked, m = seeds_step(stacked, dd, normalizer)
        outs = [one_step(s, dd, normalizer) for s in singles]
        singles = [o[0] for o in outs]
        rows.append({k: (np.asarray(m[k]), [float(o[1][k]) for o in outs])
                     for k in ("train/loss", "train/grad_norm")})
    # Each seed's loss and gradient norm equal its own run's: the same batch, noise and weights
    # (parameters themselves are not compared: Adam moves a weight with a near-zero gradient by
    # +-lr on the sign of float rounding noise, whatever the batch).
    for row in rows:
        for k, (vm, sep) in row.items():
            np.testing.assert_allclose(vm, sep, rtol=2e-4, err_msg=k)
    assert not np.allclose(*rows[-1]["train/loss"][1])   # the seeds differ
    for i, s in enumerate(singles):
        assert int(T.unstack_state(stacked, i).step) == int(s.step) == 3
        np.testing.assert_array_equal(np.asarray(T.unstack_state(stacked, i).rng), np.asarray(s.rng))


def test_seed_states_refuses_repeated_seeds(tmp_path, dataset):
    cfg = tiny_cfg(tmp_path, dataset)
    _, normalizer, dd = T.load_data(cfg, dataset)
    with pytest.raises(ValueError, match="distinct"):
        T.seed_states(cfg, Policy(cfg.policy_config), dd, normalizer, [1, 1])
