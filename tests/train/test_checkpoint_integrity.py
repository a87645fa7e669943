"""Checkpoints carry checksums: a damaged file is refused naming it; a resume repairs side files."""

import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest
from rgbs_train_testutil import make_checkpoint, tiny_cfg, write_dataset

from rgbs_jax import checkpoint as ckpt


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ckpt_integrity")
    ds = write_dataset(tmp / "demos.zarr")
    cfg = tiny_cfg(tmp, ds, name="good")
    return make_checkpoint(cfg, ds)


def _copy(run, tmp_path):
    dst = tmp_path / "step"
    shutil.copytree(Path(run) / "checkpoints" / "1", dst)
    return dst


def _largest(d):
    return max((p for p in d.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


def test_checksums_written_and_verified(run, tmp_path):
    step = _copy(run, tmp_path)
    sums = json.loads((step / ckpt.CHECKSUMS).read_text())
    assert sums["format_version"] == ckpt.FORMAT_VERSION
    assert any(k.startswith("ema_variables/") for k in sums["sha256"])
    assert ckpt.verify(step) is True
    assert ckpt.load_policy(step).step == 1


@pytest.mark.parametrize("where", ["ema_variables", "train_state"])
def test_flipped_bit_in_array_data_is_refused(run, tmp_path, where):
    step = _copy(run, tmp_path)
    f = _largest(step / where)
    raw = bytearray(f.read_bytes())
    raw[len(raw) // 3] ^= 0x04
    f.write_bytes(bytes(raw))
    with pytest.raises(ckpt.CheckpointError, match=f"checkpoint file .*{where}.* is damaged: sha256"):
        ckpt.load_policy(step)


def test_truncated_missing_and_newer_files_are_refused(run, tmp_path):
    step = _copy(run, tmp_path)
    meta = step / "meta" / "metadata"
    meta.write_bytes(meta.read_bytes()[:10])
    with pytest.raises(ckpt.CheckpointError, match="meta/metadata is damaged"):
        ckpt.load_policy(step)
    meta.unlink()
    with pytest.raises(ckpt.CheckpointError, match="meta/metadata is missing"):
        ckpt.verify(step)
    shutil.rmtree(step)
    step = _copy(run, tmp_path)
    doc = json.loads((step / ckpt.CHECKSUMS).read_text())
    doc["format_version"] = ckpt.FORMAT_VERSION + 1
    (step / ckpt.CHECKSUMS).write_text(json.dumps(doc))
    with pytest.raises(ckpt.CheckpointError, match="format_version=3; this code reads 2"):
        ckpt.load_policy(step)


def test_step_without_checksums_loads_unverified(run, tmp_path, caplog):
    step = _copy(run, tmp_path)
    (step / ckpt.CHECKSUMS).unlink()
    with caplog.at_level("WARNING"):
        lp = ckpt.load_policy(step)
    assert lp.step == 1 and "unverified" in caplog.text
    good = ckpt.load_policy(_copy(run, tmp_path / "b"))
    for a, b in zip(*(jax.tree_util.tree_leaves(x.variables) for x in (lp, good))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
