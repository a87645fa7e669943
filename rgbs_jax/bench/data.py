"""Benchmarks of the data path (not tests): `python -m rgbs_jax.bench.data [--paper] [--frames N]`.

1. Batch sampling: jitted `sample_batch` on device vs a host pipeline baseline measured in the same
   run (NumPy gather of the same windows from host arrays + uint8->float + device_put), per batch.
2. Writing: `DatasetWriter.append_episode` (crash-safe: fsynced atomic writes, commit record) vs a
   plain zarr baseline writing the same episodes (default LocalStore, no commit protocol), per frame.
Prints times and ratios. Timing code is host-side by nature (not jittable).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
import zarr

from rgbs_jax.data import loader, storage


def synthetic_dataset(schema: storage.DatasetSchema, num_frames: int, episode_len: int, seed: int = 0):
    """A storage.Dataset of random content with episodes of `episode_len` frames (last one shorter)."""
    rng = np.random.default_rng(seed)
    data = {}
    for key, (shape, dtype) in schema.step_spec().items():
        if dtype == np.uint8:
            data[key] = rng.integers(0, 256, (num_frames, *shape), dtype=np.uint8)
        elif dtype == np.dtype(bool):
            data[key] = rng.random((num_frames, *shape)) < 0.1
        else:
            data[key] = rng.random((num_frames, *shape), dtype=np.float32)
    ends = np.unique(np.append(np.arange(episode_len, num_frames, episode_len), num_frames)).astype(np.int64)
    e, c = len(ends), schema.num_cameras
    k = np.array([[200.0, 0, 112], [0, 200.0, 112], [0, 0, 1]])
    episodes = {
        "length": np.diff(np.concatenate([[0], ends])),
        "seed": np.arange(e, dtype=np.int64),
        "task": np.array([schema.task] * e),
        "K": np.broadcast_to(k, (e, c, 3, 3)).copy(),
        "R": np.broadcast_to(np.eye(3), (e, c, 3, 3)).copy(),
        "t": np.zeros((e, c, 3)),
        "init_state": np.zeros((e, schema.init_state_dim)),
    }
    return storage.Dataset(data, ends, episodes, schema, {})


def _host_batch(ds: storage.Dataset, win_ep, win_start, ids, n_obs, horizon):
    """Baseline: the same batch assembled on the host with NumPy, then copied to the device."""
    e = win_ep[ids]
    s, end = ds.episode_starts[e], ds.episode_ends[e]
    pos = win_start[ids][:, None] + np.arange(horizon)[None]
    frames = np.clip(pos, s[:, None], end[:, None] - 1)
    obs_frames = frames[:, :n_obs]
    batch = {
        "obs": {k: ds.data[k][obs_frames] for k in loader.OBS_KEYS},
        "action": ds.data["action"][frames],
        "camera": {k: ds.episodes[k][e].astype(np.float32) for k in ("K", "R", "t")},
    }
    batch["obs"]["rgb"] = batch["obs"]["rgb"].astype(np.float32) / 255.0
    return jax.device_put(batch)


def _time(fn, repeats):
    jax.block_until_ready(fn())  # warm-up / compile
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = fn()
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / repeats


def bench_sampling(ds, batch_size, repeats, n_obs=5, horizon=24, n_act=16):
    dd = loader.make_device_dataset(ds, n_obs, horizon, n_act)
    print(dd.describe())
    sample = jax.jit(loader.sample_batch, static_argnames="batch_size")
    keys = iter(jax.random.split(jax.random.PRNGKey(0), repeats + 1))
    t_dev = _time(lambda: sample(dd, next(keys), batch_size=batch_size), repeats)
    win_ep, win_start = loader.window_indices(ds.episode_ends, horizon, n_obs - 1, n_act - 1)
    rng = np.random.default_rng(0)
    t_host = _time(
        lambda: _host_batch(ds, win_ep, win_start, rng.integers(0, len(win_ep), batch_size), n_obs, horizon), repeats
    )
    print(
        f"sampling, batch {batch_size}: device sample_batch {t_dev * 1e3:.2f} ms, "
        f"host NumPy + device_put baseline {t_host * 1e3:.2f} ms, speed-up x{t_host / t_dev:.1f}"
    )


def bench_writing(ds, num_episodes):
    with tempfile.TemporaryDirectory() as tmp:
        episodes = []
        for i in range(min(num_episodes, ds.num_episodes)):
            steps, meta = ds.episode(i)
            meta = {k: meta[k] for k in storage.EPISODE_KEYS}
            episodes.append((steps, meta))
        frames = sum(s["rgb"].shape[0] for s, _ in episodes)
        t0 = time.perf_counter()
        with storage.DatasetWriter(Path(tmp) / "safe.zarr", ds.schema) as w:
            for steps, meta in episodes:
                w.append_episode(steps, meta)
        t_safe = time.perf_counter() - t0
        t0 = time.perf_counter()
        root = zarr.open_group(str(Path(tmp) / "plain.zarr"), mode="w")
        arrays = {
            k: root.create_array(
                f"data/{k}", shape=(0, *shape), dtype=dtype, chunks=(storage._chunk_len(shape, dtype, 1 << 20), *shape)
            )
            for k, (shape, dtype) in ds.schema.step_spec().items()
        }
        ends, n = [], 0
        for steps, _ in episodes:
            length = steps["rgb"].shape[0]
            for k, arr in arrays.items():
                arr.resize((n + length, *arr.shape[1:]))
                arr[n:] = steps[k]
            n += length
            ends.append(n)
        root.create_array("meta/episode_ends", data=np.asarray(ends, np.int64))
        t_plain = time.perf_counter() - t0
    print(
        f"writing {len(episodes)} episodes / {frames} frames: crash-safe writer {frames / t_safe:.0f} frames/s, "
        f"plain zarr baseline {frames / t_plain:.0f} frames/s, overhead x{t_safe / t_plain:.2f}"
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--paper", action="store_true", help="paper size: 20212 frames, 2 x 224x224 cameras, P=256")
    p.add_argument("--frames", type=int, default=2000)
    p.add_argument("--image", type=int, default=64)
    p.add_argument("--contacts", type=int, default=64)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--write-episodes", type=int, default=4)
    a = p.parse_args(argv)
    if a.paper:
        a.frames, a.image, a.contacts = storage.PAPER_DEMOS["pick_place"][1], 224, 256
    schema = storage.DatasetSchema(
        task="bench",
        camera_names=("front", "side"),
        image_size=(a.image, a.image),
        num_contacts=a.contacts,
        tactile_node_names=tuple(f"n{i}" for i in range(44)),
        init_state_dim=30,
    )
    print(f"device: {jax.devices()[0]}; estimated footprint {loader.estimate_footprint(schema, a.frames) / 1e9:.2f} GB")
    ds = synthetic_dataset(schema, a.frames, episode_len=381)  # 20212 / 53 frames per paper episode
    bench_sampling(ds, a.batch, a.repeats)
    bench_writing(ds, a.write_episodes)


if __name__ == "__main__":
    main()
