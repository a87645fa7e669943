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


def _cfg(tmp_path, dataset):
    """One config for both tests, so that the compiled step of the seeds (`train._build` with seeds,
    memoized per process) is built once."""
    return tiny_cfg(tmp_path, dataset, "train.steps=6", "train.save_every=2", "train.keep=5", name="s")


def test_seed_axis_matches_separate_runs(tmp_path, dataset):
    cfg = _cfg(tmp_path, dataset)
    _, normalizer, dd = T.load_data(cfg, dataset)
    mesh = T.make_mesh(None)
    dd, normalizer = T.replicate(dd, mesh), T.replicate(normalizer, mesh)
    seeds = [3, 7]
    policy, stacked, seeds_step = T._build(T.seed_configs(cfg, seeds)[0], dd, normalizer, mesh, seeds)
    stacked = T.replicate(stacked, mesh)
    assert jax.tree_util.tree_leaves(stacked.params)[0].shape[0] == 2
    _, tx = T.init_train_state(cfg, policy, dd, normalizer, jax.random.PRNGKey(0))
    one_step = jax.jit(T.make_train_step(cfg, policy, tx))
    singles = [T.init_train_state(cfg, policy, dd, normalizer, jax.random.PRNGKey(s))[0] for s in seeds]
    for i, s in enumerate(singles):  # the stacked initial state is each seed's own
        for a, b in zip(jax.tree_util.tree_leaves(T.unstack_state(stacked, i)), jax.tree_util.tree_leaves(s)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    rows = []
    for _ in range(3):
        stacked, m = seeds_step(stacked, dd, normalizer)
        outs = [one_step(s, dd, normalizer) for s in singles]
        singles = [o[0] for o in outs]
        rows.append({k: (np.asarray(m[k]), [float(o[1][k]) for o in outs]) for k in ("train/loss", "train/grad_norm")})
    # Each seed's loss and gradient norm equal its own run's: the same batch, noise and weights
    # (parameters themselves are not compared: Adam moves a weight with a near-zero gradient by
    # +-lr on the sign of float rounding noise, whatever the batch).
    for row in rows:
        for k, (vm, sep) in row.items():
            np.testing.assert_allclose(vm, sep, rtol=2e-4, err_msg=k)
    assert not np.allclose(*rows[-1]["train/loss"][1])  # the seeds differ
    for i, s in enumerate(singles):
        assert int(T.unstack_state(stacked, i).step) == int(s.step) == 3
        np.testing.assert_array_equal(np.asarray(T.unstack_state(stacked, i).rng), np.asarray(s.rng))


def test_seed_states_refuses_repeated_seeds(tmp_path, dataset):
    cfg = tiny_cfg(tmp_path, dataset)
    _, normalizer, dd = T.load_data(cfg, dataset)
    with pytest.raises(ValueError, match="distinct"):
        T.seed_states(cfg, Policy(cfg.policy_config), dd, normalizer, [1, 1])


def test_train_seeds_run_directories_and_resume_after_a_partial_save(tmp_path, dataset, capsys):
    """`train_seeds`: one run directory per seed (config, metrics, checkpoints, loadable alone);
    a kill between the seeds' checkpoint writes (seed 3 wrote step 4, seed 7 did not) resumes
    both from step 2, keeps seed 3's step-4 checkpoint as it was and rewrites seed 7's exactly."""
    import os
    import shutil

    from rgbs_jax import checkpoint as ckpt

    cfg = _cfg(tmp_path, dataset)
    outs = T.train_seeds(cfg, [3, 7], stop_after=4, progress=False, run_eval=False, export=False)
    runs = [tmp_path / "s_seed3", tmp_path / "s_seed7"]
    assert [o["run_dir"] for o in outs] == [str(r) for r in runs] and all(o["step"] == 4 for o in outs)
    for r, seed in zip(runs, (3, 7)):
        assert ckpt.committed_steps(r) == [2, 4]
        assert ckpt.read_config_dict(r / "checkpoints" / "4")["train"]["seed"] == seed
        assert (r / "metrics.csv").read_text().count("\n") == 5  # header + steps 1-4
    losses = [outs[0]["loss"], outs[1]["loss"]]
    assert np.isfinite(losses).all() and losses[0] != losses[1]
    before = ckpt.load_policy(runs[1], step=4).variables
    kept = os.path.getmtime(runs[0] / "checkpoints" / "4" / "meta" / "metadata")
    shutil.rmtree(runs[1] / "checkpoints" / "4")  # the kill: seed 7's write of step 4 never happened
    capsys.readouterr()
    outs = T.train_seeds(cfg, [3, 7], progress=False, run_eval=False, export=False)
    assert "from step 2" in capsys.readouterr().out
    assert all(o["step"] == 6 for o in outs)
    assert [ckpt.committed_steps(r) for r in runs] == [[2, 4, 6], [2, 4, 6]]
    assert os.path.getmtime(runs[0] / "checkpoints" / "4" / "meta" / "metadata") == kept
    after = ckpt.load_policy(runs[1], step=4).variables
    for a, b in zip(jax.tree_util.tree_leaves(before), jax.tree_util.tree_leaves(after)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
    for r in runs:
        rows = (r / "metrics.csv").read_text().strip().splitlines()
        assert len(rows) == 7 and [int(float(x.split(",")[0])) for x in rows[1:]] == list(range(1, 7))
    # a kill before seed 7's first write: no common step, both start over, seed 3's files stay
    final = ckpt.load_policy(runs[1], step=6).variables
    shutil.rmtree(runs[1] / "checkpoints")
    kept = os.path.getmtime(runs[0] / "checkpoints" / "6" / "meta" / "metadata")
    capsys.readouterr()
    T.train_seeds(cfg, [3, 7], progress=False, run_eval=False, export=False)
    assert "start over from step 0" in capsys.readouterr().out
    assert os.path.getmtime(runs[0] / "checkpoints" / "6" / "meta" / "metadata") == kept
    for a, b in zip(
        jax.tree_util.tree_leaves(final), jax.tree_util.tree_leaves(ckpt.load_policy(runs[1], step=6).variables)
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)


def test_seeds_cli_refuses_repeated_seeds(capsys):
    assert T.main(["--preset", "cpu", "--seeds", "1", "1", "--no-progress"]) == 2
    assert "--seeds" in capsys.readouterr().err


def test_run_set_layout_one_run_is_its_own_state():
    """`RunSet`'s state layout: K = 1 is the run's own tree (no run axis), K = 2 a leading axis;
    `split` and `join` are inverse, `from_run_axis` takes a K-axis tree (`pretrain_vtclip`'s)."""
    import jax.numpy as jnp

    runs = [{"w": jnp.full((2, 3), float(r)), "step": jnp.int32(r)} for r in range(2)]
    one = T.RunSet(cfgs=[None], latest=[None], start_step=None)
    assert one.join(runs[:1]) is runs[0] and one.split(runs[0]) == [runs[0]]
    assert one.from_run_axis(T.stack_states(runs[:1]))["w"].shape == (2, 3)
    two = T.RunSet(cfgs=[None, None], latest=[None, None], start_step=None)
    both = two.join(runs)
    assert both["w"].shape == (2, 2, 3) and two.from_run_axis(both) is both
    for a, b in zip(two.split(both), runs):
        np.testing.assert_array_equal(a["w"], b["w"])
        assert int(a["step"]) == int(b["step"])
