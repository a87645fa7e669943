"""Damaged dataset files are refused with the file named (format version 2 checksums)."""

import json
import shutil

import numpy as np
import pytest
from rgbs_data_testutil import CHUNK_BYTES, assert_episode_equals, tiny_schema, write_seeds

from rgbs_jax.data import storage
from rgbs_jax.data.storage import DatasetWriter, load_dataset


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    path = tmp_path_factory.mktemp("integrity") / "good.zarr"
    write_seeds(path, [0, 1, 2])
    return path


def _copy(good, tmp_path):
    path = tmp_path / "ds.zarr"
    shutil.copytree(good, path)
    return path


def _chunk(path, key):
    return max((p for p in (path / "data" / key / "c").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


def test_good_store_is_version_2_and_loads(good):
    attrs = json.loads((good / "zarr.json").read_text())["attributes"]
    assert attrs["format_version"] == 2
    commit = json.loads((good / "meta/commit/zarr.json").read_text())["attributes"]
    assert commit["schema_sha256"] == storage._schema_sha256(tiny_schema())
    ds = load_dataset(good)
    for i in range(3):
        assert_episode_equals(ds, i, i)


@pytest.mark.parametrize("key", ["rgb", "action", "contact_mask"])
def test_flipped_bit_in_a_chunk_is_refused(good, tmp_path, key):
    path = _copy(good, tmp_path)
    f = _chunk(path, key)
    raw = bytearray(f.read_bytes())
    raw[len(raw) // 2] ^= 0x10
    f.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=f"data/{key} is damaged .*checksum"):
        load_dataset(path)


def test_truncated_and_missing_chunks_are_refused(good, tmp_path):
    path = _copy(good, tmp_path)
    f = _chunk(path, "proprio")
    f.write_bytes(f.read_bytes()[:5])
    with pytest.raises(ValueError, match="data/proprio is damaged"):
        load_dataset(path)
    f.unlink()  # a missing chunk would read as zeros: refused too
    with pytest.raises(ValueError, match=r"data/proprio is damaged .*chunk files \['c/0/0'\] are missing"):
        load_dataset(path)


def test_zero_chunks_are_written(tmp_path):
    # an all-zero (fill value) episode still writes its chunks, so none can go missing unseen
    from rgbs_data_testutil import make_episode

    steps, meta = make_episode(0, 4)
    steps = {k: np.zeros_like(v) for k, v in steps.items()}
    with DatasetWriter(tmp_path / "z.zarr", tiny_schema(), chunk_bytes=CHUNK_BYTES) as w:
        w.append_episode(steps, meta)
    assert list((tmp_path / "z.zarr/data/tactile/c").rglob("*"))
    np.testing.assert_array_equal(load_dataset(tmp_path / "z.zarr").data["tactile"], 0.0)


def test_edited_schema_and_versions_are_refused(good, tmp_path):
    path = _copy(good, tmp_path)
    doc = json.loads((path / "zarr.json").read_text())
    doc["attributes"]["tactile_node_names"][3] = "nodeXX"  # still a valid schema
    (path / "zarr.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="does not match the checksum in meta/commit/zarr.json"):
        load_dataset(path)
    doc["attributes"]["format_version"] = 99
    (path / "zarr.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="format_version 99; this code reads 1 and 2"):
        load_dataset(path)
    (path / "zarr.json").write_text("{not json")
    with pytest.raises(ValueError, match="zarr.json is damaged"):
        load_dataset(path)


def test_damaged_commit_record_is_refused(good, tmp_path):
    path = _copy(good, tmp_path)
    rec = path / "meta/commit/zarr.json"
    rec.write_bytes(rec.read_bytes()[:20])
    with pytest.raises(ValueError, match="meta/commit/zarr.json is damaged"):
        load_dataset(path)
    shutil.rmtree(path)
    path = _copy(good, tmp_path)
    doc = json.loads(rec.read_text())
    doc["attributes"]["episode_ends"][1] += 1  # a valid record that disagrees with the episodes
    rec.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="meta/episodes disagrees with the commit record"):
        load_dataset(path)
