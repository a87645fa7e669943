"""`python -m rgbs_jax.data.viewer`: a dataset's episodes as mp4 videos, saliency overlaid.

    python -m rgbs_jax.data.viewer --dataset data/pick_place.zarr --episodes 0 1 2 --out videos/
    python -m rgbs_jax.data.viewer --dataset data/pick_place.zarr --episodes 0 --saliency-source nodes \\
        --out ep0_nodes.mp4

Each episode becomes one H.264 mp4 (`video.episode_frames`): the cameras side by side, the saliency
the trainer would see overlaid in a colour map (rendered with `saliency_from_contacts` from the
stored dense contacts, or with `--saliency-source nodes` from the 44 tactile nodes placed by
forward kinematics, as `data.saliency_source` trains), and a caption with the task, the episode
and its seed, the step, the saliency source, the summed tactile reading and, for the touch
expert's data, whether the expert is correcting from touch at that step. The video runs at the
control rate (20 Hz) divided by `--every`. The saliency is rendered with `--saliency-mode` and the
default `SaliencyConfig` otherwise (or a run's, `--run`), at the stored image size.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from envs.robot import constants as rc
from rgbs_jax.data import storage

SOURCES = ("contacts", "nodes")
SOURCE_LABELS = {"contacts": "dense contacts", "nodes": "44 nodes (FK)"}


def episode_saliency(contacts: dict, cameras: dict, saliency_config, image_size: int) -> np.ndarray:
    """(T, C, H, W) uint8 saliency of one episode's frames from its contact slots.

    contacts: {"contact_pos" (T, P, 3), "contact_mag" (T, P), "contact_mask" (T, P)}; cameras:
    {"K", "R" (C, 3, 3), "t" (C, 3)} of the episode. The trainer's `window_saliency`, per frame.
    """
    import jax  # pylint: disable=import-outside-toplevel
    import jax.numpy as jnp  # pylint: disable=import-outside-toplevel

    from rgbs_jax.saliency.camera import CameraParams  # pylint: disable=import-outside-toplevel
    from rgbs_jax.saliency.contacts import saliency_from_contacts  # pylint: disable=import-outside-toplevel

    cams = CameraParams(*(jnp.asarray(cameras[k], jnp.float32) for k in ("K", "R", "t")))

    @jax.jit
    def render(pos, mag, mask):
        maps = jax.vmap(
            lambda p, m, a: saliency_from_contacts(p, m, cams, saliency_config, image_size=image_size, active=a)
        )(pos, mag, mask)
        return jnp.round(jnp.clip(maps, 0.0, 1.0) * 255).astype(jnp.uint8)

    return np.asarray(
        render(
            jnp.asarray(contacts["contact_pos"], jnp.float32),
            jnp.asarray(contacts["contact_mag"], jnp.float32),
            jnp.asarray(contacts["contact_mask"], bool),
        )
    )


def episode_captions(
    task: str, episode: int, seed: int, source: str, tactile: np.ndarray, correction: np.ndarray | None, every: int = 1
) -> list:
    """Two caption lines per shown frame (every `every`-th of the episode's T frames)."""
    t_all = tactile.shape[0]
    caps = []
    for t in range(0, t_all, every):
        line2 = [
            (f"saliency: {SOURCE_LABELS[source]}  |  touch {float(np.maximum(tactile[t], 0).sum()):.1f} N", "text")
        ]
        if correction is not None and correction[t]:
            line2.append(("  |  correcting", "good"))
        caps.append([[(f"{task}  episode {episode} (seed {seed})  |  step {t}/{t_all - 1}", "text")], line2])
    return caps


def episode_video(
    dataset: str | os.PathLike,
    episode: int,
    out: str | os.PathLike,
    *,
    saliency_source: str = "contacts",
    saliency_config=None,
    every: int = 1,
    reader: storage.DatasetReader | None = None,
) -> Path:
    """Writes episode `episode` of `dataset` as an mp4 at `out` (module docstring); returns the path."""
    from rgbs_jax.saliency.config import SaliencyConfig  # pylint: disable=import-outside-toplevel
    from rgbs_jax.video import episode_frames, write_mp4  # pylint: disable=import-outside-toplevel

    if saliency_source not in SOURCES:
        raise ValueError(f"saliency_source must be one of {list(SOURCES)}, got {saliency_source!r}")
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"every must be a positive int, got {every!r}")
    reader = storage.DatasetReader(dataset) if reader is None else reader
    if (
        isinstance(episode, bool)
        or not isinstance(episode, (int, np.integer))
        or not 0 <= episode < reader.num_episodes
    ):
        raise ValueError(
            f"episode must be an int in [0, {reader.num_episodes}) (the dataset's episodes), got {episode!r}"
        )
    schema = reader.schema
    a = 0 if episode == 0 else int(reader.episode_ends[episode - 1])
    b = int(reader.episode_ends[episode])
    steps = {k: reader.rows(k, a, b) for k in ("rgb", "proprio", "tactile")}
    if saliency_source == "nodes":
        from rgbs_jax.data.lerobot import node_contacts, task_chain  # pylint: disable=import-outside-toplevel

        contacts = node_contacts(task_chain(schema.task), steps["proprio"], steps["tactile"])
    else:
        contacts = {k: reader.rows(k, a, b) for k in ("contact_pos", "contact_mag", "contact_mask")}
    meta = reader.load(keys=()).episodes
    cams = {k: meta[k][episode] for k in ("K", "R", "t")}
    cfg = SaliencyConfig() if saliency_config is None else saliency_config
    sal = episode_saliency(contacts, cams, cfg, schema.image_size[0])
    correction = reader.rows("correction", a, b) if "correction" in schema.step_keys else None  # (N,) uint8
    caps = episode_captions(
        schema.task, episode, int(meta["seed"][episode]), saliency_source, steps["tactile"], correction, every
    )
    frames = episode_frames(steps["rgb"][::every], sal[::every], caps)
    return write_mp4(out, frames, fps=rc.CONTROL_HZ / every)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rgbs_jax.data.viewer", description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", required=True, help="our dataset (zarr directory)")
    p.add_argument("--episodes", type=int, nargs="+", default=[0], help="episode indices (default 0)")
    p.add_argument(
        "--saliency-source",
        choices=SOURCES,
        default="contacts",
        help="render from the dense contacts (default) or from the 44 FK-placed tactile nodes",
    )
    p.add_argument("--saliency-mode", choices=("force", "binary"), help="saliency rendering (default: force)")
    p.add_argument("--run", help="take the SaliencyConfig from this run's config.json")
    p.add_argument("--every", type=int, default=1, help="show every k-th frame (video at 20 / k fps)")
    p.add_argument(
        "--out", required=True, help="output: a .mp4 file for one episode, else a directory (episode_<i>.mp4 in it)"
    )
    a = p.parse_args(argv)
    from rgbs_jax.saliency.config import SaliencyConfig  # pylint: disable=import-outside-toplevel

    try:
        cfg = SaliencyConfig()
        if a.run is not None:
            from rgbs_jax.config import TrainConfig, resolve_stored  # pylint: disable=import-outside-toplevel

            with open(os.path.join(a.run, "config.json")) as f:
                cfg = TrainConfig.from_dict(resolve_stored(json.load(f))).saliency
        if a.saliency_mode is not None:
            cfg = dataclasses.replace(cfg, mode=a.saliency_mode)
        reader = storage.DatasetReader(a.dataset)
        single = str(a.out).endswith(".mp4")
        if single and len(a.episodes) != 1:
            raise ValueError(f"--out {a.out} names one file but --episodes gives {len(a.episodes)}: pass a directory")
        if not single:
            os.makedirs(a.out, exist_ok=True)
        for e in a.episodes:
            out = a.out if single else os.path.join(a.out, f"episode_{e}.mp4")
            path = episode_video(
                a.dataset, e, out, saliency_source=a.saliency_source, saliency_config=cfg, every=a.every, reader=reader
            )
            print(f"wrote {path}")
    except (ValueError, FileNotFoundError, KeyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
