"""Artifact format: atomic write, checksums, refusal of corrupted or foreign files."""

from __future__ import annotations

import json
import os
import zipfile

import numpy as np
import pytest

from rgbs_jax.runtime import artifact as art


def _write(path, **manifest):
    m = {"format": art.ARTIFACT_FORMAT, "schema_version": art.SCHEMA_VERSION, "task": "t", **manifest}
    members = {
        art.PARAMS: art.npz_bytes({"params/w": np.arange(6.0).reshape(2, 3)}),
        art.function_member("force"): b"\x00stablehlo" * 100,
    }
    return art.write_artifact(path, m, members)


def test_round_trip(tmp_path):
    p = tmp_path / "a.rgbs"
    m = _write(p)
    m2, data = art.read_artifact(p)
    assert m2 == m and set(data) == {art.PARAMS, art.function_member("force")}
    np.testing.assert_array_equal(art.load_npz(data[art.PARAMS])["params/w"], np.arange(6.0).reshape(2, 3))
    assert len(m["checksum"]) == 64 and set(m["files"]) == set(data)
    assert [f for f in os.listdir(tmp_path)] == ["a.rgbs"]  # no temp file left


def _flip(path, offset):
    b = bytearray(path.read_bytes())
    b[offset] ^= 0x40
    path.write_bytes(bytes(b))


def test_flipped_bytes_anywhere_are_refused(tmp_path):
    p = tmp_path / "a.rgbs"
    _write(p)
    size = p.stat().st_size
    rs = np.random.default_rng(0)
    refused = 0
    for off in list(rs.integers(0, size, 12)) + [size // 2, size - 3]:
        q = tmp_path / f"c{off}.rgbs"
        q.write_bytes(p.read_bytes())
        _flip(q, int(off))
        try:
            art.read_artifact(q)
        except art.ArtifactError as e:
            assert str(q) in str(e)
            refused += 1
        else:  # a flip in zip padding/unused header bytes must not change any content
            m, data = art.read_artifact(q)
            m0, data0 = art.read_artifact(p)
            assert m == m0 and data == data0
    assert refused >= 10  # only zip metadata bytes (timestamps, ...) may flip unnoticed


def _rewrite_manifest(path, out, edit, fix_checksum=True):
    with zipfile.ZipFile(path) as z:
        items = {n: z.read(n) for n in z.namelist()}
    m = json.loads(items.pop(art.MANIFEST))
    edit(m)
    if fix_checksum:
        m["checksum"] = art.sha256(art._canonical(m))
    with zipfile.ZipFile(out, "w") as z:
        z.writestr(art.MANIFEST, json.dumps(m))
        for n, d in items.items():
            z.writestr(n, d)


def test_wrong_schema_version_format_and_edits(tmp_path):
    p = tmp_path / "a.rgbs"
    _write(p)
    q = tmp_path / "v2.rgbs"
    _rewrite_manifest(p, q, lambda m: m.__setitem__("schema_version", 2))
    with pytest.raises(art.ArtifactError, match=r"schema_version=2 is not supported .* schema_version=1"):
        art.read_artifact(q)
    _rewrite_manifest(p, q, lambda m: m.__setitem__("format", "something.else"))
    with pytest.raises(art.ArtifactError, match="manifest format must be"):
        art.read_artifact(q)
    _rewrite_manifest(p, q, lambda m: m.__setitem__("task", "other"), fix_checksum=False)
    with pytest.raises(art.ArtifactError, match="manifest checksum mismatch"):
        art.read_artifact(q)
    _rewrite_manifest(p, q, lambda m: m["files"].__setitem__(art.PARAMS, "0" * 64))
    with pytest.raises(art.ArtifactError, match="'params.npz' sha256 mismatch"):
        art.read_artifact(q)
    q.write_bytes(b"not a zip at all")
    with pytest.raises(art.ArtifactError, match="corrupted or not a zip"):
        art.read_artifact(q)


def test_failed_write_keeps_previous_file(tmp_path):
    p = tmp_path / "a.rgbs"
    _write(p)
    before = p.read_bytes()

    with pytest.raises(TypeError):
        art.write_artifact(
            p, {"format": art.ARTIFACT_FORMAT, "schema_version": 1}, {art.PARAMS: object()}
        )  # not bytes: fails mid-write
    assert p.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["a.rgbs"]
