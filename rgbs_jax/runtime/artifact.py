"""The deployable policy artifact: one zip file, written atomically, verified on load.

Contents (all stored members are listed with their sha256 in the manifest):

    manifest.json            schema version, task, head, fusion, image size, cameras, the 44 tactile
                             nodes (name, link, local offset), kinematic chain, saliency settings,
                             horizons, sampler, normalizer, input/output signature, file hashes,
                             and `checksum`: sha256 of the canonical manifest JSON without itself
    params.npz               the exported function's weights: "params/<path>" (EMA variables) and
                             "norm/<key>/<scale|offset>" (normalization statistics)
    policy_<variant>.jaxexport   `jax.export.Exported.serialize()` bytes, one per saliency variant
                             ("force": the training rendering; "constant": equal sigmas)
    step_<variant>.jaxexport, act.jaxexport   optional (manifest "streaming" not null): the same
                             policy in two parts, one observation step -> its condition token, and
                             the T_o tokens -> the actions (`rgbs_jax.export.make_step_fn`,
                             `make_act_fn`)

Only the standard library and NumPy are used here; `rgbs_jax.runtime.policy` deserializes the
functions with `jax.export.deserialize`.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import zipfile
from collections.abc import Mapping
from typing import Any

import numpy as np

ARTIFACT_FORMAT = "rgbs_jax.policy_artifact"
SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
PARAMS = "params.npz"


class ArtifactError(ValueError):
    """The artifact is unreadable, corrupted, or of another schema version."""


ACT_MEMBER = "act.jaxexport"


def function_member(variant: str) -> str:
    return f"policy_{variant}.jaxexport"


def step_member(variant: str) -> str:
    return f"step_{variant}.jaxexport"


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _canonical(manifest: Mapping[str, Any]) -> bytes:
    body = {k: v for k, v in manifest.items() if k != "checksum"}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


def write_artifact(path: str | os.PathLike, manifest: Mapping[str, Any], members: Mapping[str, bytes]) -> dict:
    """Writes manifest + members to `path` atomically (temp file, fsync, os.replace).

    The manifest gets `files` ({member: sha256}) and `checksum` added. On any error the temp file
    is removed and an existing file at `path` is left as it was.

    Returns:
      the manifest as written.
    """
    if MANIFEST in members:
        raise ValueError(f"member name {MANIFEST!r} is reserved")
    manifest = dict(manifest)
    manifest["files"] = {name: sha256(data) for name, data in sorted(members.items())}
    manifest["checksum"] = sha256(_canonical(manifest))
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-" + os.path.basename(path) + "-", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as z:
                z.writestr(MANIFEST, json.dumps(manifest, indent=1, sort_keys=True))
                for name, data in sorted(members.items()):
                    z.writestr(name, data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    try:  # make the rename durable
        dfd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass
    return manifest


def read_artifact(path: str | os.PathLike) -> tuple[dict, dict[str, bytes]]:
    """(manifest, {member: bytes}) of a verified artifact.

    Raises:
      ArtifactError: not a zip file, a damaged member (zip CRC), a missing or unlisted member, a
        member or manifest hash mismatch, or another format / schema version; the message names
        the file and what is wrong.
    """
    path = os.fspath(path)
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            if MANIFEST not in names:
                raise ArtifactError(f"{path}: not a policy artifact (no {MANIFEST}; has {names})")
            data = {n: z.read(n) for n in names}
    except (FileNotFoundError, PermissionError, IsADirectoryError, ArtifactError):
        raise
    except Exception as e:  # noqa: BLE001  zipfile/zlib raise many types on damaged data
        raise ArtifactError(f"{path}: corrupted or not a zip artifact ({type(e).__name__}: {e})") from None
    try:
        manifest = json.loads(data.pop(MANIFEST).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ArtifactError(f"{path}: manifest.json is not valid JSON ({e})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != ARTIFACT_FORMAT:
        got = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise ArtifactError(f"{path}: manifest format must be {ARTIFACT_FORMAT!r}, got {got!r}")
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ArtifactError(
            f"{path}: schema_version={version!r} is not supported by this runtime "
            f"(it reads schema_version={SCHEMA_VERSION}); re-export the policy"
        )
    want = manifest.get("checksum")
    got = sha256(_canonical(manifest))
    if want != got:
        raise ArtifactError(
            f"{path}: manifest checksum mismatch (stored {want!r}, computed {got!r}): "
            "the artifact was modified or corrupted"
        )
    files = manifest.get("files", {})
    if set(files) != set(data):
        raise ArtifactError(f"{path}: members {sorted(data)} differ from the manifest's {sorted(files)}")
    for name, digest in files.items():
        if sha256(data[name]) != digest:
            raise ArtifactError(f"{path}: member {name!r} sha256 mismatch: corrupted artifact")
    return manifest, data


def load_npz(data: bytes) -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}
