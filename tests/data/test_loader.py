"""Window sampling vs diffusion_policy's SequenceSampler (a NumPy loop), and the jitted batch."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from rgbs_data_testutil import make_episode, tiny_schema

from rgbs_jax.data.loader import (
    estimate_footprint,
    gather_windows,
    make_device_dataset,
    sample_batch,
    split_episodes,
    window_indices,
)
from rgbs_jax.data.normalizer import fit_normalizer
from rgbs_jax.data.storage import DatasetSchema, DatasetWriter, load_dataset


def dp_create_indices(episode_ends, sequence_length, pad_before, pad_after):
    """diffusion_policy.common.sampler.create_indices, transcribed."""
    indices = []
    for i in range(len(episode_ends)):
        start_idx = 0 if i == 0 else episode_ends[i - 1]
        end_idx = episode_ends[i]
        episode_length = end_idx - start_idx
        min_start = -pad_before
        max_start = episode_length - sequence_length + pad_after
        for idx in range(min_start, max_start + 1):
            buffer_start_idx = max(idx, 0) + start_idx
            buffer_end_idx = min(idx + sequence_length, episode_length) + start_idx
            start_offset = buffer_start_idx - (idx + start_idx)
            end_offset = (idx + sequence_length + start_idx) - buffer_end_idx
            sample_start_idx = 0 + start_offset
            sample_end_idx = sequence_length - end_offset
            indices.append([buffer_start_idx, buffer_end_idx, sample_start_idx, sample_end_idx])
    return np.array(indices).reshape(-1, 4)


def dp_sample_sequence(array, sequence_length, buffer_start_idx, buffer_end_idx, sample_start_idx, sample_end_idx):
    """diffusion_policy.common.sampler.SequenceSampler.sample_sequence, for one key."""
    sample = array[buffer_start_idx:buffer_end_idx]
    data = sample
    if (sample_start_idx > 0) or (sample_end_idx < sequence_length):
        data = np.zeros(shape=(sequence_length,) + array.shape[1:], dtype=array.dtype)
        if sample_start_idx > 0:
            data[:sample_start_idx] = sample[0]
        if sample_end_idx < sequence_length:
            data[sample_end_idx:] = sample[-1]
        data[sample_start_idx:sample_end_idx] = sample
    return data


LENGTHS = (1, 3, 5, 7, 12, 30)  # shorter than the window, near the minimum, longer


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("loader") / "ds.zarr"
    with DatasetWriter(path, tiny_schema()) as w:
        for seed, length in enumerate(LENGTHS):
            w.append_episode(*make_episode(seed, length))
    return load_dataset(path)


@pytest.mark.parametrize("n_obs, horizon, n_act", [(2, 8, 4), (5, 24, 16), (1, 4, 4), (3, 6, 1)])
def test_windows_match_diffusion_policy(dataset, n_obs, horizon, n_act):
    pad_before, pad_after = n_obs - 1, n_act - 1
    ref = dp_create_indices(dataset.episode_ends, horizon, pad_before, pad_after)
    win_ep, win_start = window_indices(dataset.episode_ends, horizon, pad_before, pad_after)
    assert len(win_ep) == len(ref)
    dd = make_device_dataset(dataset, n_obs_steps=n_obs, horizon=horizon, n_action_steps=n_act)
    batch = jax.jit(gather_windows)(dd, jnp.arange(len(ref)))
    starts = dataset.episode_starts
    for w, (b0, b1, s0, s1) in enumerate(ref):
        e = int(np.searchsorted(dataset.episode_ends, b0, side="right"))
        assert int(batch["episode"][w]) == e
        for key in ("action", "proprio", "tactile", "contact_pos", "contact_mag", "contact_mask", "rgb"):
            seq = dp_sample_sequence(dataset.data[key], horizon, b0, b1, s0, s1)
            got = np.asarray(batch["action"][w] if key == "action" else batch["obs"][key][w])
            want = seq if key == "action" else seq[:n_obs]
            if key == "rgb":  # float in [0, 1]; the uint8 value is recovered exactly
                np.testing.assert_allclose(got, want / 255.0, atol=1e-7)
                got = np.round(got * 255).astype(np.uint8)
            np.testing.assert_array_equal(got, want, err_msg=f"window {w} key {key}")
        pad = np.ones(horizon, bool)
        pad[s0:s1] = False
        np.testing.assert_array_equal(np.asarray(batch["is_pad"][w]), pad)
        np.testing.assert_array_equal(np.asarray(batch["camera"]["K"][w]), dataset.episodes["K"][e].astype(np.float32))
        np.testing.assert_array_equal(np.asarray(batch["camera"]["R"][w]), dataset.episodes["R"][e].astype(np.float32))
        # current step t = (window start) + T_o - 1, relative to the episode start
        assert int(batch["step"][w]) == b0 - s0 + n_obs - 1 - starts[e]
    # episodes shorter than horizon - pad_before - pad_after have no window; others do
    min_len = horizon - pad_before - pad_after
    covered = set(np.asarray(batch["episode"]).tolist())
    assert covered == {e for e, n in enumerate(LENGTHS) if n >= min_len}


def test_short_episode_padded_at_both_ends(dataset):
    # episode 2 has 5 frames < horizon 24 (paper geometry): windows repeat frame 0 and frame 4
    dd = make_device_dataset(dataset, n_obs_steps=5, horizon=24, n_action_steps=16, episodes=[2])
    assert dd.num_windows == 1 and int(dd.window_start[0]) == -4
    batch = gather_windows(dd, jnp.array([0]))
    a = dataset.data["action"][dataset.episode_starts[2] : dataset.episode_ends[2]]
    want = a[np.clip(np.arange(-4, 20), 0, 4)]
    np.testing.assert_array_equal(np.asarray(batch["action"][0]), want)
    np.testing.assert_array_equal(
        np.asarray(batch["obs"]["proprio"][0, :4]),
        np.repeat(dataset.data["proprio"][dataset.episode_starts[2]][None], 4, 0),
    )
    assert int(batch["step"][0]) == 0


def test_episode_selection_equals_subset(dataset):
    dd = make_device_dataset(dataset, 2, 8, 4, episodes=[4, 5])
    full = make_device_dataset(dataset, 2, 8, 4)
    sel = np.isin(np.asarray(full.window_episode), [4, 5])
    a = gather_windows(dd, jnp.arange(dd.num_windows))
    b = gather_windows(full, jnp.asarray(np.nonzero(sel)[0]))
    np.testing.assert_array_equal(a["action"], b["action"])
    np.testing.assert_array_equal(a["obs"]["rgb"], b["obs"]["rgb"])
    np.testing.assert_array_equal(a["camera"]["t"], b["camera"]["t"])
    assert dd.num_frames == LENGTHS[4] + LENGTHS[5]


def test_sample_batch_jit(dataset):
    dd = make_device_dataset(dataset, 2, 8, 4, keys=("rgb", "proprio", "action"))
    norm = fit_normalizer(dataset, keys=("proprio", "action"))
    f = jax.jit(sample_batch, static_argnames="batch_size")
    b1 = f(dd, jax.random.PRNGKey(0), batch_size=4000, normalizer=norm)
    b2 = f(dd, jax.random.PRNGKey(0), batch_size=4000, normalizer=norm)
    np.testing.assert_array_equal(b1["action"], b2["action"])
    assert set(b1["obs"]) == {"rgb", "proprio"}
    assert b1["obs"]["rgb"].shape == (4000, 2, 2, 8, 8, 3) and b1["obs"]["rgb"].dtype == jnp.float32
    assert float(b1["obs"]["rgb"].max()) <= 1.0 and b1["action"].shape == (4000, 8, 22)
    assert dd.data["rgb"].dtype == jnp.uint8
    assert float(jnp.abs(b1["action"]).max()) <= 1.0 + 1e-5  # normalized
    raw = f(dd, jax.random.PRNGKey(0), batch_size=4000)
    np.testing.assert_allclose(b1["action"], norm.normalize("action", raw["action"]), atol=1e-6)
    # uniform over windows: every window is drawn, frequencies near 1 / W
    ids = jax.random.randint(jax.random.PRNGKey(0), (4000,), 0, dd.num_windows)
    counts = np.bincount(np.asarray(ids), minlength=dd.num_windows)
    assert counts.min() > 0 and abs(counts.mean() - 4000 / dd.num_windows) < 1e-9
    np.testing.assert_array_equal(b1["episode"], dd.window_episode[ids])


def test_footprint_and_describe(dataset):
    dd = make_device_dataset(dataset, 2, 8, 4)
    text = dd.describe()
    assert "data/rgb" in text and "total device memory" in text
    n = dataset.num_frames
    assert dd.nbytes()["data/rgb"] == n * 2 * 8 * 8 * 3
    assert sum(v for k, v in dd.nbytes().items() if k != "index") == estimate_footprint(tiny_schema(), n)
    paper = DatasetSchema(
        task="cube_lift",
        camera_names=("a", "b"),
        image_size=(224, 224),
        num_contacts=256,
        tactile_node_names=tuple(map(str, range(44))),
        init_state_dim=30,
    )
    assert estimate_footprint(paper, 20212, keys=("rgb",)) == 20212 * 2 * 224 * 224 * 3  # 6.08 GB


def test_bad_arguments(dataset):
    with pytest.raises(ValueError, match="horizon must be >= n_obs_steps"):
        make_device_dataset(dataset, n_obs_steps=5, horizon=8, n_action_steps=8)
    with pytest.raises(ValueError, match="no windows"):
        make_device_dataset(dataset, 2, 8, 4, episodes=[0, 1])
    with pytest.raises(ValueError, match="episodes must be distinct"):
        make_device_dataset(dataset, episodes=[9])
    with pytest.raises(ValueError, match="must include 'action'"):
        make_device_dataset(dataset, keys=("rgb",))
    train, val = split_episodes(10, 0.2, seed=0)
    assert len(val) == 2 and sorted(np.concatenate([train, val]).tolist()) == list(range(10))


def test_pad_after_horizon_minus_one_makes_every_frame_an_observed_step(dataset):
    """ACT's windows (pad_after = horizon - 1, T_o 1): one per frame, as the original ACT's
    `start_ts` over the whole episode; diffusion_policy's (n_action_steps - 1) never observe the
    last horizon - n_action_steps frames. The padded chunk end repeats the last action, is_pad."""
    horizon, n_act = 8, 4
    dp = make_device_dataset(dataset, 1, horizon, n_act)
    act = make_device_dataset(dataset, 1, horizon, n_act, pad_after=horizon - 1)
    lengths = np.diff(np.concatenate([[0], dataset.episode_ends]))
    assert act.num_windows == lengths.sum()
    assert dp.num_windows == np.maximum(lengths - horizon + n_act, 0).sum()
    b = jax.jit(gather_windows)(act, jnp.arange(act.num_windows))
    observed = np.asarray(act.episode_start)[np.asarray(b["episode"])] + np.asarray(b["step"])
    np.testing.assert_array_equal(observed, np.arange(lengths.sum()))  # every frame, once
    last = int(dataset.episode_ends[-1]) - 1  # last frame of the last episode
    w = int(np.flatnonzero(observed == last)[0])
    np.testing.assert_array_equal(np.asarray(b["is_pad"][w]), np.arange(horizon) >= 1)
    np.testing.assert_array_equal(
        np.asarray(b["action"][w]),
        np.broadcast_to(dataset.data["action"][last], (horizon,) + dataset.data["action"].shape[1:]),
    )
    with pytest.raises(ValueError, match="pad_after must be an int in"):
        make_device_dataset(dataset, 1, horizon, n_act, pad_after=horizon)
