"""Reads our diffusion_policy export with diffusion_policy's own ReplayBuffer under zarr 2 and
compares every array with our dataset. Two processes (zarr 2 and zarr 3 cannot share one):

  read:    PYTHONPATH=ZARR2_SITE:DP_COMMON python dp_replay_buffer_check.py read RB.zarr DUMP.npz
  compare: PYTHONPATH=$PWD python dp_replay_buffer_check.py compare OURS.zarr DUMP.npz

ZARR2_SITE: a pip --target dir with zarr 2.18.7, numcodecs 0.15.1 (+ asciitree, fasteners,
deprecated, wrapt); DP_COMMON: a directory holding diffusion_policy/common/replay_buffer.py as
replay_buffer.py (real-stanford/diffusion_policy at 5ba07ac).
"""

import sys

import numpy as np

mode, a, b = sys.argv[1:4]
if mode == "read":
    import zarr
    from replay_buffer import ReplayBuffer

    print("zarr", zarr.__version__)
    rb = ReplayBuffer.copy_from_path(a)  # loads into memory (numpy backend)
    print("backend", rb.backend, "n_episodes", rb.n_episodes, "n_steps", rb.n_steps, "keys", sorted(rb.keys()))
    ep = rb.get_episode(3)
    print("episode 3:", {k: v.shape for k, v in ep.items()})
    lazy = ReplayBuffer.create_from_path(a, mode="r")  # on-disk zarr backend
    print("create_from_path backend", lazy.backend, "chunk_size", lazy.chunk_size)
    np.savez(
        b,
        **{f"data__{k}": np.asarray(v) for k, v in rb.data.items()},
        **{f"meta__{k}": np.asarray(v) for k, v in rb.meta.items()},
        episode3_action=ep["action"],
    )
else:
    from rgbs_jax.data import replay_buffer, storage

    ds = storage.load_dataset(a)
    got = np.load(b)
    ends = ds.episode_ends
    assert np.array_equal(got["meta__episode_ends"], ends)
    for i, c in enumerate(ds.schema.camera_names):
        assert np.array_equal(got[f"data__{replay_buffer.camera_key(c)}"], ds.data["rgb"][:, i]), c
    for ours, theirs in replay_buffer.DATA_KEYS.items():
        assert np.array_equal(got[f"data__{theirs}"], ds.data[ours]), ours
    for k in ds.schema.step_keys:
        if k not in ("rgb", *replay_buffer.DATA_KEYS):
            assert np.array_equal(got[f"data__{k}"], ds.data[k]), k
    for ours, theirs in replay_buffer.EPISODE_KEYS.items():
        assert np.array_equal(got[f"meta__{theirs}"], ds.episodes[ours]), ours
    assert np.array_equal(got["episode3_action"], ds.data["action"][ends[2] : ends[3]])
    print(f"OK: {ds.num_episodes} episodes, {ds.num_frames} frames, every array equal")
