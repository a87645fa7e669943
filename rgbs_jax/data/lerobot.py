"""LeRobot v3 datasets: export ours (parquet + H.264 mp4), import theirs into our zarr store.

    python -m rgbs_jax.data.lerobot export --dataset data/pick_place.zarr --out data/pick_place_lerobot
    python -m rgbs_jax.data.lerobot import --src data/pick_place_lerobot --out data/pick_place_back.zarr
    python -m rgbs_jax.data.lerobot import --src REAL_DIR --out real.zarr --task pick_place \\
        --saliency nodes --cameras cameras.json
    python -m rgbs_jax.data.lerobot nodes --dataset data/pick_place.zarr --out data/pick_place_nodes.zarr

Layout written (LeRobotDataset v3.0, `lerobot.datasets.lerobot_dataset.CODEBASE_VERSION`; paths
and field names as `lerobot/datasets/utils.py` defines them)::

    meta/info.json                                codebase_version "v3.0", fps, totals, paths,
                                                  features {key: {dtype, shape, names[, info]}}
    meta/stats.json                               {key: {min, max, mean, std, count, q01 .. q99}}
    meta/tasks.parquet                            task (pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet      one row per episode: episode_index, tasks,
                                                  length, data/chunk_index, data/file_index,
                                                  dataset_from_index, dataset_to_index,
                                                  videos/<key>/{chunk_index, file_index,
                                                  from_timestamp, to_timestamp},
                                                  meta/episodes/{chunk_index, file_index},
                                                  stats/<key>/<stat>, and ours: rgbs_jax/seed,
                                                  rgbs_jax/init_state, cameras/<cam>/{K, R, t}
    data/chunk-000/file-000.parquet               one row per frame: observation.state (22),
                                                  observation.tactile (44), action (22),
                                                  timestamp, frame_index, episode_index, index,
                                                  task_index
    videos/observation.images.<cam>/chunk-000/file-000.mp4
                                                  the episodes one after the other (H.264,
                                                  yuv420p, frame i of the file at i / fps)
    meta/rgbs_jax/dataset.json                    our schema and collector metadata
    meta/rgbs_jax/contacts/chunk-000/file-000.parquet
                                                  dense contacts, one row per frame (index,
                                                  contact_pos (P, 3), contact_force (P, 3),
                                                  contact_mag (P), contact_mask (P)); files
                                                  split like data/

Features: `observation.images.<camera>` (video, (H, W, 3), names height/width/channels),
`observation.state` = our proprio (22 joint positions [rad], names `JOINT_NAMES`),
`observation.tactile` (44 node readings [N], names `TACTILE_NODE_NAMES`), `action` (22 commanded
joint targets [rad], names `JOINT_NAMES`), and LeRobot's default `timestamp` (frame_index / fps),
`frame_index`, `episode_index`, `index`, `task_index`. Files roll over at LeRobot's defaults
(100 MB of parquet, 200 MB of mp4, 1000 files a chunk), at episode boundaries as LeRobot does.

Statistics follow `lerobot.datasets.compute_stats`: per episode (the `stats/...` columns) and
aggregated into stats.json with its count-weighted formulas (mean, the parallel-variance std, min,
max, and quantiles as the count-weighted mean of the episodes' quantiles), with its estimators:
quantiles from 5000-bin histograms (RunningQuantileStats), image statistics per channel in [0, 1],
shape (3, 1, 1), of the frames before encoding, on LeRobot's sample of an episode's frames
(`sample_indices`: all of an episode under 100 frames, ~T^0.75 of a longer one). The image
statistics are computed in floating point: lerobot 0.4.4 squares the uint8 samples in uint8 and
writes a wrong image std (huggingface/lerobot#3682, fixed by #3697). Later LeRobot releases
(#3804) aggregate quantiles as conservative bounds (min of the episodes' q01..q50, max of q90..q99)
instead of 0.4.4's count-weighted mean followed here.

Import reads any LeRobot v3.0 dataset with `observation.state` (22), `observation.tactile` and
`action` (22) and at least one video camera. Dense contacts come from our side files when the
dataset is one of our exports; a real dataset has none, and `--saliency nodes` then stores the 44
tactile nodes as the contact slots (P = 44): positions by forward kinematics from
`observation.state` (paper Eq. 2), magnitudes the readings (clipped at 0), all slots active, force
vectors zero (unknown from scalar readings; training reads positions, magnitudes and the mask
only). The trainer's `window_saliency` over these slots equals `observation.node_saliency` (the
exported artifact's and the robot runtime's rendering) for the same frames. Camera calibration
(K, R, t per camera; OpenCV convention, world -> camera, pixel centres at integers) comes from the
episodes' `cameras/...` columns or from `--cameras FILE.json` ({camera: {"K", "R", "t"}}).

Every output is built in a sibling temp directory and renamed into place when whole; an existing
output is replaced only with `overwrite=True` (`--overwrite`); one writer of an output at a time
(the advisory lock `<out>.lock`, as storage.DatasetWriter's).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import uuid
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.robot import constants as rc
from rgbs_jax.data import storage

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # lerobot.datasets.utils.DEFAULT_CHUNK_SIZE: files per chunk directory
DATA_FILES_SIZE_IN_MB = 100  # DEFAULT_DATA_FILE_SIZE_IN_MB
VIDEO_FILES_SIZE_IN_MB = 200  # DEFAULT_VIDEO_FILE_SIZE_IN_MB
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
_CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
EPISODES_PATH = EPISODES_DIR + "/" + _CHUNK_FILE + ".parquet"
DATA_PATH = "data/" + _CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + _CHUNK_FILE + ".mp4"
EXTRAS_PATH = "meta/rgbs_jax/dataset.json"
CONTACTS_DIR = "meta/rgbs_jax/contacts"
CONTACTS_PATH = CONTACTS_DIR + "/" + _CHUNK_FILE + ".parquet"
EXTRAS_FORMAT = "rgbs_jax.lerobot_extras"
EXTRAS_VERSION = 1

STATE_KEY = "observation.state"
TACTILE_KEY = "observation.tactile"
ACTION_KEY = "action"
IMAGE_PREFIX = "observation.images."
CONTACT_KEYS = ("contact_pos", "contact_force", "contact_mag", "contact_mask")
# lerobot.datasets.utils.DEFAULT_FEATURES
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # lerobot.datasets.compute_stats.DEFAULT_QUANTILES
QUANTILE_KEYS = tuple(f"q{int(q * 100):02d}" for q in QUANTILES)
TIMESTAMP_TOLERANCE_S = 1e-4  # LeRobotDataset's default tolerance_s
SALIENCY_SOURCES = ("auto", "contacts", "nodes")
_TMP_SUFFIX = ".rgbs-tmp"


def image_key(camera: str) -> str:
    """LeRobot's feature key of a camera: observation.images.<camera>."""
    return IMAGE_PREFIX + camera


# --------------------------------------------------------------------------------------------
# Statistics (lerobot.datasets.compute_stats)


def _quantile_stats(batch: np.ndarray) -> dict[str, np.ndarray]:
    """lerobot.datasets.compute_stats.get_feature_stats of (N, D) values (one RunningQuantileStats
    update): min, max, mean, std, and quantiles from 5000-bin histograms between min and max."""
    batch = np.asarray(batch, np.float64)
    if batch.shape[0] < 2:  # LeRobot's _compute_basic_stats: quantiles are the mean
        out = {"min": batch.min(0), "max": batch.max(0), "mean": batch.mean(0), "std": batch.std(0)}
        return {**out, **{k: out["mean"].copy() for k in QUANTILE_KEYS}}
    lo, hi = batch.min(0), batch.max(0)
    mean = batch.mean(0)
    out = {"min": lo, "max": hi, "mean": mean, "std": np.sqrt(np.maximum(0.0, (batch**2).mean(0) - mean**2))}
    qs = {k: np.empty(batch.shape[1]) for k in QUANTILE_KEYS}
    n = batch.shape[0]
    for d in range(batch.shape[1]):
        edges = np.linspace(lo[d] - 1e-10, hi[d] + 1e-10, _NUM_QUANTILE_BINS + 1)
        cum = np.cumsum(np.histogram(batch[:, d], bins=edges)[0])
        for k, q in zip(QUANTILE_KEYS, QUANTILES):
            target = q * n
            i = int(np.searchsorted(cum, target))
            if i == 0:
                v = edges[0]
            elif i >= len(cum):
                v = edges[-1]
            else:
                before, inside = cum[i - 1], cum[i] - cum[i - 1]
                v = edges[i] if inside == 0 else edges[i] + (target - before) / inside * (edges[i + 1] - edges[i])
            qs[k][d] = v
    return {**out, **qs}


_NUM_QUANTILE_BINS = 5000  # RunningQuantileStats' default


def vector_stats(x: np.ndarray) -> dict[str, np.ndarray]:
    """One episode's statistics of a (T, D) or (T,) feature, as compute_episode_stats writes them.

    A (T,) feature (timestamp, index, ...) gets (1,)-shaped statistics, a (T, D) one (D,)-shaped;
    count is [T]; the quantiles are LeRobot's histogram estimates (`_quantile_stats`).
    """
    x = np.asarray(x, np.float64)
    st = _quantile_stats(x.reshape(x.shape[0], -1))
    return {
        "min": st["min"],
        "max": st["max"],
        "mean": st["mean"],
        "std": st["std"],
        "count": np.array([x.shape[0]], np.int64),
        **{k: st[k] for k in QUANTILE_KEYS},
    }


def sample_indices(length: int) -> list[int]:
    """The frames of an episode LeRobot computes image statistics on (compute_stats.sample_indices)."""
    num = min(length, 100) if length < 100 else max(100, min(int(length**0.75), 10_000))
    return np.round(np.linspace(0, length - 1, num)).astype(int).tolist()


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel statistics of (T, H, W, 3) uint8 frames in [0, 1], shapes (3, 1, 1), as
    compute_episode_stats computes them from the frames before encoding: on the frames of
    `sample_indices` (all of an episode under 100 frames), images of 300 px or more subsampled by
    int(side / 150); count is the number of sampled frames."""
    x = np.asarray(frames)
    if x.dtype != np.uint8 or x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f"image_stats expects (T, H, W, 3) uint8 frames, got {x.shape} {x.dtype}")
    x = x[sample_indices(x.shape[0])]
    h, w = x.shape[1:3]
    if max(h, w) >= 300:  # compute_stats.auto_downsample_height_width
        f = int(w / 150) if w > h else int(h / 150)
        x = x[:, ::f, ::f]
    st = _quantile_stats(x.reshape(-1, 3))
    out = {k: (np.asarray(st[k]) / 255.0).reshape(3, 1, 1) for k in ("min", "max", "mean", "std", *QUANTILE_KEYS)}
    out["count"] = np.array([x.shape[0]], np.int64)
    return {k: out[k] for k in ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)}


def aggregate_stats(stats_list: Sequence[Mapping[str, Mapping[str, np.ndarray]]]) -> dict[str, dict[str, np.ndarray]]:
    """Episodes' statistics -> the dataset's (lerobot.datasets.compute_stats.aggregate_stats)."""
    keys = []
    for s in stats_list:
        keys += [k for k in s if k not in keys]
    out = {}
    for key in keys:
        fts = [s[key] for s in stats_list if key in s]
        means = np.stack([f["mean"] for f in fts])
        variances = np.stack([f["std"] ** 2 for f in fts])
        counts = np.stack([f["count"] for f in fts]).astype(np.float64)
        total = counts.sum(axis=0)
        while counts.ndim < means.ndim:
            counts = counts[..., None]
        mean = (means * counts).sum(0) / total
        var = ((variances + (means - mean) ** 2) * counts).sum(0) / total
        agg = {
            "min": np.min(np.stack([f["min"] for f in fts]), 0),
            "max": np.max(np.stack([f["max"] for f in fts]), 0),
            "mean": mean,
            "std": np.sqrt(var),
            "count": total.astype(np.int64),
        }
        for q in QUANTILE_KEYS:
            if all(q in f for f in fts):
                agg[q] = (np.stack([f[q] for f in fts]) * counts).sum(0) / total
        out[key] = agg
    return out


def _stats_to_json(stats: Mapping[str, Mapping[str, np.ndarray]]) -> dict:
    return {k: {s: np.asarray(v).tolist() for s, v in ft.items()} for k, ft in stats.items()}


# --------------------------------------------------------------------------------------------
# Output directories


def check_out_dir(out: str | os.PathLike, overwrite: bool, what: str) -> Path:
    """The output directory `out` of a writer (`what` names it in errors), checked before any work:
    it must not exist unless `overwrite`, must be a directory if it does, and its parent must be
    writable; an old output left aside by a killed replacement is put back first. Build it with
    `published`."""
    path = Path(out)
    # an old output moved aside by a replacement killed between its two renames is put back
    aside = sorted(path.parent.glob(f".{path.name}.*.old{_TMP_SUFFIX}"))
    if aside and not path.exists():
        os.replace(aside[0], path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{what} {str(path)!r} exists; pass overwrite=True (--overwrite) to replace it")
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} {str(path)!r} exists and is not a directory")
    parent = path.parent if str(path.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{what} {str(path)!r}: its directory {str(parent)!r} is not writable")
    return path


def _temp_sibling(path: Path) -> Path:
    """A fresh temp directory name beside path; the caller holds path's lock (`_locked`), so
    leftovers of a killed run are nobody's and are removed."""
    for old in path.parent.glob(f".{path.name}.*{_TMP_SUFFIX}"):
        shutil.rmtree(old, ignore_errors=True)
    return path.parent / f".{path.name}.{uuid.uuid4().hex}{_TMP_SUFFIX}"


def _locked(path: Path):
    """The advisory lock `<path>.lock` of storage.DatasetWriter: one writer of an output at a time."""
    return storage._acquire_lock(path)  # pylint: disable=protected-access


def _fsync_tree(root: Path) -> None:
    """fsync of every file and directory under root (durable before the rename publishes it)."""
    for d, _, files in os.walk(root):
        for name in files:
            fd = os.open(os.path.join(d, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        storage._fsync_dir(Path(d))  # pylint: disable=protected-access


def _move_into_place(tmp: Path, path: Path) -> None:
    """Renames the finished tmp to path (after an fsync of its files); an existing path is
    removed only after the rename of tmp."""
    _fsync_tree(tmp)
    if path.exists():
        old = path.parent / f".{path.name}.{uuid.uuid4().hex}.old{_TMP_SUFFIX}"
        os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, path)
    storage._fsync_dir(path.parent)  # pylint: disable=protected-access


@contextlib.contextmanager
def published(path: Path) -> Iterator[Path]:
    """Builds an output in a fresh temp sibling of `path` under path's lock (`_locked`): yields the
    temp directory; when the block ends without error it moves it into place (`_move_into_place`),
    on any error (a kill's KeyboardInterrupt included) it removes it, leaving `path` as it was."""
    lock = _locked(path)
    tmp = _temp_sibling(path)
    try:
        yield tmp
        Path(f"{tmp}.lock").unlink(missing_ok=True)  # storage.DatasetWriter's lock of the temp store
        _move_into_place(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        Path(f"{tmp}.lock").unlink(missing_ok=True)
        raise
    finally:
        lock.close()


def _write_json(path: Path, doc: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        json.dump(doc, f, indent=4, ensure_ascii=False, allow_nan=False)


# --------------------------------------------------------------------------------------------
# Parquet helpers


def _fixed_list(x: np.ndarray):
    """(N, d1, ..., dk) array -> nested pyarrow FixedSizeListArray of N rows."""
    import pyarrow as pa  # pylint: disable=import-outside-toplevel

    x = np.ascontiguousarray(x)
    arr = pa.array(x.reshape(-1))
    for d in reversed(x.shape[1:]):
        arr = pa.FixedSizeListArray.from_arrays(arr, int(d))
    return arr


def _column(table, name: str, where: str) -> Any:
    if name not in table.column_names:
        raise ValueError(f"{where}: column {name!r} is missing (columns: {table.column_names})")
    return table.column(name)


def _list_column(table, name: str, shape: tuple[int, ...], dtype, where: str) -> np.ndarray:
    """A (fixed-size or variable) list column -> (N, *shape) array, shape checked."""
    import pyarrow as pa  # pylint: disable=import-outside-toplevel

    col = _column(table, name, where).combine_chunks()
    n = len(col)
    arr = col
    for _ in shape:
        if not (
            pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type) or pa.types.is_large_list(arr.type)
        ):
            raise ValueError(f"{where}: column {name!r} has type {col.type}, expected a list of shape {shape}")
        arr = arr.flatten()
    flat = arr.to_numpy(zero_copy_only=False)
    if flat.size != n * int(np.prod(shape)):
        raise ValueError(
            f"{where}: column {name!r} has {flat.size} values in {n} rows, expected shape "
            f"(N, {', '.join(map(str, shape))})"
        )
    return flat.reshape(n, *shape).astype(dtype)


def _write_tasks(path: Path, tasks: Sequence[str]) -> None:
    """meta/tasks.parquet as LeRobot writes it: pandas DataFrame {"task_index"} indexed by task."""
    import pyarrow as pa  # pylint: disable=import-outside-toplevel
    import pyarrow.parquet as pq  # pylint: disable=import-outside-toplevel

    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    schema = pa.schema(
        [("task_index", pa.int64()), ("task", pa.string())], metadata={b"pandas": json.dumps(pandas_meta).encode()}
    )
    table = pa.Table.from_arrays(
        [pa.array(range(len(tasks)), pa.int64()), pa.array(list(tasks), pa.string())], schema=schema
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _read_tasks(path: Path) -> list[str]:
    """Task strings by task_index from meta/tasks.parquet (the pandas index column of any name)."""
    import pyarrow.parquet as pq  # pylint: disable=import-outside-toplevel

    table = pq.read_table(path)
    where = str(path)
    idx = _column(table, "task_index", where).to_numpy()
    names = [c for c in table.column_names if c != "task_index"]
    if len(names) != 1:
        raise ValueError(f"{where}: expected the columns task_index and one task column, got {table.column_names}")
    tasks = table.column(names[0]).to_pylist()
    out = [None] * len(tasks)
    for i, t in zip(idx, tasks):
        if not 0 <= int(i) < len(tasks) or out[int(i)] is not None:
            raise ValueError(f"{where}: task_index values {idx.tolist()} are not 0 .. {len(tasks) - 1}")
        out[int(i)] = str(t)
    return out


class _RollingFiles:
    """chunk/file indices of a stream of files that roll over at a size limit (LeRobot's scheme)."""

    def __init__(self, limit_mb: float):
        self.limit = limit_mb * 1024 * 1024
        self.chunk, self.file = 0, 0
        self.bytes, self.episodes = 0.0, 0

    def before_episode(self, episode_bytes: float) -> bool:
        """Whether the next episode starts a new file (the current one has episodes and would overflow)."""
        if self.episodes and self.bytes + episode_bytes >= self.limit:
            self.file += 1
            if self.file == CHUNKS_SIZE:
                self.chunk, self.file = self.chunk + 1, 0
            self.bytes, self.episodes = 0.0, 0
            return True
        return False

    def after_episode(self, episode_bytes: float) -> None:
        self.bytes += episode_bytes
        self.episodes += 1


# --------------------------------------------------------------------------------------------
# Export


def lerobot_features(schema: storage.DatasetSchema) -> dict[str, dict]:
    """info.json's features of an export of a dataset with `schema` (video info added on export)."""
    h, w = schema.image_size
    joint_names = list(rc.JOINT_NAMES) if schema.proprio_dim == rc.NUM_JOINTS else None
    action_names = list(rc.JOINT_NAMES) if schema.action_dim == rc.NUM_JOINTS else None
    features = {}
    for cam in schema.camera_names:
        features[image_key(cam)] = {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"]}
    features[STATE_KEY] = {"dtype": "float32", "shape": [schema.proprio_dim], "names": joint_names}
    features[TACTILE_KEY] = {
        "dtype": "float32",
        "shape": [schema.tactile_dim],
        "names": list(schema.tactile_node_names),
    }
    features[ACTION_KEY] = {"dtype": "float32", "shape": [schema.action_dim], "names": action_names}
    features.update(json.loads(json.dumps(DEFAULT_FEATURES)))
    return features


def export_lerobot(
    dataset: str | os.PathLike,
    out: str | os.PathLike,
    *,
    crf: int = 18,
    pix_fmt: str = "yuv420p",
    overwrite: bool = False,
    progress: bool = True,
    robot_type: str = rc.ROBOT_XML.stem,
) -> Path:
    """Writes the zarr dataset at `dataset` as a LeRobotDataset v3.0 directory `out` (module docstring).

    Args:
      dataset: our dataset (rgbs_jax.data.storage); its committed episodes are exported.
      out: the output directory; refused if it exists unless overwrite.
      crf: H.264 quality (`rgbs_jax.video.Mp4Writer`).
      pix_fmt: "yuv420p" (LeRobot's default) or "yuv444p" (full-resolution colour; NOTES of
        session 20: 32.7 -> 39.3 dB PSNR on 64 px renders at crf 18, same file size).
      progress: a tqdm bar over episodes.
      robot_type: info.json's robot_type.

    Returns the output path.
    """
    import pyarrow as pa  # pylint: disable=import-outside-toplevel
    import pyarrow.parquet as pq  # pylint: disable=import-outside-toplevel
    from tqdm import tqdm  # pylint: disable=import-outside-toplevel

    from rgbs_jax.video import Mp4Writer, video_info  # pylint: disable=import-outside-toplevel

    reader = storage.DatasetReader(dataset)
    schema = reader.schema
    fps = schema.control_hz
    if fps != round(fps):
        raise ValueError(f"dataset {dataset}: control_hz = {fps} is not an integer; LeRobot's fps is an int")
    fps = int(round(fps))
    h, w = schema.image_size
    if pix_fmt == "yuv420p" and (h % 2 or w % 2):
        raise ValueError(
            f"dataset {dataset}: image_size = {h}x{w}; H.264 in yuv420p needs even sides "
            f"(export with pix_fmt 'yuv444p')"
        )
    if reader.num_episodes == 0:
        raise ValueError(f"dataset {dataset} has no committed episode to export")
    path = check_out_dir(out, overwrite, "export --out")
    meta = reader.load(keys=()).episodes
    starts = np.concatenate([[0], reader.episode_ends[:-1]])
    lock = _locked(path)
    tmp = _temp_sibling(path)
    tmp.mkdir()
    video_keys = [image_key(c) for c in schema.camera_names]
    row_bytes = 4 * (schema.proprio_dim + schema.tactile_dim + schema.action_dim + 1) + 8 * 4
    writers: dict[str, Any] = {}
    data_writer = contacts_writer = None
    try:
        data_files = _RollingFiles(DATA_FILES_SIZE_IN_MB)
        video_files = {k: _RollingFiles(VIDEO_FILES_SIZE_IN_MB) for k in video_keys}
        video_frames = {k: 0 for k in video_keys}  # frames in the current file of each camera
        episode_rows, episode_stats = [], []
        bar = tqdm(total=reader.num_episodes, unit="ep", desc="export lerobot", disable=not progress)
        for e in range(reader.num_episodes):
            a, b = int(starts[e]), int(reader.episode_ends[e])
            n = b - a
            steps = {k: reader.rows(k, a, b) for k in ("rgb", "proprio", "action", "tactile", *CONTACT_KEYS)}
            # -- data (and contacts) parquet
            new_file = data_files.before_episode(n * row_bytes)
            if new_file or data_writer is None:
                for wr in (data_writer, contacts_writer):
                    if wr is not None:
                        wr.close()
                idx = {"chunk_index": data_files.chunk, "file_index": data_files.file}
                data_writer = _ParquetAppender(tmp / DATA_PATH.format(**idx))
                contacts_writer = _ParquetAppender(tmp / CONTACTS_PATH.format(**idx))
            frame_index = np.arange(n, dtype=np.int64)
            timestamp = (frame_index / fps).astype(np.float32)
            cols = {
                STATE_KEY: steps["proprio"],
                TACTILE_KEY: steps["tactile"],
                ACTION_KEY: steps["action"],
                "timestamp": timestamp,
                "frame_index": frame_index,
                "episode_index": np.full(n, e, np.int64),
                "index": np.arange(a, b, dtype=np.int64),
                "task_index": np.zeros(n, np.int64),
            }
            data_writer.write(pa.table({k: _fixed_list(v) if v.ndim > 1 else pa.array(v) for k, v in cols.items()}))
            contacts_writer.write(
                pa.table({"index": pa.array(cols["index"]), **{k: _fixed_list(steps[k]) for k in CONTACT_KEYS}})
            )
            row = {
                "episode_index": e,
                "tasks": [schema.task],
                "length": n,
                "data/chunk_index": data_files.chunk,
                "data/file_index": data_files.file,
                "dataset_from_index": a,
                "dataset_to_index": b,
            }
            data_files.after_episode(n * row_bytes)
            # -- videos
            stats = {}
            for c, key in enumerate(video_keys):
                vf = video_files[key]
                cur = writers.get(key)
                size = cur.estimated_bytes() if cur is not None else 0.0
                vf.bytes = size
                if vf.before_episode(size / max(vf.episodes, 1)) or cur is None:
                    if cur is not None:
                        cur.close()
                    vpath = tmp / VIDEO_PATH.format(video_key=key, chunk_index=vf.chunk, file_index=vf.file)
                    vpath.parent.mkdir(parents=True, exist_ok=True)
                    writers[key] = cur = Mp4Writer(vpath, fps, crf=crf, pix_fmt=pix_fmt)
                    video_frames[key] = 0
                frames = steps["rgb"][:, c]
                cur.write_all(frames)
                row[f"videos/{key}/chunk_index"] = vf.chunk
                row[f"videos/{key}/file_index"] = vf.file
                row[f"videos/{key}/from_timestamp"] = video_frames[key] / fps
                row[f"videos/{key}/to_timestamp"] = (video_frames[key] + n) / fps
                video_frames[key] += n
                vf.after_episode(0.0)
                stats[key] = image_stats(frames)
            for key in (STATE_KEY, TACTILE_KEY, ACTION_KEY, *DEFAULT_FEATURES):
                stats[key] = vector_stats(cols[key])
            row["meta/episodes/chunk_index"] = 0
            row["meta/episodes/file_index"] = 0
            for key, ft in stats.items():
                for s, v in ft.items():
                    row[f"stats/{key}/{s}"] = np.asarray(v).tolist()
            row["rgbs_jax/seed"] = int(meta["seed"][e])
            row["rgbs_jax/init_state"] = np.asarray(meta["init_state"][e], np.float64).tolist()
            for c, cam in enumerate(schema.camera_names):
                for name in ("K", "R", "t"):
                    row[f"cameras/{cam}/{name}"] = np.asarray(meta[name][e][c], np.float64).tolist()
            episode_rows.append(row)
            episode_stats.append(stats)
            bar.update(1)
        bar.close()
        for wr in (data_writer, contacts_writer, *writers.values()):
            wr.close()
        data_writer = contacts_writer = None
        writers = {}
        # -- metadata
        episodes_table = pa.Table.from_pylist(episode_rows)
        (tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(episodes_table, tmp / EPISODES_PATH.format(chunk_index=0, file_index=0))
        _write_tasks(tmp / TASKS_PATH, [schema.task])
        features = lerobot_features(schema)
        for key in video_keys:
            features[key]["info"] = video_info(tmp / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0))
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robot_type,
            "total_episodes": reader.num_episodes,
            "total_frames": reader.num_frames,
            "total_tasks": 1,
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
            "fps": fps,
            "splits": {"train": f"0:{reader.num_episodes}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": features,
        }
        _write_json(tmp / INFO_PATH, info)
        _write_json(tmp / STATS_PATH, _stats_to_json(aggregate_stats(episode_stats)))
        _write_json(
            tmp / EXTRAS_PATH,
            {
                "format": EXTRAS_FORMAT,
                "format_version": EXTRAS_VERSION,
                "schema": schema.to_dict(),
                "metadata": reader.metadata,
                "source": str(Path(dataset).resolve()),
                "contacts_path": CONTACTS_PATH,
                "note": "rgbs_jax extras: the dense contacts per frame (split like data/) and our schema; "
                "per-episode seed, init_state and camera K, R, t are columns of meta/episodes",
            },
        )
        _move_into_place(tmp, path)
    except BaseException:
        for wr in (data_writer, contacts_writer, *writers.values()):
            if wr is not None:
                try:
                    wr.close()
                except Exception:  # noqa: BLE001  the original error is what matters
                    pass
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        lock.close()
    return path


class _ParquetAppender:
    """Tables appended to one parquet file (snappy, as LeRobot's writer)."""

    def __init__(self, path: Path):
        self.path = path
        self._writer = None

    def write(self, table) -> None:
        import pyarrow.parquet as pq  # pylint: disable=import-outside-toplevel

        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(self.path, table.schema, compression="snappy")
        self._writer.write_table(table)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


# --------------------------------------------------------------------------------------------
# Import


def _read_info(src: Path) -> dict:
    path = src / INFO_PATH
    if not path.is_file():
        raise FileNotFoundError(f"{src} is not a LeRobot dataset: {INFO_PATH} is missing")
    try:
        with open(path) as f:
            info = json.load(f)
    except ValueError as e:
        raise ValueError(f"{path} is not valid JSON ({e})") from None
    version = info.get("codebase_version")
    if not isinstance(version, str) or not version.startswith("v3"):
        raise ValueError(
            f"{path}: codebase_version = {version!r}; this importer reads LeRobot v3.0 datasets "
            f"(convert older ones with lerobot's convert_dataset_v21_to_v30)"
        )
    fps = info.get("fps")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or fps <= 0 or fps != round(fps):
        raise ValueError(f"{path}: fps = {fps!r}, expected a positive integer")
    if not isinstance(info.get("features"), dict):
        raise ValueError(f"{path}: features = {info.get('features')!r}, expected a dict")
    for name in ("data_path", "video_path"):
        if not isinstance(info.get(name), str):
            raise ValueError(f"{path}: {name} = {info.get(name)!r}, expected a path template")
    return info


def _feature(info: dict, key: str, shape: tuple[int, ...] | None, src: Path, why: str) -> dict:
    ft = info["features"].get(key)
    if ft is None:
        raise ValueError(
            f"{src / INFO_PATH}: feature {key!r} is missing ({why}); features are {sorted(info['features'])}"
        )
    got = tuple(ft.get("shape", ()))
    if shape is not None and got != shape:
        raise ValueError(f"{src / INFO_PATH}: feature {key!r} has shape {list(got)}, expected {list(shape)} ({why})")
    return ft


def _read_episodes(src: Path) -> list[dict]:
    import pyarrow as pa  # pylint: disable=import-outside-toplevel
    import pyarrow.parquet as pq  # pylint: disable=import-outside-toplevel

    paths = sorted((src / EPISODES_DIR).glob("*/*.parquet"))
    if not paths:
        raise FileNotFoundError(f"{src}: no episode metadata ({EPISODES_DIR}/chunk-*/file-*.parquet)")
    tables = [pq.read_table(p) for p in paths]
    table = pa.concat_tables(tables, promote_options="default") if len(tables) > 1 else tables[0]
    rows = table.to_pylist()
    rows.sort(key=lambda r: r["episode_index"])
    idx = [r["episode_index"] for r in rows]
    if idx != list(range(len(rows))):
        raise ValueError(f"{src / EPISODES_DIR}: episode_index values are not 0 .. {len(rows) - 1} (got {idx[:10]}...)")
    return rows


def _load_cameras(cameras: str | os.PathLike | Mapping | None, names: Sequence[str]) -> dict | None:
    if cameras is None:
        return None
    if not isinstance(cameras, Mapping):
        with open(cameras) as f:
            cameras = json.load(f)
    out = {}
    for cam in names:
        if cam not in cameras:
            raise ValueError(f"cameras file: camera {cam!r} is missing (has {sorted(cameras)})")
        c = cameras[cam]
        for k, shape in (("K", (3, 3)), ("R", (3, 3)), ("t", (3,))):
            x = np.asarray(c.get(k) if isinstance(c, Mapping) else None, dtype=np.float64)
            if x.shape != shape:
                raise ValueError(
                    f"cameras file: {cam}.{k} must have shape {list(shape)}, got {c.get(k) if isinstance(c, Mapping) else c!r}"
                )
        out[cam] = {k: np.asarray(c[k], np.float64) for k in ("K", "R", "t")}
    return out


class _VideoCursor:
    """Sequential frames of one camera's mp4 files; reopens a file only to go backwards."""

    def __init__(self, src: Path, info: dict, key: str, fps: int, shape: tuple[int, int]):
        self.src, self.info, self.key, self.fps, self.shape = src, info, key, fps, shape
        self._path = None
        self._it: Iterator | None = None
        self._next = None  # (number, frame) read ahead

    def _open(self, path: Path) -> None:
        from rgbs_jax.video import iter_mp4, video_info  # pylint: disable=import-outside-toplevel

        if not path.is_file():
            raise FileNotFoundError(f"{path}: the video of {self.key} is missing")
        vi = video_info(path)
        if vi["video.fps"] != self.fps:
            raise ValueError(f"{path}: frame rate {vi['video.fps']} but meta/info.json fps = {self.fps}")
        if (vi["video.height"], vi["video.width"]) != self.shape:
            raise ValueError(
                f"{path}: frames of {vi['video.height']}x{vi['video.width']} but feature {self.key!r} "
                f"has shape {list(self.shape)} x 3"
            )
        self._path, self._it, self._next = path, iter_mp4(path), None

    def frames(self, chunk: int, file: int, first: int, count: int, episode: int) -> np.ndarray:
        path = self.src / self.info["video_path"].format(video_key=self.key, chunk_index=chunk, file_index=file)
        if path != self._path or (self._next is not None and self._next[0] > first):
            self._open(path)
        out = []
        while len(out) < count:
            if self._next is None:
                try:
                    self._next = next(self._it)
                except StopIteration:
                    raise ValueError(
                        f"{path}: episode {episode} needs frames {first} .. {first + count - 1} "
                        f"of {self.key} but the video ends at frame {len(out) + first - 1}"
                    ) from None
            num, frame = self._next
            if num < first + len(out):
                self._next = None
                continue
            if num > first + len(out):
                raise ValueError(
                    f"{path}: frame {first + len(out)} (episode {episode}) is missing; the next decoded frame is {num}"
                )
            out.append(frame)
            self._next = None
        return np.stack(out)


def crop_resize(frames: np.ndarray, K: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Centre square crop, then resize to size x size (PIL bilinear); K moved with the pixels.

    frames (T, H, W, 3) uint8, K (3, 3) of the full image; the new K is
    `saliency.camera.crop_resize_intrinsics` of the same crop (`centre_crop_box`) and size.
    """
    from PIL import Image  # pylint: disable=import-outside-toplevel

    from rgbs_jax.saliency.camera import centre_crop_box, crop_resize_intrinsics  # pylint: disable=import-outside-toplevel

    t, h, w, _ = frames.shape
    x0, y0, side, _ = centre_crop_box(w, h)
    crop = frames[:, y0 : y0 + side, x0 : x0 + side]
    if side == size:
        out = np.ascontiguousarray(crop)
    else:
        out = np.stack([np.asarray(Image.fromarray(f).resize((size, size), Image.BILINEAR)) for f in crop])
    K2 = crop_resize_intrinsics(
        np.asarray(K, np.float32), width=w, height=h, out_width=size, out_height=size, crop=(x0, y0, side, side)
    )
    return out, np.asarray(K2, np.float64)


def node_contacts(chain, proprio: np.ndarray, tactile: np.ndarray, batch: int = 256) -> dict[str, np.ndarray]:
    """The 44 tactile nodes as dense contact slots: FK positions, readings as magnitudes.

    Args:
      chain: `rgbs_jax.kinematics.KinematicChain` of the robot (the task's model).
      proprio: (T, 22) joint positions [rad]; tactile: (T, 44) node readings [N].

    Returns {"contact_pos": (T, 44, 3), "contact_force": zeros (T, 44, 3), "contact_mag":
    max(tactile, 0) (T, 44), "contact_mask": all True (T, 44)}: `window_saliency` over these is
    `node_saliency(chain, proprio, tactile, ...)` (negative readings, if any, are clipped to 0).
    """
    import jax  # pylint: disable=import-outside-toplevel
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

    from rgbs_jax import kinematics  # pylint: disable=import-outside-toplevel

    proprio = np.asarray(proprio, np.float32)
    tactile = np.asarray(tactile, np.float32)
    if proprio.ndim != 2 or proprio.shape[1] != rc.NUM_JOINTS:
        raise ValueError(f"node_contacts: proprio must be (T, {rc.NUM_JOINTS}), got {proprio.shape}")
    if tactile.shape != (proprio.shape[0], rc.NUM_TACTILE_NODES):
        raise ValueError(
            f"node_contacts: tactile must be ({proprio.shape[0]}, {rc.NUM_TACTILE_NODES}), got {tactile.shape}"
        )
    fk = _fk_fn(chain, jax, jnp, kinematics)
    t = proprio.shape[0]
    pos = np.empty((t, rc.NUM_TACTILE_NODES, 3), np.float32)
    for i in range(0, t, batch):
        q = proprio[i : i + batch]
        pad = np.zeros((batch, rc.NUM_JOINTS), np.float32)
        pad[: q.shape[0]] = q
        pos[i : i + batch] = np.asarray(fk(pad))[: q.shape[0]]
    return {
        "contact_pos": pos,
        "contact_force": np.zeros_like(pos),
        "contact_mag": np.maximum(tactile, 0.0),
        "contact_mask": np.ones(tactile.shape, bool),
    }


_FK_CACHE: dict[int, Any] = {}


def _fk_fn(chain, jax, jnp, kinematics):
    key = id(chain)
    if key not in _FK_CACHE:
        _FK_CACHE.clear()
        _FK_CACHE[key] = (chain, jax.jit(jax.vmap(lambda q: kinematics.tactile_node_positions(chain, q))))
    return _FK_CACHE[key][1]


def task_chain(task: str):
    """The robot's KinematicChain from the task's model (FK of the tactile nodes)."""
    from envs.tasks import get_task  # pylint: disable=import-outside-toplevel
    from rgbs_jax.kinematics import KinematicChain  # pylint: disable=import-outside-toplevel
    from rgbs_jax.sim.model import load_model  # pylint: disable=import-outside-toplevel

    return KinematicChain.from_mujoco(load_model(get_task(task)))


def import_lerobot(
    src: str | os.PathLike,
    out: str | os.PathLike,
    *,
    task: str | None = None,
    saliency: str = "auto",
    cameras: str | os.PathLike | Mapping | None = None,
    image_size: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Reads the LeRobot v3.0 dataset at `src` into a new zarr dataset `out` (module docstring).

    Args:
      src: LeRobot dataset directory (a local copy: meta/, data/, videos/).
      out: our dataset's path; refused if it exists unless overwrite.
      task: our task name (envs.tasks); default: the one stored by our export. A foreign dataset
        needs it (its tasks are sentences); the trainer checks it against its config's task.
      saliency: "contacts" (our export's dense contacts; refused if the dataset has none),
        "nodes" (the 44 tactile nodes placed by FK: real data), "auto" (contacts if present).
      cameras: calibration {camera: {"K", "R", "t"}} (a dict or a JSON file) for datasets without
        the cameras/<cam>/... episode columns; applies to every episode.
      image_size: resize every camera to image_size x image_size (centre square crop + bilinear,
        K adjusted); None keeps the stored size (all cameras must share it).
      progress: a tqdm bar over episodes.

    Returns the output path.
    """
    import pyarrow.parquet as pq  # pylint: disable=import-outside-toplevel
    from tqdm import tqdm  # pylint: disable=import-outside-toplevel

    src = Path(src)
    if saliency not in SALIENCY_SOURCES:
        raise ValueError(f"saliency must be one of {list(SALIENCY_SOURCES)}, got {saliency!r}")
    if image_size is not None and (isinstance(image_size, bool) or not isinstance(image_size, int) or image_size < 16):
        raise ValueError(f"image_size must be an int >= 16 or None, got {image_size!r}")
    info = _read_info(src)
    fps = int(round(info["fps"]))
    extras = None
    if (src / EXTRAS_PATH).is_file():
        with open(src / EXTRAS_PATH) as f:
            extras = json.load(f)
        if extras.get("format") != EXTRAS_FORMAT or extras.get("format_version") != EXTRAS_VERSION:
            raise ValueError(
                f"{src / EXTRAS_PATH}: format {extras.get('format')!r} version "
                f"{extras.get('format_version')!r}, expected {EXTRAS_FORMAT!r} {EXTRAS_VERSION}"
            )
    stored = storage.DatasetSchema.from_dict(extras["schema"]) if extras else None
    state_ft = _feature(info, STATE_KEY, (rc.NUM_JOINTS,), src, "the 22 joint positions, JOINT_NAMES order")
    action_ft = _feature(info, ACTION_KEY, (rc.NUM_JOINTS,), src, "the 22 joint targets, JOINT_NAMES order")
    tactile_ft = _feature(info, TACTILE_KEY, None, src, "the tactile node readings the saliency is drawn from")
    for key, ft in ((STATE_KEY, state_ft), (ACTION_KEY, action_ft)):
        if ft.get("names") is not None and list(ft["names"]) != list(rc.JOINT_NAMES):
            raise ValueError(
                f"{src / INFO_PATH}: feature {key!r} names {ft['names']} are not JOINT_NAMES "
                f"{list(rc.JOINT_NAMES)} (reorder the joints before importing)"
            )
    tactile_names = tactile_ft.get("names") or (list(stored.tactile_node_names) if stored else None)
    if (
        tactile_names is None
        or len(tactile_names) != int(np.prod(tactile_ft["shape"]))
        or len(tactile_ft["shape"]) != 1
    ):
        raise ValueError(
            f"{src / INFO_PATH}: feature {TACTILE_KEY!r} needs shape [n] and n names, got shape "
            f"{tactile_ft['shape']} names {tactile_ft.get('names')}"
        )
    image_fts = [k for k, ft in info["features"].items() if ft.get("dtype") == "image"]
    if image_fts:
        raise ValueError(
            f"{src / INFO_PATH}: features {image_fts} are stored as images in parquet; this importer "
            f"reads cameras stored as video (dtype 'video') only"
        )
    video_keys = [k for k, ft in info["features"].items() if ft.get("dtype") == "video" and k.startswith(IMAGE_PREFIX)]
    if stored is not None:
        video_keys = [image_key(c) for c in stored.camera_names]
        missing = [k for k in video_keys if k not in info["features"]]
        if missing:
            raise ValueError(f"{src / INFO_PATH}: video features {missing} of meta/rgbs_jax/dataset.json are missing")
    if not video_keys:
        raise ValueError(
            f"{src / INFO_PATH}: no video feature {IMAGE_PREFIX}<camera>; features are {sorted(info['features'])}"
        )
    camera_names = [k[len(IMAGE_PREFIX) :] for k in video_keys]
    shapes = {tuple(info["features"][k]["shape"]) for k in video_keys}
    bad = [list(s) for s in shapes if len(s) != 3 or s[2] != 3]
    if bad:
        raise ValueError(f"{src / INFO_PATH}: camera features {video_keys} have shapes {bad}, expected [H, W, 3]")
    if len(shapes) != 1 and image_size is None:
        raise ValueError(
            f"{src / INFO_PATH}: cameras {video_keys} have shapes {sorted(map(list, shapes))}; our "
            f"store needs one size: pass image_size (--image-size S) to crop and resize them"
        )
    src_h, src_w, _ = next(iter(shapes)) if len(shapes) == 1 else (None, None, 3)
    has_contacts = (src / CONTACTS_DIR).is_dir()
    if saliency == "contacts" and not has_contacts:
        raise ValueError(
            f"{src}: saliency 'contacts' needs dense contacts ({CONTACTS_DIR}/), which this dataset lacks "
            f"(a real LeRobot dataset has none); import with saliency 'nodes' (--saliency nodes) to "
            f"render the saliency from the 44 tactile nodes placed by FK"
        )
    source = "contacts" if (saliency == "contacts" or (saliency == "auto" and has_contacts)) else "nodes"
    if source == "contacts" and stored is None:
        raise ValueError(
            f"{src}: {CONTACTS_DIR}/ is there but {EXTRAS_PATH} (the schema of the contacts: "
            f"num_contacts) is missing; restore it or import with saliency 'nodes'"
        )
    if task is None:
        if stored is None:
            tasks = _read_tasks(src / TASKS_PATH) if (src / TASKS_PATH).is_file() else []
            from envs.tasks import TASKS  # pylint: disable=import-outside-toplevel

            raise ValueError(
                f"{src}: task is required for a dataset not exported by rgbs_jax (its tasks are "
                f"{tasks}); pass task= (--task) one of {sorted(TASKS)}"
            )
        task = stored.task
    if source == "nodes" and list(tactile_names) != list(rc.TACTILE_NODE_NAMES):
        raise ValueError(
            f"{src / INFO_PATH}: saliency 'nodes' places the nodes TACTILE_NODE_NAMES by FK, but feature "
            f"{TACTILE_KEY!r} names are {list(tactile_names)[:6]}... ({len(tactile_names)})"
        )
    episodes = _read_episodes(src)
    cams_given = _load_cameras(cameras, camera_names)
    first = episodes[0]
    has_cam_cols = all(f"cameras/{c}/{k}" in first for c in camera_names for k in ("K", "R", "t"))
    if cams_given is None and not has_cam_cols:
        raise ValueError(
            f"{src}: no camera calibration: the episodes lack the columns cameras/<camera>/K, R, t for "
            f"cameras {camera_names} and no cameras file was given (--cameras FILE.json with "
            f"{{camera: {{K, R, t}}}}); the saliency projection needs them"
        )
    path = check_out_dir(out, overwrite, "import --out")
    h, w = (image_size, image_size) if image_size is not None else (int(src_h), int(src_w))
    num_contacts = stored.num_contacts if source == "contacts" else rc.NUM_TACTILE_NODES
    init_dim = len(first["rgbs_jax/init_state"]) if "rgbs_jax/init_state" in first else rc.NUM_JOINTS
    schema = storage.DatasetSchema(
        task=task,
        camera_names=tuple(camera_names),
        image_size=(h, w),
        num_contacts=num_contacts,
        tactile_node_names=tuple(tactile_names),
        init_state_dim=init_dim,
        control_hz=float(fps),
    )
    metadata = dict(extras.get("metadata", {})) if extras else {}
    metadata.update(
        {
            "imported_from": str(src.resolve()),
            "lerobot_codebase_version": info["codebase_version"],
            "saliency_source": source,
            "lerobot_robot_type": info.get("robot_type"),
            "lerobot_tasks": _read_tasks(src / TASKS_PATH) if (src / TASKS_PATH).is_file() else [],
        }
    )
    if image_size is not None:
        metadata["lerobot_image_size"] = [int(src_h), int(src_w)] if src_h is not None else sorted(map(list, shapes))
    chain = task_chain(task) if source == "nodes" else None
    cursors = {k: _VideoCursor(src, info, k, fps, tuple(info["features"][k]["shape"][:2])) for k in video_keys}
    tables: dict[str, Any] = {}

    def table_of(template: str, chunk: int, file: int, what: str):
        p = src / template.format(chunk_index=chunk, file_index=file)
        if p not in tables:
            if not p.is_file():
                raise FileNotFoundError(f"{p}: the {what} file is missing")
            if len(tables) > 4:  # episodes come in file order: keep few tables in memory
                tables.clear()
            tables[p] = pq.read_table(p)
        return p, tables[p]

    with published(path) as tmp, storage.DatasetWriter(tmp, schema, metadata, mode="x") as writer:
        bar = tqdm(total=len(episodes), unit="ep", desc="import lerobot", disable=not progress)
        for ep in episodes:
            e, n = int(ep["episode_index"]), int(ep["length"])
            where = f"episode {e}"
            p, table = table_of(info["data_path"], ep["data/chunk_index"], ep["data/file_index"], "data")
            index = _column(table, "index", str(p)).to_numpy()
            a, b = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
            if b - a != n:
                raise ValueError(f"{src / EPISODES_DIR}: {where} has length {n} but dataset_from/to_index {a}, {b}")
            rows = np.nonzero((index >= a) & (index < b))[0]
            if rows.size != n or not np.array_equal(index[rows], np.arange(a, b)):
                raise ValueError(f"{p}: {where} should hold index {a} .. {b - 1} ({n} rows), found {rows.size} rows")
            part = table.take(rows)
            ep_idx = _column(part, "episode_index", str(p)).to_numpy()
            if (ep_idx != e).any():
                raise ValueError(
                    f"{p}: rows of index {a} .. {b - 1} carry episode_index {np.unique(ep_idx).tolist()}, expected {e}"
                )
            frame_index = _column(part, "frame_index", str(p)).to_numpy()
            if not np.array_equal(frame_index, np.arange(n)):
                raise ValueError(f"{p}: {where} frame_index is not 0 .. {n - 1} (got {frame_index[:5].tolist()}...)")
            ts = _column(part, "timestamp", str(p)).to_numpy().astype(np.float64)
            bad = np.abs(ts - frame_index / fps) > TIMESTAMP_TOLERANCE_S
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(
                    f"{p}: {where} frame {i} has timestamp {ts[i]:.6f} s but frame_index / fps = "
                    f"{i / fps:.6f} s (fps {fps} in meta/info.json; an fps mismatch or dropped frames)"
                )
            steps = {
                "proprio": _list_column(part, STATE_KEY, (rc.NUM_JOINTS,), np.float32, str(p)),
                "action": _list_column(part, ACTION_KEY, (rc.NUM_JOINTS,), np.float32, str(p)),
                "tactile": _list_column(part, TACTILE_KEY, (len(tactile_names),), np.float32, str(p)),
            }
            K, R, t, rgb = [], [], [], []
            for key, cam in zip(video_keys, camera_names):
                col = f"videos/{key}/from_timestamp"
                if col not in ep:
                    raise ValueError(f"{src / EPISODES_DIR}: {where} lacks the column {col!r}")
                start = ep[col] * fps
                if abs(start - round(start)) > TIMESTAMP_TOLERANCE_S * fps:
                    raise ValueError(
                        f"{src / EPISODES_DIR}: {where} {col} = {ep[col]} s is not on the {fps} fps frame grid"
                    )
                frames = cursors[key].frames(
                    ep[f"videos/{key}/chunk_index"], ep[f"videos/{key}/file_index"], int(round(start)), n, e
                )
                if has_cam_cols and cams_given is None:
                    k_, r_, t_ = (np.asarray(ep[f"cameras/{cam}/{x}"], np.float64) for x in ("K", "R", "t"))
                else:
                    k_, r_, t_ = (cams_given[cam][x] for x in ("K", "R", "t"))
                if image_size is not None:
                    frames, k_ = crop_resize(frames, k_, image_size)
                rgb.append(frames)
                K.append(k_)
                R.append(r_)
                t.append(t_)
            steps["rgb"] = np.stack(rgb, axis=1)
            if source == "contacts":
                cp, ctable = table_of(CONTACTS_PATH, ep["data/chunk_index"], ep["data/file_index"], "contacts")
                cidx = _column(ctable, "index", str(cp)).to_numpy()
                crow = np.nonzero((cidx >= a) & (cidx < b))[0]
                if crow.size != n or not np.array_equal(cidx[crow], np.arange(a, b)):
                    raise ValueError(f"{cp}: {where} should hold index {a} .. {b - 1}, found {crow.size} rows")
                cpart = ctable.take(crow)
                P = num_contacts
                steps["contact_pos"] = _list_column(cpart, "contact_pos", (P, 3), np.float32, str(cp))
                steps["contact_force"] = _list_column(cpart, "contact_force", (P, 3), np.float32, str(cp))
                steps["contact_mag"] = _list_column(cpart, "contact_mag", (P,), np.float32, str(cp))
                steps["contact_mask"] = _list_column(cpart, "contact_mask", (P,), bool, str(cp))
            else:
                steps.update(node_contacts(chain, steps["proprio"], steps["tactile"]))
            init = (
                np.asarray(ep["rgbs_jax/init_state"], np.float64)
                if "rgbs_jax/init_state" in ep
                else steps["proprio"][0].astype(np.float64)
            )
            seed = int(ep["rgbs_jax/seed"]) if "rgbs_jax/seed" in ep else e
            writer.append_episode(
                steps,
                {"K": np.stack(K), "R": np.stack(R), "t": np.stack(t), "seed": seed, "init_state": init, "task": task},
            )
            bar.update(1)
        bar.close()
    return path


def with_node_contacts(dataset: storage.Dataset, chain=None) -> storage.Dataset:
    """The in-memory dataset with its dense contacts replaced by the 44 FK-placed tactile nodes.

    What `data.saliency_source = "nodes"` applies right after `load_dataset` (train.load_data):
    the same frames, saliency drawn from the tactile nodes.
    chain: the robot's KinematicChain (default: the dataset task's model).
    """
    if not isinstance(dataset, storage.Dataset):
        raise TypeError(f"dataset must be a storage.Dataset, got {type(dataset).__name__}")
    for key in ("proprio", "tactile"):
        if key not in dataset.data:
            raise ValueError(f"with_node_contacts needs data[{key!r}]; the dataset holds {sorted(dataset.data)}")
    if list(dataset.schema.tactile_node_names) != list(rc.TACTILE_NODE_NAMES):
        raise ValueError(
            "with_node_contacts: the dataset's tactile_node_names are not TACTILE_NODE_NAMES (FK places those)"
        )
    chain = task_chain(dataset.schema.task) if chain is None else chain
    data = {k: v for k, v in dataset.data.items() if k not in CONTACT_KEYS}
    data.update(node_contacts(chain, dataset.data["proprio"], dataset.data["tactile"]))
    schema = storage.DatasetSchema(**{**dataset.schema.to_dict(), "num_contacts": rc.NUM_TACTILE_NODES})
    return dataset._replace(data=data, schema=schema, metadata={**dataset.metadata, "saliency_source": "nodes"})


def nodes_dataset(
    dataset: str | os.PathLike, out: str | os.PathLike, *, overwrite: bool = False, progress: bool = True
) -> Path:
    """A copy of our dataset whose dense contacts are replaced by the 44 FK-placed tactile nodes.

    Training on it is training with `saliency_source = "nodes"` (what a real LeRobot dataset
    gives): the same frames, the saliency drawn from the tactile nodes instead of the simulator's
    dense contacts. The schema's num_contacts becomes 44; metadata records saliency_source.
    """
    from tqdm import tqdm  # pylint: disable=import-outside-toplevel

    reader = storage.DatasetReader(dataset)
    src = reader.schema
    if list(src.tactile_node_names) != list(rc.TACTILE_NODE_NAMES):
        raise ValueError(f"dataset {dataset}: tactile_node_names are not TACTILE_NODE_NAMES; FK places those")
    path = check_out_dir(out, overwrite, "nodes --out")
    schema = storage.DatasetSchema(**{**src.to_dict(), "num_contacts": rc.NUM_TACTILE_NODES})
    meta = reader.load(keys=()).episodes
    chain = task_chain(src.task)
    starts = np.concatenate([[0], reader.episode_ends[:-1]])
    metadata = {**reader.metadata, "saliency_source": "nodes", "nodes_of": str(Path(dataset).resolve())}
    with published(path) as tmp, storage.DatasetWriter(tmp, schema, metadata, mode="x") as writer:
        for e in tqdm(range(reader.num_episodes), unit="ep", desc="nodes dataset", disable=not progress):
            a, b = int(starts[e]), int(reader.episode_ends[e])
            steps = {k: reader.rows(k, a, b) for k in ("rgb", "proprio", "action", "tactile")}
            steps.update(node_contacts(chain, steps["proprio"], steps["tactile"]))
            writer.append_episode(
                steps,
                {k: meta[k][e] for k in ("K", "R", "t", "init_state")}
                | {"seed": int(meta["seed"][e]), "task": src.task},
            )
    return path


# --------------------------------------------------------------------------------------------
# CLI


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.data.lerobot", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("export", help="our zarr dataset -> a LeRobot v3.0 directory")
    e.add_argument("--dataset", required=True, help="our dataset (zarr directory)")
    e.add_argument("--out", required=True, help="LeRobot dataset directory to create")
    e.add_argument("--crf", type=int, default=18, help="H.264 quality, 0 (lossless luma) .. 51 (default 18)")
    e.add_argument(
        "--pix-fmt",
        default="yuv420p",
        choices=("yuv420p", "yuv444p"),
        help="yuv420p (default, LeRobot's) or yuv444p (full-resolution colour)",
    )
    i = sub.add_parser("import", help="a LeRobot v3.0 directory -> our zarr dataset")
    i.add_argument("--src", required=True, help="LeRobot dataset directory (local)")
    i.add_argument("--out", required=True, help="our dataset (zarr directory) to create")
    i.add_argument("--task", default=None, help="our task name (required unless the dataset is our export)")
    i.add_argument(
        "--saliency",
        default="auto",
        choices=SALIENCY_SOURCES,
        help="contacts: our export's dense contacts; nodes: the 44 tactile nodes placed by FK "
        "(real data); auto: contacts if present (default)",
    )
    i.add_argument("--cameras", default=None, help="JSON {camera: {K, R, t}} for datasets without calibration")
    i.add_argument("--image-size", type=int, default=None, help="resize cameras to SxS (centre crop, K adjusted)")
    nd = sub.add_parser("nodes", help="our dataset -> a copy with the FK tactile nodes as its contacts")
    nd.add_argument("--dataset", required=True)
    nd.add_argument("--out", required=True)
    for s in (e, i, nd):
        s.add_argument("--overwrite", action="store_true", help="replace an existing output")
        s.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        if a.cmd == "export":
            out = export_lerobot(
                a.dataset, a.out, crf=a.crf, pix_fmt=a.pix_fmt, overwrite=a.overwrite, progress=not a.no_progress
            )
        elif a.cmd == "import":
            out = import_lerobot(
                a.src,
                a.out,
                task=a.task,
                saliency=a.saliency,
                cameras=a.cameras,
                image_size=a.image_size,
                overwrite=a.overwrite,
                progress=not a.no_progress,
            )
        else:
            out = nodes_dataset(a.dataset, a.out, overwrite=a.overwrite, progress=not a.no_progress)
    except (ValueError, TypeError, FileExistsError, FileNotFoundError, RuntimeError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"{a.cmd}: wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
