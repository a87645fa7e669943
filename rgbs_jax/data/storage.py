"""Demonstration dataset on disk: a crash-safe zarr v3 store in the diffusion_policy layout.

Layout (a zarr v3 group; paths relative to the dataset directory)::

    zarr.json                  root group; attributes: format "rgbs_jax.dataset", format_version,
                               task, camera_names, image_size [H, W], num_contacts P,
                               tactile_node_names, proprio_dim, action_dim, init_state_dim,
                               control_hz, metadata {...} (whatever the collector passed)
    data/rgb                   (N, C, H, W, 3) uint8     camera images, C = len(camera_names)
    data/proprio               (N, 22) float32           joint positions [rad] (6 arm + 16 hand)
    data/action                (N, 22) float32           commanded joint targets [rad]
    data/tactile               (N, 44) float32           tactile node readings [N]
    data/contact_pos           (N, P, 3) float32         dense contact points, world frame [m]
    data/contact_force         (N, P, 3) float32         contact force vectors, world frame [N]
    data/contact_mag           (N, P) float32            contact force magnitudes [N], >= 0
    data/contact_mask          (N, P) bool               which of the P contact slots are active
    data/correction            (N,) uint8                optional (schema `extra_steps`): 1 where
                                                         the expert was in a touch correction
    meta/episode_ends          (E,) int64                cumulative episode ends (diffusion_policy
                                                         ReplayBuffer): episode i is
                                                         data[ends[i-1]:ends[i]], ends[-1] = N
    meta/episodes/length       (E,) int64                frames per episode
    meta/episodes/seed         (E,) int64                collection seed (unique per dataset)
    meta/episodes/task         (E,) str                  task name
    meta/episodes/K            (E, C, 3, 3) float64      camera intrinsics [px]
    meta/episodes/R            (E, C, 3, 3) float64      world->camera rotation (OpenCV)
    meta/episodes/t            (E, C, 3) float64         world->camera translation [m]
    meta/episodes/init_state   (E, D) float64            initial simulator state (flat)
    meta/commit                empty group whose attributes are THE commit record:
                               {"episode_ends": [...], "seeds": [...]}
    meta/normalizer            optional group; attributes hold a Normalizer dict (normalizer.py)

N is the number of frames over all episodes (20 Hz control steps), E the number of episodes. The
store needs nothing from this package to inspect::

    import zarr
    root = zarr.open("demos.zarr", mode="r")
    ends = root["meta/episode_ends"][:]
    actions = root["data/action"][: ends[-1]]

Crash safety. Writes of single files are made atomic (temp file, fsync, os.replace; see
`_write_file_atomic`), whatever zarr's own LocalStore does. An episode is appended in this order:
  1. every data/<key> array is grown (zarr.json rewritten) and the new frames written past the
     committed end; a chunk straddling the end is rewritten whole, its committed prefix unchanged;
  2. every meta/episodes/<key> array is grown by one and the episode's row written;
  3. COMMIT: meta/commit/zarr.json is replaced atomically by the record with the new end and seed;
  4. meta/episode_ends gets its new value: its chunk (one value, uncompressed) is written first,
     beyond the array's shape, then its shape is grown, so a plain zarr reader always sees a
     consistent episode_ends (possibly one episode behind the commit record).
A SIGKILL between any two file writes leaves either the old commit record (the partial episode is
ignored by readers and truncated when a writer reopens the store) or the new one (the episode is
whole). Readers trust meta/commit; a writer reopening the store truncates every array back to the
committed end and repairs meta/episode_ends before appending. Validation happens before the first
write, so a refused episode leaves the store as it was; a write that fails (disk full) rolls the
arrays back to the commit record on disk. A new dataset is built in a sibling temp directory and
renamed into place, so a killed creation leaves no half-made store. One writer at a time holds the
advisory lock `<path>.lock` (a sibling file; the kernel drops it when the process dies). Temp files
and directories end in ".rgbs-tmp" and are removed by the next writer.

The commit record is the attributes of an empty group (meta/commit/zarr.json) rather than a loose
JSON file so that plain zarr sees a well-formed hierarchy (zarr 3 warns about unknown files).
"""

from __future__ import annotations

import asyncio
import dataclasses
import fcntl
import hashlib
import json
import math
import os
import shutil
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import zarr
from zarr.codecs import Crc32cCodec, ZstdCodec
from zarr.storage import LocalStore

from envs.robot import constants as rc

FORMAT = "rgbs_jax.dataset"
# 2: data/* and meta/episodes/* chunks carry a CRC32C (a damaged chunk fails to load, naming its
# array), every chunk is written even when it equals the fill value (so a missing chunk file is
# an error, not zeros), and the commit record holds the sha256 of the schema in the root
# attributes. Version 1 stores (no checksums) are still read and appended to.
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)

STEP_KEYS = (
    "rgb",
    "proprio",
    "action",
    "tactile",
    "contact_pos",
    "contact_force",
    "contact_mag",
    "contact_mask",
)
# Optional per-step arrays a dataset may hold besides STEP_KEYS (named in its schema's
# `extra_steps`; datasets without them stay readable): name -> (per-step shape, dtype).
OPTIONAL_STEP_SPECS = {
    "correction": ((), np.dtype(np.uint8)),  # the expert is in a touch correction (0 / 1)
}
EPISODE_KEYS = ("K", "R", "t", "seed", "init_state", "task")
_EPISODE_ARRAYS = ("length", "seed", "task", "K", "R", "t", "init_state")
# Paper App. A: simulated demonstrations per task (episodes, frames at 20 Hz).
PAPER_DEMOS = {"pick_place": (53, 20212), "cube_push": (32, 9500), "rotate_cross": (25, 11084)}
_TMP_SUFFIX = ".rgbs-tmp"
_COMMIT_GROUP = "meta/commit"
_ENDS_PATH = "meta/episode_ends"


# --------------------------------------------------------------------------------------------
# Schema


@dataclasses.dataclass(frozen=True)
class DatasetSchema:
    """What one dataset holds; fixed for the dataset's lifetime.

    Attributes:
      task: task name, e.g. "cube_lift"; every episode must carry it.
      camera_names: names of the C cameras, in storage order.
      image_size: (H, W) of the stored images [px].
      num_contacts: P, the fixed number of dense contact slots per step.
      tactile_node_names: names of the tactile nodes (44 in the paper); tactile_dim = len().
      init_state_dim: length D of the flat initial-state vector stored per episode.
      proprio_dim: proprioception length (22: 6 arm + 16 hand).
      action_dim: action length (22).
      control_hz: control rate [Hz] (20).
      extra_steps: names of the optional per-step arrays (`OPTIONAL_STEP_SPECS`) it also holds,
        e.g. ("correction",); () for a dataset without any (left out of `to_dict`, so the schema
        and checksum of a dataset written before they existed are unchanged).
    """

    task: str
    camera_names: tuple[str, ...]
    image_size: tuple[int, int]
    num_contacts: int
    tactile_node_names: tuple[str, ...]
    init_state_dim: int
    proprio_dim: int = rc.NUM_JOINTS
    action_dim: int = rc.NUM_JOINTS
    control_hz: float = 20.0
    extra_steps: tuple[str, ...] = ()

    def __post_init__(self):
        if not isinstance(self.task, str) or not self.task:
            raise ValueError(f"DatasetSchema.task must be a non-empty string, got {self.task!r}")
        for name in ("camera_names", "tactile_node_names"):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, Sequence):
                raise TypeError(f"DatasetSchema.{name} must be a sequence of strings, got {value!r}")
            value = tuple(value)
            if not value or not all(isinstance(v, str) and v for v in value):
                raise ValueError(f"DatasetSchema.{name} must be non-empty strings, got {value!r}")
            if len(set(value)) != len(value):
                raise ValueError(f"DatasetSchema.{name} has duplicates: {value!r}")
            object.__setattr__(self, name, value)
        size = tuple(self.image_size) if isinstance(self.image_size, Sequence) else None
        if size is None or len(size) != 2 or not all(_is_pos_int(s) for s in size):
            raise ValueError(f"DatasetSchema.image_size must be (H, W) positive ints, got {self.image_size!r}")
        object.__setattr__(self, "image_size", (int(size[0]), int(size[1])))
        for name in ("num_contacts", "init_state_dim", "proprio_dim", "action_dim"):
            if not _is_pos_int(getattr(self, name)):
                raise ValueError(f"DatasetSchema.{name} must be a positive int, got {getattr(self, name)!r}")
            object.__setattr__(self, name, int(getattr(self, name)))
        hz = self.control_hz
        if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not math.isfinite(hz) or hz <= 0:
            raise ValueError(f"DatasetSchema.control_hz must be a positive number, got {hz!r}")
        object.__setattr__(self, "control_hz", float(hz))
        extra = self.extra_steps
        if isinstance(extra, str) or not isinstance(extra, Sequence):
            raise TypeError(f"DatasetSchema.extra_steps must be a sequence of names, got {extra!r}")
        bad = [e for e in extra if e not in OPTIONAL_STEP_SPECS]
        if bad or len(set(extra)) != len(extra):
            raise ValueError(
                f"DatasetSchema.extra_steps must be distinct names among "
                f"{sorted(OPTIONAL_STEP_SPECS)}, got {list(extra)!r}"
            )
        object.__setattr__(self, "extra_steps", tuple(extra))

    @property
    def step_keys(self) -> tuple[str, ...]:
        """STEP_KEYS and this dataset's optional per-step arrays."""
        return STEP_KEYS + self.extra_steps

    @property
    def num_cameras(self) -> int:
        return len(self.camera_names)

    @property
    def tactile_dim(self) -> int:
        return len(self.tactile_node_names)

    def step_spec(self) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        """Per-step shape (without the time axis) and on-disk dtype of every data/<key>."""
        c, (h, w), p = self.num_cameras, self.image_size, self.num_contacts
        f32 = np.dtype(np.float32)
        return {
            "rgb": ((c, h, w, 3), np.dtype(np.uint8)),
            "proprio": ((self.proprio_dim,), f32),
            "action": ((self.action_dim,), f32),
            "tactile": ((self.tactile_dim,), f32),
            "contact_pos": ((p, 3), f32),
            "contact_force": ((p, 3), f32),
            "contact_mag": ((p,), f32),
            "contact_mask": ((p,), np.dtype(bool)),
            **{k: OPTIONAL_STEP_SPECS[k] for k in self.extra_steps},
        }

    def episode_spec(self) -> dict[str, tuple[tuple[int, ...], Any]]:
        """Per-episode shape and on-disk dtype of every meta/episodes/<key>."""
        c, f64 = self.num_cameras, np.dtype(np.float64)
        return {
            "length": ((), np.dtype(np.int64)),
            "seed": ((), np.dtype(np.int64)),
            "task": ((), str),
            "K": ((c, 3, 3), f64),
            "R": ((c, 3, 3), f64),
            "t": ((c, 3), f64),
            "init_state": ((self.init_state_dim,), f64),
        }

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["camera_names"] = list(self.camera_names)
        d["tactile_node_names"] = list(self.tactile_node_names)
        d["image_size"] = list(self.image_size)
        if self.extra_steps:
            d["extra_steps"] = list(self.extra_steps)
        else:
            del d["extra_steps"]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> DatasetSchema:
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [
            n for n in names if n not in d and n not in ("proprio_dim", "action_dim", "control_hz", "extra_steps")
        ]
        if missing:
            raise ValueError(f"schema dict lacks fields {missing}; got keys {sorted(d)}")
        return cls(**{n: d[n] for n in names if n in d})


def _is_pos_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool) and x > 0


# --------------------------------------------------------------------------------------------
# Atomic file writes


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_file_atomic(path: Path, data: bytes | memoryview) -> None:
    """Writes `data` to `path` so that a crash leaves either the old file or the new one.

    Temp file in the same directory, fsync, os.replace, fsync of the directory.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{uuid.uuid4().hex}{_TMP_SUFFIX}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


class AtomicLocalStore(LocalStore):
    """zarr LocalStore whose every file write is atomic and durable (`_write_file_atomic`)."""

    async def _set(self, key: str, value, exclusive: bool = False) -> None:
        if not self._is_open:
            await self._open()
        self._check_writable()
        path = self.root / key
        if exclusive and path.exists():
            raise FileExistsError(path)
        await asyncio.to_thread(_write_file_atomic, path, value.as_buffer_like())

    def set_sync(self, key: str, value) -> None:
        self._ensure_open_sync()
        self._check_writable()
        _write_file_atomic(self.root / key, value.as_buffer_like())

    async def set_partial_values(self, key_start_values) -> None:
        # In-place partial writes cannot be made atomic; the arrays here never use them.
        raise NotImplementedError("AtomicLocalStore does not write partial values")


def _write_group_attrs(root: Path, group_path: str, attrs: Mapping[str, Any]) -> None:
    """Atomically (re)writes the zarr v3 group metadata at `group_path` with `attrs`."""
    doc = {"attributes": dict(attrs), "zarr_format": 3, "consolidated_metadata": None, "node_type": "group"}
    _write_file_atomic(Path(root) / group_path / "zarr.json", json.dumps(doc, indent=2).encode())


def _read_group_attrs(root: Path, group_path: str) -> dict[str, Any]:
    path = Path(root) / group_path / "zarr.json"
    try:
        with open(path, "rb") as f:
            attrs = json.load(f)["attributes"]
    except FileNotFoundError:
        raise FileNotFoundError(f"dataset {root}: {group_path}/zarr.json is missing (damaged store)") from None
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
        raise ValueError(f"dataset {root}: {group_path}/zarr.json is damaged ({type(e).__name__}: {e})") from None
    if not isinstance(attrs, dict):
        raise ValueError(f"dataset {root}: {group_path}/zarr.json attributes are not an object")
    return attrs


def _check_jsonable(name: str, value) -> None:
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{name} must be JSON-serialisable (no NaN/inf), got {value!r}: {e}") from None


# --------------------------------------------------------------------------------------------
# Validation


def _validate_steps(schema: DatasetSchema, steps: Mapping[str, Any]) -> dict[str, np.ndarray]:
    if not isinstance(steps, Mapping):
        raise TypeError(f"steps must be a dict of arrays, got {type(steps).__name__}")
    keys = schema.step_keys
    missing = [k for k in keys if k not in steps]
    extra = [k for k in steps if k not in keys]
    if missing or extra:
        raise ValueError(f"steps keys: missing {missing}, unexpected {extra}; expected {list(keys)}")
    out, length = {}, None
    for key, (shape, dtype) in schema.step_spec().items():
        x = np.asarray(steps[key])
        if x.ndim != len(shape) + 1 or x.shape[1:] != shape:
            raise ValueError(f"steps[{key!r}] must have shape (T, {', '.join(map(str, shape))}), got {x.shape}")
        if length is None:
            length = x.shape[0]
        elif x.shape[0] != length:
            raise ValueError(f"steps[{key!r}] has {x.shape[0]} steps but steps['rgb'] has {length}")
        if dtype == np.float32:
            if not np.issubdtype(x.dtype, np.floating):
                raise TypeError(f"steps[{key!r}] must be floating point, got dtype {x.dtype}")
            with np.errstate(over="ignore"):
                x = x.astype(np.float32)  # overflow gives inf, refused just below
            _check_finite(f"steps[{key!r}]", x)
        elif x.dtype != dtype:
            raise TypeError(f"steps[{key!r}] must have dtype {dtype}, got {x.dtype}")
        out[key] = np.ascontiguousarray(x)
    if length == 0:
        raise ValueError("steps is an empty episode (T = 0)")
    if (out["contact_mag"] < 0).any():
        bad = np.argwhere(out["contact_mag"] < 0)[0]
        raise ValueError(f"steps['contact_mag'] must be >= 0, got {out['contact_mag'][tuple(bad)]} at {tuple(bad)}")
    return out


def _check_finite(name: str, x: np.ndarray) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name} has {int(bad.sum())} non-finite values, first {x[idx]} at index {idx}")


def _validate_episode_meta(schema: DatasetSchema, meta: Mapping[str, Any], length: int) -> dict[str, Any]:
    if not isinstance(meta, Mapping):
        raise TypeError(f"episode_meta must be a dict, got {type(meta).__name__}")
    required = [k for k in EPISODE_KEYS if k != "task"]
    missing = [k for k in required if k not in meta]
    extra = [k for k in meta if k not in EPISODE_KEYS]
    if missing or extra:
        raise ValueError(f"episode_meta keys: missing {missing}, unexpected {extra}; expected {list(EPISODE_KEYS)}")
    task = meta.get("task", schema.task)
    if task != schema.task:
        raise ValueError(f"episode_meta['task'] = {task!r} does not match the dataset task {schema.task!r}")
    seed = meta["seed"]
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"episode_meta['seed'] must be an int, got {seed!r}")
    if not -(2**63) <= int(seed) < 2**63:
        raise ValueError(f"episode_meta['seed'] must fit int64, got {seed}")
    spec = schema.episode_spec()
    out: dict[str, Any] = {"length": np.int64(length), "seed": np.int64(seed), "task": task}
    for key in ("K", "R", "t", "init_state"):
        shape, dtype = spec[key]
        x = np.asarray(meta[key])
        if x.shape != shape:
            raise ValueError(f"episode_meta[{key!r}] must have shape {shape}, got {x.shape}")
        if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
            raise TypeError(f"episode_meta[{key!r}] must be numeric, got dtype {x.dtype}")
        x = x.astype(dtype)
        _check_finite(f"episode_meta[{key!r}]", x)
        out[key] = x
    k = out["K"]
    if not np.allclose(k[:, 2], [0.0, 0.0, 1.0]) or (k[:, 1, 0] != 0).any():
        raise ValueError(f"episode_meta['K'] must be [[fx,s,cx],[0,fy,cy],[0,0,1]] per camera, got {k.tolist()}")
    if (k[:, 0, 0] <= 0).any() or (k[:, 1, 1] <= 0).any():
        raise ValueError(f"episode_meta['K'] focal lengths must be > 0, got fx={k[:, 0, 0]}, fy={k[:, 1, 1]}")
    r = out["R"]
    orth_err = np.abs(r @ np.swapaxes(r, -1, -2) - np.eye(3)).max(axis=(-1, -2))
    det = np.linalg.det(r)
    if (orth_err > 1e-5).any() or (np.abs(det - 1.0) > 1e-5).any():
        raise ValueError(
            f"episode_meta['R'] must be rotations (R R^T = I, det +1); max |R R^T - I| per camera "
            f"{orth_err.tolist()}, det {det.tolist()}"
        )
    return out


# --------------------------------------------------------------------------------------------
# Writer


def _chunk_len(step_shape: tuple[int, ...], dtype: np.dtype, chunk_bytes: int) -> int:
    per_step = max(1, int(np.prod(step_shape, dtype=np.int64)) * np.dtype(dtype).itemsize)
    return int(np.clip(chunk_bytes // per_step, 1, 4096))


def _create_store(
    path: Path, schema: DatasetSchema, metadata: Mapping[str, Any], chunk_bytes: int, replace: bool = False
) -> None:
    """Builds an empty dataset in a temp directory and renames it to `path` (atomic).

    With replace=True an existing dataset at `path` is moved aside only once the new one is
    complete, and removed after the rename.
    """
    tmp = path.with_name(f"{path.name}.{uuid.uuid4().hex}{_TMP_SUFFIX}")
    root = zarr.open_group(store=AtomicLocalStore(tmp), mode="w-")
    attrs = {"format": FORMAT, "format_version": FORMAT_VERSION, **schema.to_dict(), "metadata": dict(metadata)}
    root.attrs.update(attrs)
    checked = [ZstdCodec(level=0), Crc32cCodec()]  # zarr's default compression, then a checksum
    for key, (shape, dtype) in schema.step_spec().items():
        root.create_array(
            f"data/{key}",
            shape=(0, *shape),
            dtype=dtype,
            chunks=(_chunk_len(shape, dtype, chunk_bytes), *shape),
            compressors=checked,
        )
    for key, (shape, dtype) in schema.episode_spec().items():
        root.create_array(
            f"meta/episodes/{key}", shape=(0, *shape), dtype=dtype, chunks=(64, *shape), compressors=checked
        )
    # One uncompressed value per chunk: the chunk bytes of episode i are `int64(end_i)` little-endian,
    # which `DatasetWriter._sync_episode_ends` writes before growing the shape.
    root.create_array(
        _ENDS_PATH,
        shape=(0,),
        dtype=np.int64,
        chunks=(1,),
        compressors=None,
        chunk_key_encoding={"name": "default", "separator": "/"},
    )
    _write_group_attrs(tmp, _COMMIT_GROUP, {"episode_ends": [], "seeds": [], "schema_sha256": _schema_sha256(schema)})
    _fsync_dir(tmp)
    old = None
    if replace and path.exists():
        old = path.with_name(f"{path.name}.{uuid.uuid4().hex}.old{_TMP_SUFFIX}")
        os.rename(path, old)
    os.rename(tmp, path)  # fails if `path` appeared meanwhile; never replaces data
    _fsync_dir(path.parent)
    if old is not None:
        shutil.rmtree(old)


def _acquire_lock(path: Path):
    """Exclusive advisory lock on `<path>.lock` (a sibling file), released when the process dies.

    Two writers appending to one dataset would interleave their episodes; the second is refused.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    f = open(path.with_name(path.name + ".lock"), "a+b")
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise RuntimeError(f"dataset {path} is open for writing by another DatasetWriter (lock {f.name})") from None
    return f


def _schema_sha256(schema: DatasetSchema) -> str:
    return hashlib.sha256(json.dumps(schema.to_dict(), sort_keys=True).encode()).hexdigest()


def _read_schema(attrs: Mapping[str, Any], path) -> DatasetSchema:
    if attrs.get("format") != FORMAT:
        raise ValueError(f"{path} is not an rgbs_jax dataset (root attribute format = {attrs.get('format')!r})")
    if attrs.get("format_version") not in READABLE_VERSIONS:
        raise ValueError(
            f"{path} has format_version {attrs.get('format_version')!r}; this code reads "
            f"{' and '.join(map(str, READABLE_VERSIONS))}"
        )
    try:
        schema = DatasetSchema.from_dict(attrs)
    except (ValueError, TypeError, KeyError) as e:
        raise ValueError(f"{path}/zarr.json: the schema in the root attributes is invalid ({e})") from None
    rec = _read_group_attrs(Path(path), _COMMIT_GROUP)
    if "schema_sha256" in rec and rec["schema_sha256"] != _schema_sha256(schema):
        raise ValueError(
            f"{path}: the schema in zarr.json does not match the checksum in {_COMMIT_GROUP}/zarr.json "
            f"(one of the two files is damaged or was edited)"
        )
    return schema


def _open_root(path: Path, store) -> zarr.Group:
    try:
        return zarr.open_group(store=store, mode="r" if store.read_only else "r+")
    except Exception as e:  # noqa: BLE001  zarr raises many types on a damaged zarr.json
        raise ValueError(f"dataset {path}: zarr.json is damaged ({type(e).__name__}: {e})") from None


def _read_array(path: Path, root, name: str, rows: int, version: int = FORMAT_VERSION) -> np.ndarray:
    """root[name][:rows], a damaged chunk or array metadata raised as ValueError naming the array
    (from version 2 on, also a missing chunk file: every chunk is written)."""
    try:
        arr = root[name]
        if version >= 2 and rows:
            n = -(-rows // arr.chunks[0])
            tail = "/0" * (arr.ndim - 1)
            missing = [i for i in range(n) if not (path / name / f"c/{i}{tail}").is_file()]
            if missing:
                raise ValueError(f"chunk files {[f'c/{i}{tail}' for i in missing[:3]]} are missing")
        out = arr[:rows]
    except Exception as e:  # noqa: BLE001  codecs / zarr raise many types on damaged data
        raise ValueError(f"dataset {path}: {name} is damaged ({type(e).__name__}: {e})") from None
    if out.shape[0] != rows:
        raise ValueError(f"dataset {path}: {name} has {out.shape[0]} rows but {rows} are committed (damaged store)")
    return out


def _read_commit(path: Path) -> tuple[list[int], list[int]]:
    rec = _read_group_attrs(path, _COMMIT_GROUP)
    try:
        ends, seeds = [int(e) for e in rec["episode_ends"]], [int(s) for s in rec["seeds"]]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{path}: corrupt commit record {rec!r}") from None
    if len(ends) != len(seeds) or any(b <= a for a, b in zip([0] + ends, ends)):
        raise ValueError(f"{path}: corrupt commit record {rec!r}")
    return ends, seeds


class DatasetWriter:
    """Appends whole episodes to a dataset; resumes a killed collection without corruption.

    Args:
      path: dataset directory (created if missing, for mode "a" or "x").
      schema: what the dataset holds; must equal the stored schema when appending.
      metadata: JSON-able dict stored in the root attributes ("metadata"). On append, keys present
        in both the stored and the given metadata must agree; new keys are added.
      mode: "a" create or append; "x" create, refuse if it exists; "w" create, replacing an
        existing dataset (the old one is removed only after the new one exists).
      chunk_bytes: target uncompressed chunk size [bytes] of data/<key> arrays (time-chunked).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        schema: DatasetSchema,
        metadata: Mapping[str, Any] | None = None,
        mode: str = "a",
        chunk_bytes: int = 1 << 20,
    ):
        if not isinstance(schema, DatasetSchema):
            raise TypeError(f"schema must be a DatasetSchema, got {type(schema).__name__}")
        if mode not in ("a", "x", "w"):
            raise ValueError(f"mode must be 'a', 'x' or 'w', got {mode!r}")
        if not _is_pos_int(chunk_bytes):
            raise ValueError(f"chunk_bytes must be a positive int, got {chunk_bytes!r}")
        metadata = {} if metadata is None else metadata
        if not isinstance(metadata, Mapping):
            raise TypeError(f"metadata must be a dict, got {type(metadata).__name__}")
        _check_jsonable("metadata", dict(metadata))
        self.path = Path(path)
        self.schema = schema
        if self.path.exists() and mode == "x":
            raise FileExistsError(f"dataset {self.path} exists (mode='x')")
        self._lock = _acquire_lock(self.path)
        try:
            # leftovers of a creation or replacement killed midway (we hold the lock: none is live)
            for tmp in self.path.parent.glob(f"{self.path.name}.*{_TMP_SUFFIX}"):
                shutil.rmtree(tmp, ignore_errors=True)
            if mode == "w" or not self.path.exists():
                _create_store(self.path, schema, metadata, chunk_bytes, replace=mode == "w")
            self._open(schema, metadata)
        except BaseException:
            self._lock.close()
            raise

    def _open(self, schema: DatasetSchema, metadata: Mapping[str, Any]) -> None:
        self._root = _open_root(self.path, AtomicLocalStore(self.path))
        stored = _read_schema(dict(self._root.attrs), self.path)
        self._schema_sha256 = _read_group_attrs(self.path, _COMMIT_GROUP).get("schema_sha256")
        if stored != schema:
            diff = {
                f.name: (getattr(stored, f.name), getattr(schema, f.name))
                for f in dataclasses.fields(schema)
                if getattr(stored, f.name) != getattr(schema, f.name)
            }
            raise ValueError(f"schema does not match dataset {self.path}: (stored, given) = {diff}")
        self._merge_metadata(metadata)
        self._ends, self._seeds = _read_commit(self.path)
        self._recover()

    # -- public --------------------------------------------------------------------------------

    @property
    def num_episodes(self) -> int:
        return len(self._ends)

    @property
    def num_frames(self) -> int:
        return self._ends[-1] if self._ends else 0

    @property
    def committed_seeds(self) -> frozenset[int]:
        return frozenset(self._seeds)

    @property
    def episode_ends(self) -> np.ndarray:
        return np.asarray(self._ends, dtype=np.int64)

    def append_episode(self, steps: Mapping[str, Any], episode_meta: Mapping[str, Any]) -> int:
        """Validates and appends one whole episode; returns its index.

        Args:
          steps: {key: array (T, ...)} for every key of `schema.step_keys`, shapes from
            `schema.step_spec()`; floats of any precision are stored as float32.
          episode_meta: {"K": (C, 3, 3), "R": (C, 3, 3), "t": (C, 3), "seed": int,
            "init_state": (D,), "task": str (optional, must equal schema.task)}.

        Raises:
          ValueError/TypeError: bad input; nothing is written.
        """
        steps = _validate_steps(self.schema, steps)
        length = int(steps["rgb"].shape[0])
        meta = _validate_episode_meta(self.schema, episode_meta, length)
        seed = int(meta["seed"])
        if seed in self._seeds:
            raise ValueError(f"episode_meta['seed'] = {seed} is already committed (episode {self._seeds.index(seed)})")
        n0, e = self.num_frames, self.num_episodes
        try:
            with zarr.config.set({"array.write_empty_chunks": True}):
                self._write_rows(steps, meta, n0, e)
            ends, seeds = self._ends + [n0 + length], self._seeds + [seed]
            rec = {"episode_ends": ends, "seeds": seeds}
            if self._schema_sha256 is not None:
                rec["schema_sha256"] = self._schema_sha256
            _write_group_attrs(self.path, _COMMIT_GROUP, rec)  # COMMIT
        except BaseException:
            # a failed write (disk full, interrupt) leaves the committed store; the record on disk
            # says whether this episode got committed before the failure
            self._ends, self._seeds = _read_commit(self.path)
            self._recover()
            raise
        self._ends, self._seeds = ends, seeds
        self._sync_episode_ends()
        return e

    def _write_rows(self, steps, meta, n0: int, e: int) -> None:
        for key, x in steps.items():
            arr = self._root[f"data/{key}"]
            arr.resize((n0 + x.shape[0], *arr.shape[1:]))
            arr[n0:] = x
        for key in _EPISODE_ARRAYS:
            arr = self._root[f"meta/episodes/{key}"]
            arr.resize((e + 1, *arr.shape[1:]))
            arr[e] = meta[key]

    def close(self) -> None:
        """Releases the dataset (its lock); committed episodes need no close to be safe."""
        self._root.store.close()
        self._lock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- private -------------------------------------------------------------------------------

    def _merge_metadata(self, metadata: Mapping[str, Any]) -> None:
        stored = dict(self._root.attrs.get("metadata", {}))
        clash = {k: (stored[k], v) for k, v in metadata.items() if k in stored and stored[k] != v}
        if clash:
            raise ValueError(f"metadata disagrees with dataset {self.path}: (stored, given) = {clash}")
        new = {k: v for k, v in metadata.items() if k not in stored}
        if new:
            self._root.attrs["metadata"] = {**stored, **new}

    def _recover(self) -> None:
        """Truncates every array to the commit record and repairs meta/episode_ends."""
        n, e = self.num_frames, self.num_episodes
        for key in self.schema.step_keys:
            self._truncate(f"data/{key}", n)
        for key in _EPISODE_ARRAYS:
            self._truncate(f"meta/episodes/{key}", e)
        ends = self._root[_ENDS_PATH]
        if ends.shape[0] > e or (ends.shape[0] and not np.array_equal(ends[:], self._ends[: ends.shape[0]])):
            ends.resize((0,))
        self._sync_episode_ends()
        for tmp in self.path.rglob(f"*{_TMP_SUFFIX}"):
            tmp.unlink(missing_ok=True)

    def _truncate(self, name: str, length: int) -> None:
        arr = self._root[name]
        if arr.shape[0] < length:
            raise ValueError(f"{self.path}: {name} has {arr.shape[0]} rows but {length} are committed (corrupt store)")
        if arr.shape[0] > length:
            arr.resize((length, *arr.shape[1:]))

    def _sync_episode_ends(self) -> None:
        arr = self._root[_ENDS_PATH]
        for i in range(arr.shape[0], len(self._ends)):
            # The chunk first (beyond the shape, invisible), then the shape: never a bogus value.
            raw = np.asarray([self._ends[i]], dtype="<i8").tobytes()
            _write_file_atomic(self.path / _ENDS_PATH / "c" / str(i), raw)
            arr.resize((i + 1,))


# --------------------------------------------------------------------------------------------
# Reader


class Dataset(NamedTuple):
    """A dataset in host memory.

    Attributes:
      data: {key: np.ndarray (N, ...)} for every key loaded (default: the schema's `step_keys`;
        shapes: DatasetSchema.step_spec).
      episode_ends: (E,) int64 cumulative ends.
      episodes: {"length", "seed": (E,) int64, "task": (E,) str, "K", "R": (E, C, 3, 3) float64,
        "t": (E, C, 3) float64, "init_state": (E, D) float64}.
      schema: the DatasetSchema.
      metadata: the collector's metadata dict.
    """

    data: dict[str, np.ndarray]
    episode_ends: np.ndarray
    episodes: dict[str, np.ndarray]
    schema: DatasetSchema
    metadata: dict[str, Any]

    @property
    def num_episodes(self) -> int:
        return int(self.episode_ends.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.episode_ends[-1]) if self.num_episodes else 0

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)

    def episode(self, i: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(steps, meta) of episode i, as given to DatasetWriter.append_episode."""
        if not 0 <= i < self.num_episodes:
            raise IndexError(f"episode index {i} out of range [0, {self.num_episodes})")
        a, b = int(self.episode_starts[i]), int(self.episode_ends[i])
        steps = {k: v[a:b] for k, v in self.data.items()}
        meta = {k: v[i] for k, v in self.episodes.items()}
        meta["seed"], meta["length"], meta["task"] = int(meta["seed"]), int(meta["length"]), str(meta["task"])
        return steps, meta


class DatasetReader:
    """Read-only view of a dataset; sees committed episodes only.

    Args:
      path: dataset directory.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not (self.path / "zarr.json").exists():
            raise FileNotFoundError(f"no dataset at {self.path}")
        self._root = _open_root(self.path, LocalStore(self.path, read_only=True))
        attrs = dict(self._root.attrs)
        self.schema = _read_schema(attrs, self.path)
        self.format_version = int(attrs["format_version"])
        self.metadata = dict(attrs.get("metadata", {}))
        ends, seeds = _read_commit(self.path)
        self.episode_ends = np.asarray(ends, dtype=np.int64)
        self.seeds = np.asarray(seeds, dtype=np.int64)

    @property
    def num_episodes(self) -> int:
        return int(self.episode_ends.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.episode_ends[-1]) if self.num_episodes else 0

    def array(self, key: str) -> np.ndarray:
        """data/<key> over the committed frames, (N, ...)."""
        if key not in self.schema.step_keys:
            raise KeyError(f"unknown data key {key!r}; this dataset's keys are {list(self.schema.step_keys)}")
        return _read_array(self.path, self._root, f"data/{key}", self.num_frames, self.format_version)

    def rows(self, key: str, start: int, stop: int) -> np.ndarray:
        """data/<key>[start:stop] of the committed frames (one episode at a time, memory-bounded)."""
        if key not in self.schema.step_keys:
            raise KeyError(f"unknown data key {key!r}; this dataset's keys are {list(self.schema.step_keys)}")
        if not 0 <= start <= stop <= self.num_frames:
            raise IndexError(f"rows [{start}, {stop}) outside the committed frames [0, {self.num_frames})")
        try:
            out = self._root[f"data/{key}"][start:stop]
        except Exception as e:  # noqa: BLE001  codecs / zarr raise many types on damaged data
            raise ValueError(f"dataset {self.path}: data/{key} is damaged ({type(e).__name__}: {e})") from None
        if out.shape[0] != stop - start:
            raise ValueError(f"dataset {self.path}: data/{key} has fewer rows than committed (damaged store)")
        return out

    def load(self, keys: Sequence[str] | None = None) -> Dataset:
        """Loads committed episodes into host memory (all of the schema's `step_keys` unless `keys`
        is given)."""
        keys = self.schema.step_keys if keys is None else tuple(keys)
        data = {k: self.array(k) for k in keys}
        e = self.num_episodes
        episodes = {
            k: _read_array(self.path, self._root, f"meta/episodes/{k}", e, self.format_version) for k in _EPISODE_ARRAYS
        }
        if not np.array_equal(episodes["seed"], self.seeds) or not np.array_equal(
            np.cumsum(episodes["length"]), self.episode_ends
        ):
            raise ValueError(f"{self.path}: meta/episodes disagrees with the commit record (corrupt store)")
        return Dataset(data, self.episode_ends.copy(), episodes, self.schema, self.metadata)


def load_dataset(path: str | os.PathLike, keys: Sequence[str] | None = None) -> Dataset:
    """Loads the committed episodes of the dataset at `path` (see DatasetReader.load)."""
    return DatasetReader(path).load(keys)
