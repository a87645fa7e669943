"""The diffusion_policy ReplayBuffer export (rgbs_jax.data.replay_buffer), read back with
zarr-python as a format-2 store and checked against the layout diffusion_policy's ReplayBuffer
asserts (`data/<key>` of N rows each, `meta/episode_ends`, every meta entry an array).

diffusion_policy's own ReplayBuffer under zarr 2.18.7 read the export of the CPU preset's dataset
with every array equal (bench/raw/2026-12-18-cpu-session23/s23-users/NOTES.md).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import zarr
from rgbs_data_testutil import make_episode

from envs.robot import constants as rc
from rgbs_jax.data import replay_buffer as rb
from rgbs_jax.data import storage

CAMS = ("front", "side")
H, W, P = 8, 12, 5
LENGTHS = (6, 4, 7)


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    path = tmp_path_factory.mktemp("rb") / "src.zarr"
    schema = storage.DatasetSchema(
        task="pick_place",
        camera_names=CAMS,
        image_size=(H, W),
        num_contacts=P,
        tactile_node_names=rc.TACTILE_NODE_NAMES,
        init_state_dim=3,
        extra_steps=("correction",),
    )
    with storage.DatasetWriter(path, schema, {"source": "test"}, mode="x") as w:
        for e, t in enumerate(LENGTHS):
            w.append_episode(*make_episode(10 + e, t, schema))
    return path


def test_export_is_a_zarr2_replay_buffer_with_the_same_arrays(source, tmp_path):
    out = rb.export_replay_buffer(source, tmp_path / "rb.zarr", progress=False)
    ds = storage.load_dataset(source)
    for f in ("data/camera_front/.zarray", "data/action/.zarray", "meta/episode_ends/.zarray"):
        assert json.loads((out / f).read_text())["zarr_format"] == 2
    assert json.loads((out / "data/state/.zarray").read_text())["compressor"]["id"] == "blosc"
    root = zarr.open_group(str(out), mode="r", zarr_format=2)
    ends = root["meta/episode_ends"][:]
    assert ends.dtype == np.int64 and np.array_equal(ends, np.cumsum(LENGTHS))
    # what ReplayBuffer.__init__ asserts and copy_from_store reads
    for key, arr in root["data"].arrays():
        assert arr.shape[0] == ends[-1], key
        assert arr.chunks[1:] == arr.shape[1:], key  # chunked along time only
    for key, arr in root["meta"].members():
        assert isinstance(arr, zarr.Array), key
    assert sorted(k for k, _ in root["data"].arrays()) == sorted(
        ["camera_front", "camera_side", "state", "action", "tactile", "correction", *storage.STEP_KEYS[4:]]
    )
    for i, c in enumerate(CAMS):
        np.testing.assert_array_equal(root[f"data/camera_{c}"][:], ds.data["rgb"][:, i])
    np.testing.assert_array_equal(root["data/state"][:], ds.data["proprio"])
    for k in ("action", "tactile", "contact_pos", "contact_force", "contact_mag", "contact_mask", "correction"):
        np.testing.assert_array_equal(root[f"data/{k}"][:], ds.data[k])
        assert root[f"data/{k}"].dtype == ds.data[k].dtype, k
    for ours, theirs in rb.EPISODE_KEYS.items():
        np.testing.assert_array_equal(root[f"meta/{theirs}"][:], ds.episodes[ours])
    attrs = dict(root.attrs)
    assert attrs["format"] == rb.FORMAT and attrs["camera_names"] == list(CAMS)
    assert attrs["joint_names"] == list(rc.JOINT_NAMES) and attrs["control_hz"] == 20.0


def test_time_chunks_hold_whole_rows_near_the_target():
    assert rb.time_chunks((6067, 64, 64, 3), np.uint8) == (162, 64, 64, 3)  # 2e6 // 12288
    assert rb.time_chunks((10, 22), np.float32) == (10, 22)
    assert rb.time_chunks((5, 2000, 2000, 3), np.uint8) == (1, 2000, 2000, 3)


def test_existing_output_refused_unless_overwrite_and_cli(source, tmp_path, capsys):
    out = tmp_path / "rb.zarr"
    assert rb.main(["--dataset", str(source), "--out", str(out), "--no-progress"]) == 0
    assert rb.main(["--dataset", str(source), "--out", str(out), "--no-progress"]) == 2
    assert "exists" in capsys.readouterr().err
    assert rb.main(["--dataset", str(source), "--out", str(out), "--no-progress", "--overwrite"]) == 0
    assert zarr.open_group(str(out), mode="r", zarr_format=2)["meta/episode_ends"][-1] == sum(LENGTHS)
    assert not list(tmp_path.glob(".rb.zarr.*"))  # no temp left
    assert rb.main(["--dataset", str(tmp_path / "missing.zarr"), "--out", str(tmp_path / "x.zarr")]) == 2
    assert "no dataset" in capsys.readouterr().err
