"""The training benchmark's host-loader baseline gathers exactly the windows `gather_windows` does."""

import jax.numpy as jnp
import numpy as np
import pytest
from rgbs_train_testutil import tiny_cfg, write_dataset

from rgbs_jax import train as T
from rgbs_jax.bench.train import _host_batch
from rgbs_jax.data.loader import gather_windows


def test_host_batch_equals_gather_windows(tmp_path):
    ds = write_dataset(tmp_path / "demos.zarr")
    cfg = tiny_cfg(tmp_path, ds)
    _, normalizer, dd = T.load_data(cfg, ds)
    host = {k: np.asarray(v) for k, v in dd.data.items()}
    for k in ("window_episode", "window_start", "episode_start", "episode_end", "K", "R", "t"):
        host[k] = np.asarray(getattr(dd, k))
    host["horizon"] = dd.horizon
    ids = np.array([0, 3, dd.num_windows - 1, 7])
    got = _host_batch(host, ids, normalizer, dd.n_obs_steps)
    want = gather_windows(dd, jnp.asarray(ids), normalizer)
    flat_got, flat_want = dict(_flatten(got)), dict(_flatten(want))
    assert flat_got.keys() == flat_want.keys()
    for k in flat_want:
        np.testing.assert_allclose(
            np.asarray(flat_got[k], np.float64), np.asarray(flat_want[k], np.float64), rtol=1e-6, atol=1e-6, err_msg=k
        )


def _flatten(d, prefix=""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flatten(v, prefix + k + "/")
        else:
            yield prefix + k, v


def test_scaling_device_counts():
    from rgbs_jax.bench.train import _device_counts

    assert _device_counts(1) == [1]
    assert _device_counts(2) == [1, 2]
    assert _device_counts(6) == [1, 2, 4, 6]
    assert _device_counts(8) == [1, 2, 4, 8]


@pytest.mark.slow
def test_seeds_benchmark_rows_and_flops(tmp_path):
    """`bench.train --seeds`: one row per K with the ratio against K sequential steps, and the
    step's FLOPs from XLA's cost analysis (the MFU numerator)."""
    from rgbs_jax.bench.train import bench_seeds, step_flops

    ds = write_dataset(tmp_path / "demos.zarr")
    cfg = tiny_cfg(tmp_path, ds)
    rows = bench_seeds(cfg, ds, steps=1, ks=(1, 2))
    assert [r["seeds"] for r in rows] == [1, 2]
    single = rows[0]["sequential_step_s"]  # one run's own step, timed apart from the K rows
    assert single > 0 and rows[1]["sequential_step_s"] == 2 * single
    for r in rows:
        assert r["ratio"] == r["sequential_step_s"] / r["step_s"] > 0
    _, normalizer, dd = T.load_data(cfg, ds)
    mesh = T.make_mesh()
    dd, normalizer = T.replicate(dd, mesh), T.replicate(normalizer, mesh)
    _, init_host, step_fn = T._build(cfg, dd, normalizer, mesh)
    flops = step_flops(step_fn, T.replicate(init_host, mesh), dd, normalizer)
    assert flops is not None and flops > 1e6
