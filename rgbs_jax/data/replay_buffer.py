"""Our dataset as a diffusion_policy ReplayBuffer: zarr format 2, one array per camera.

    python -m rgbs_jax.data.replay_buffer --dataset data/pick_place.zarr --out data/pick_place_dp.zarr

diffusion_policy reads it with `ReplayBuffer.copy_from_path(out)` (or `create_from_path`):
`diffusion_policy/common/replay_buffer.py` wants a zarr 2 group with `data/<key>` arrays of N rows
each and `meta/episode_ends`. Layout written (zarr format 2, Blosc lz4 as the ReplayBuffer's
default compressor, chunked along time only)::

    .zattrs                      format "rgbs_jax.replay_buffer", format_version, task,
                                 camera_names, image_size [H, W], control_hz, joint_names,
                                 tactile_node_names, num_contacts, saliency_source, source
                                 (the dataset exported) and the collector's metadata
    data/camera_<name>           (N, H, W, 3) uint8       one array per camera (our rgb[:, c])
    data/state                   (N, 22) float32          joint positions [rad] (our proprio)
    data/action                  (N, 22) float32          commanded joint targets [rad]
    data/tactile                 (N, 44) float32          tactile node readings [N]
    data/contact_pos, contact_force (N, P, 3) float32,
    data/contact_mag (N, P) float32, data/contact_mask (N, P) bool
                                 the dense contacts (world frame), as in our store
    data/correction              (N,) uint8               where the dataset has it
    meta/episode_ends            (E,) int64               cumulative ends, ends[-1] = N
    meta/episode_seed            (E,) int64               collection seeds
    meta/camera_K, camera_R      (E, C, 3, 3) float64     intrinsics [px], world -> camera rotation
    meta/camera_t                (E, C, 3) float64        world -> camera translation [m] (OpenCV)
    meta/init_state              (E, D) float64           initial simulator state

Every meta entry is an array (the ReplayBuffer loads each with `value[:]`). The output is built in
a sibling temp directory and renamed into place when whole (the LeRobot export's `published`);
an existing output is replaced only with `overwrite=True` (`--overwrite`).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import numpy as np

from envs.robot import constants as rc
from rgbs_jax.data import lerobot, storage

FORMAT = "rgbs_jax.replay_buffer"
FORMAT_VERSION = 1
TARGET_CHUNK_BYTES = 2_000_000  # diffusion_policy's get_optimal_chunks target
DATA_KEYS = {"proprio": "state", "action": "action", "tactile": "tactile"}  # ours -> ReplayBuffer's
EPISODE_KEYS = {"seed": "episode_seed", "K": "camera_K", "R": "camera_R", "t": "camera_t", "init_state": "init_state"}


def camera_key(camera: str) -> str:
    """The ReplayBuffer key of a camera's images."""
    return f"camera_{camera}"


def _compressor():
    import numcodecs  # pylint: disable=import-outside-toplevel

    # ReplayBuffer.resolve_compressor("default")
    return numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.NOSHUFFLE)


def time_chunks(shape: tuple[int, ...], dtype) -> tuple[int, ...]:
    """Chunks along time only: whole rows, about TARGET_CHUNK_BYTES a chunk (at least one row)."""
    row = int(np.dtype(dtype).itemsize * math.prod(shape[1:]))
    return (max(1, min(int(shape[0]), TARGET_CHUNK_BYTES // max(row, 1))),) + tuple(int(s) for s in shape[1:])


def export_replay_buffer(
    dataset: str | os.PathLike, out: str | os.PathLike, *, overwrite: bool = False, progress: bool = True
) -> Path:
    """Writes our dataset at `dataset` as a diffusion_policy ReplayBuffer zarr (format 2) at `out`.

    The frames are copied one episode at a time (memory-bounded); values are unchanged (images
    split per camera, proprio renamed `state`). Returns the output path.
    """
    import zarr  # pylint: disable=import-outside-toplevel
    from tqdm import tqdm  # pylint: disable=import-outside-toplevel

    reader = storage.DatasetReader(dataset)
    schema = reader.schema
    if reader.num_episodes == 0:
        raise ValueError(f"dataset {dataset}: no committed episodes to export")
    path = lerobot.check_out_dir(out, overwrite, "replay buffer --out")
    n, ends = reader.num_frames, reader.episode_ends
    starts = np.concatenate([[0], ends[:-1]])
    episodes = reader.load(keys=()).episodes
    spec = schema.step_spec()
    keys = [k for k in schema.step_keys if k != "rgb"]
    names = {k: DATA_KEYS.get(k, k) for k in keys}
    with lerobot.published(path) as tmp:
        root = zarr.open_group(str(tmp), mode="w", zarr_format=2)
        root.attrs.update(
            {
                "format": FORMAT,
                "format_version": FORMAT_VERSION,
                "task": schema.task,
                "camera_names": list(schema.camera_names),
                "image_size": list(schema.image_size),
                "control_hz": schema.control_hz,
                "joint_names": list(rc.JOINT_NAMES) if schema.proprio_dim == len(rc.JOINT_NAMES) else None,
                "tactile_node_names": list(schema.tactile_node_names),
                "num_contacts": schema.num_contacts,
                "saliency_source": reader.metadata.get("saliency_source", "contacts"),
                "source": str(Path(dataset).resolve()),
                "metadata": reader.metadata,
            }
        )
        data, meta = root.create_group("data"), root.create_group("meta")
        arrays = {}
        h, w = schema.image_size
        for c in schema.camera_names:
            shape = (n, h, w, 3)
            arrays[camera_key(c)] = data.create_array(
                camera_key(c),
                shape=shape,
                chunks=time_chunks(shape, np.uint8),
                dtype=np.uint8,
                compressors=_compressor(),
            )
        for k in keys:
            step_shape, dtype = spec[k]
            shape = (n, *step_shape)
            arrays[names[k]] = data.create_array(
                names[k], shape=shape, chunks=time_chunks(shape, dtype), dtype=dtype, compressors=_compressor()
            )
        for e in tqdm(range(reader.num_episodes), unit="ep", desc="replay buffer", disable=not progress):
            a, b = int(starts[e]), int(ends[e])
            rgb = reader.rows("rgb", a, b)
            for i, c in enumerate(schema.camera_names):
                arrays[camera_key(c)][a:b] = rgb[:, i]
            for k in keys:
                arrays[names[k]][a:b] = reader.rows(k, a, b)
        meta.create_array("episode_ends", data=np.asarray(ends, np.int64), compressors=None)
        for ours, theirs in EPISODE_KEYS.items():
            meta.create_array(theirs, data=np.asarray(episodes[ours]), compressors=None)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.data.replay_buffer", description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", required=True, help="our dataset (zarr directory)")
    p.add_argument("--out", required=True, help="ReplayBuffer zarr (format 2) directory to create")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    try:
        out = export_replay_buffer(a.dataset, a.out, overwrite=a.overwrite, progress=not a.no_progress)
    except (ValueError, TypeError, FileExistsError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"replay buffer: wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
