"""Dataset storage: round trip, plain-zarr layout, validation (crash safety: test_storage_crash.py)."""

from pathlib import Path

import numpy as np
import pytest
import zarr
from rgbs_data_testutil import (
    CHUNK_BYTES,
    TASK,
    assert_episode_equals,
    episode_length,
    make_episode,
    tiny_schema,
    write_seeds,
)

from rgbs_jax.data import storage
from rgbs_jax.data.storage import DatasetReader, DatasetSchema, DatasetWriter, load_dataset


def _snapshot(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def test_round_trip_and_resume_append(tmp_path):
    path = tmp_path / "ds.zarr"
    write_seeds(path, [0, 1, 2])
    ends = write_seeds(path, [3, 4])  # reopen and append
    lengths = [episode_length(s) for s in range(5)]
    np.testing.assert_array_equal(ends, np.cumsum(lengths))
    ds = load_dataset(path)
    assert ds.num_episodes == 5 and ds.num_frames == sum(lengths)
    for i in range(5):
        assert_episode_equals(ds, i, i)
    assert ds.schema == tiny_schema() and ds.metadata == {"collector": "test"}
    r = DatasetReader(path)
    assert r.num_episodes == 5 and list(r.seeds) == [0, 1, 2, 3, 4]


def test_readable_by_plain_zarr(tmp_path):
    path = tmp_path / "ds.zarr"
    write_seeds(path, [5, 6, 7])
    root = zarr.open(str(path), mode="r")
    lengths = [episode_length(s) for s in (5, 6, 7)]
    ends = root["meta/episode_ends"][:]
    assert ends.dtype == np.int64
    np.testing.assert_array_equal(ends, np.cumsum(lengths))
    start, end = ends[0], ends[1]  # diffusion_policy: episode i = data[ends[i-1]:ends[i]]
    np.testing.assert_array_equal(root["data/action"][start:end], make_episode(6, lengths[1])[0]["action"])
    np.testing.assert_array_equal(root["data/rgb"][:start], make_episode(5, lengths[0])[0]["rgb"])
    assert root["data/rgb"].shape == (ends[-1], 2, 8, 8, 3)
    assert root["data/rgb"].chunks[1:] == (2, 8, 8, 3)  # chunked along time only
    assert root["data/action"].compressors  # compressed (zarr default codec)
    np.testing.assert_array_equal(root["meta/episodes/seed"][:], [5, 6, 7])
    assert root["meta/commit"].attrs["episode_ends"] == list(ends)
    attrs = root.attrs
    assert attrs["task"] == TASK and attrs["image_size"] == [8, 8] and attrs["num_contacts"] == 16
    assert attrs["camera_names"] == ["front", "wrist"] and len(attrs["tactile_node_names"]) == 44
    assert attrs["control_hz"] == 20.0 and attrs["format_version"] == storage.FORMAT_VERSION
    assert attrs["metadata"] == {"collector": "test"}


def _bad_inputs():
    good_steps, good_meta = make_episode(100, 6)

    def steps(**change):
        s = dict(good_steps)
        for k, v in change.items():
            if v is None:
                del s[k]
            else:
                s[k] = v
        return s

    def meta(**change):
        m = dict(good_meta)
        m.update(change)
        return m

    nan_prop = good_steps["proprio"].copy()
    nan_prop[2, 7] = np.nan
    inf_force = good_steps["contact_force"].copy()
    inf_force[0, 3, 1] = np.inf
    big = good_steps["action"].astype(np.float64)
    big[1, 0] = 1e300  # overflows float32
    empty = {k: v[:0] for k, v in good_steps.items()}
    bad_k = good_meta["K"].copy()
    bad_k[0, 2, 2] = 2.0
    bad_r = good_meta["R"].copy()
    bad_r[1] *= 1.1
    return (
        [
            (steps(tactile=None), ValueError, r"missing \['tactile'\]"),
            (steps(extra=good_steps["action"]), ValueError, r"unexpected \['extra'\]"),
            (steps(rgb=good_steps["rgb"][:, :, :4]), ValueError, r"steps\['rgb'\] must have shape"),
            (steps(action=good_steps["action"][:5]), ValueError, r"steps\['action'\] has 5 steps"),
            (steps(rgb=good_steps["rgb"].astype(np.float32)), TypeError, r"steps\['rgb'\] must have dtype uint8"),
            (steps(proprio=good_steps["proprio"].astype(np.int32)), TypeError, r"steps\['proprio'\] must be floating"),
            (steps(contact_mask=good_steps["contact_mask"].astype(np.uint8)), TypeError, "contact_mask"),
            (steps(proprio=nan_prop), ValueError, r"steps\['proprio'\] has 1 non-finite.*\(2, 7\)"),
            (steps(contact_force=inf_force), ValueError, r"steps\['contact_force'\].*\(0, 3, 1\)"),
            (steps(action=big), ValueError, r"steps\['action'\].*\(1, 0\)"),
            (steps(contact_mag=-good_steps["contact_mag"] - 1), ValueError, "contact_mag"),
            (empty, ValueError, "empty episode"),
            ("not a dict", TypeError, "steps must be a dict"),
        ],
        [
            (meta(task="other_task"), ValueError, "'other_task' does not match the dataset task"),
            (meta(seed=1.5), TypeError, "seed"),
            (meta(seed=0), ValueError, "seed'] = 0 is already committed"),
            (meta(K=good_meta["K"][:1]), ValueError, r"episode_meta\['K'\] must have shape"),
            (meta(K=bad_k), ValueError, r"episode_meta\['K'\]"),
            (meta(R=bad_r), ValueError, r"episode_meta\['R'\] must be rotations"),
            (meta(t=np.full((2, 3), np.nan)), ValueError, r"episode_meta\['t'\] has 6 non-finite"),
            (meta(init_state=np.zeros(4)), ValueError, r"init_state'\] must have shape"),
            ({k: v for k, v in good_meta.items() if k != "R"}, ValueError, r"missing \['R'\]"),
            (meta(color="red"), ValueError, r"unexpected \['color'\]"),
        ],
        good_steps,
        good_meta,
    )


def test_refused_episode_leaves_store_unchanged(tmp_path):
    path = tmp_path / "ds.zarr"
    write_seeds(path, [0, 1])
    before = _snapshot(path)
    bad_steps, bad_metas, good_steps, good_meta = _bad_inputs()
    with DatasetWriter(path, tiny_schema(), chunk_bytes=CHUNK_BYTES) as w:
        for steps, err, match in bad_steps:
            with pytest.raises(err, match=match):
                w.append_episode(steps, good_meta)
        for meta, err, match in bad_metas:
            with pytest.raises(err, match=match):
                w.append_episode(good_steps, meta)
        assert w.num_episodes == 2
    assert _snapshot(path) == before
    ds = load_dataset(path)
    assert_episode_equals(ds, 0, 0)
    assert_episode_equals(ds, 1, 1)


def test_reopen_with_other_task_or_metadata_is_refused(tmp_path):
    path = tmp_path / "ds.zarr"
    write_seeds(path, [0])
    before = _snapshot(path)
    with pytest.raises(ValueError, match="schema does not match.*'task': \\('cube_lift', 'drawer'\\)"):
        DatasetWriter(path, tiny_schema(task="drawer"))
    with pytest.raises(ValueError, match="metadata disagrees.*'collector'"):
        DatasetWriter(path, tiny_schema(), {"collector": "someone else"})
    with pytest.raises(FileExistsError):
        DatasetWriter(path, tiny_schema(), mode="x")
    assert _snapshot(path) == before
    with pytest.raises(ValueError, match="image_size"):
        DatasetSchema(
            task="x",
            camera_names=("a",),
            image_size=(0, 8),
            num_contacts=1,
            tactile_node_names=("n",),
            init_state_dim=1,
        )
    with pytest.raises(ValueError, match="camera_names has duplicates"):
        DatasetSchema(
            task="x",
            camera_names=("a", "a"),
            image_size=(8, 8),
            num_contacts=1,
            tactile_node_names=("n",),
            init_state_dim=1,
        )
    with pytest.raises(TypeError, match="metadata must be JSON"):
        DatasetWriter(tmp_path / "other.zarr", tiny_schema(), {"x": object()})
    assert not (tmp_path / "other.zarr").exists()


def test_mode_w_replaces(tmp_path):
    path = tmp_path / "ds.zarr"
    write_seeds(path, [0, 1])
    write_seeds(path, [2], mode="w")
    ds = load_dataset(path)
    assert ds.num_episodes == 1
    assert_episode_equals(ds, 0, 2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds.zarr", "ds.zarr.lock"]


def test_second_writer_is_refused_until_first_closes(tmp_path):
    path = tmp_path / "ds.zarr"
    with DatasetWriter(path, tiny_schema()) as w:
        w.append_episode(*make_episode(0, 4))
        with pytest.raises(RuntimeError, match="open for writing by another DatasetWriter"):
            DatasetWriter(path, tiny_schema())
        assert DatasetReader(path).num_episodes == 1  # readers are not blocked
    with DatasetWriter(path, tiny_schema()) as w:
        assert w.num_episodes == 1


@pytest.mark.parametrize("fail_at", [1, 5, 12, "commit"])
def test_failed_write_rolls_back(tmp_path, monkeypatch, fail_at):
    """An exception at a file write (e.g. disk full) leaves the committed store as it was."""
    path = tmp_path / "ds.zarr"
    write_seeds(path, [0, 1])
    real, count = storage._write_file_atomic, [0]

    def failing(p, data):
        count[0] += 1
        is_commit = str(p).endswith("meta/commit/zarr.json")
        if (fail_at == "commit" and is_commit) or count[0] == fail_at:
            raise OSError(28, "No space left on device")
        real(p, data)

    with DatasetWriter(path, tiny_schema(), chunk_bytes=CHUNK_BYTES) as w:
        monkeypatch.setattr(storage, "_write_file_atomic", failing)
        with pytest.raises(OSError, match="No space"):
            w.append_episode(*make_episode(2, episode_length(2)))
        monkeypatch.setattr(storage, "_write_file_atomic", real)
        assert w.num_episodes == 2
        root = zarr.open(str(path), mode="r")
        assert root["data/proprio"].shape[0] == w.num_frames and root["meta/episodes/seed"].shape[0] == 2
        w.append_episode(*make_episode(2, episode_length(2)))  # the retry works
    ds = load_dataset(path)
    for i in range(3):
        assert_episode_equals(ds, i, i)
