"""The whole dataset in device memory, and pure window sampling inside jit.

Window arithmetic (diffusion_policy's SequenceSampler, sequence_length = horizon). Episode e holds
global frames [s_e, s_e + L_e). With pad_before = T_o - 1 and pad_after = n_action_steps - 1, its
windows start at every relative index

    i in [-pad_before, L_e - horizon + pad_after]      (inclusive; no window if that is empty,
                                                         i.e. if L_e < horizon - pad_before - pad_after)

and window position j = 0 .. horizon-1 reads global frame

    clip(s_e + i + j, s_e, s_e + L_e - 1)              (edge frames repeated at both ends)

which is exactly diffusion_policy's buffer_start/end + sample_start/end padding. Observations are
positions 0 .. T_o-1 (steps t - T_o + 1 .. t, where t = i + T_o - 1 is the "current" step) and the
action target is all `horizon` positions; the policy executes positions T_o-1 .. T_o-2+n_action_steps.
`is_pad` marks positions whose unclipped index s_e + i + j lies outside the episode.

Sampling draws windows uniformly with replacement (diffusion_policy shuffles without replacement
per epoch; over 120K steps the difference is immaterial, and this keeps the step pure).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from rgbs_jax.data import storage
from rgbs_jax.data.normalizer import Normalizer

OBS_KEYS = ("rgb", "proprio", "tactile", "contact_pos", "contact_force", "contact_mag", "contact_mask")


def window_indices(
    episode_ends: np.ndarray, horizon: int, pad_before: int, pad_after: int
) -> tuple[np.ndarray, np.ndarray]:
    """All windows of a dataset (module docstring).

    Args:
      episode_ends: (E,) cumulative episode ends.
      horizon: window length.
      pad_before, pad_after: frames a window may extend before / after its episode.

    Returns:
      (window_episode (W,) int32, window_start (W,) int32): the episode of each window and the
      global index s_e + i of its first position (may precede s_e by up to pad_before).
    """
    ends = np.asarray(episode_ends, dtype=np.int64)
    starts = np.concatenate([[0], ends[:-1]])
    episode, first = [], []
    for e, (s, t) in enumerate(zip(starts, ends)):
        rel = np.arange(-pad_before, (t - s) - horizon + pad_after + 1)
        episode.append(np.full(rel.shape, e))
        first.append(s + rel)
    cat = lambda xs: np.concatenate(xs).astype(np.int32) if xs else np.zeros((0,), np.int32)  # noqa: E731
    return cat(episode), cat(first)


def split_episodes(num_episodes: int, val_ratio: float, seed: int = 42) -> tuple[np.ndarray, np.ndarray]:
    """Random (train_ids, val_ids) episode split; at least one train episode, val may be empty."""
    if not 0 <= val_ratio < 1:
        raise ValueError(f"val_ratio must be in [0, 1), got {val_ratio}")
    n_val = min(int(round(num_episodes * val_ratio)), num_episodes - 1)
    perm = np.random.default_rng(seed).permutation(num_episodes)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


@struct.dataclass
class DeviceDataset:
    """Frames and index tables on device.

    Attributes:
      data: {key: (N, ...)} of the selected storage.STEP_KEYS, dtypes as on disk (rgb uint8).
      episode_start, episode_end: (E,) int32 global frame range of each episode.
      K, R: (E, C, 3, 3) float32; t: (E, C, 3) float32 — each episode's cameras.
      seed: (E,) int32 collection seed of each episode (low 31 bits).
      window_episode, window_start: (W,) int32 (see `window_indices`).
      n_obs_steps, horizon, n_action_steps: window geometry (static).
    """

    data: dict[str, jax.Array]
    episode_start: jax.Array
    episode_end: jax.Array
    K: jax.Array
    R: jax.Array
    t: jax.Array
    seed: jax.Array
    window_episode: jax.Array
    window_start: jax.Array
    n_obs_steps: int = struct.field(pytree_node=False, default=5)
    horizon: int = struct.field(pytree_node=False, default=24)
    n_action_steps: int = struct.field(pytree_node=False, default=16)

    @property
    def num_windows(self) -> int:
        return int(self.window_start.shape[0])

    @property
    def num_frames(self) -> int:
        return int(next(iter(self.data.values())).shape[0])

    @property
    def num_episodes(self) -> int:
        return int(self.episode_start.shape[0])

    def nbytes(self) -> dict[str, int]:
        """Device bytes per array ("data/<key>", "index" for all tables)."""
        out = {f"data/{k}": int(v.size) * v.dtype.itemsize for k, v in self.data.items()}
        tables = (
            self.episode_start,
            self.episode_end,
            self.K,
            self.R,
            self.t,
            self.seed,
            self.window_episode,
            self.window_start,
        )
        out["index"] = sum(int(a.size) * a.dtype.itemsize for a in tables)
        return out

    def describe(self) -> str:
        """Human-readable footprint: arrays, shapes, bytes, windows."""
        nb = self.nbytes()
        lines = [
            f"DeviceDataset: {self.num_episodes} episodes, {self.num_frames} frames, {self.num_windows} windows "
            f"(T_o={self.n_obs_steps}, horizon={self.horizon}, n_action_steps={self.n_action_steps})"
        ]
        for k, v in self.data.items():
            lines.append(f"  data/{k:<14s} {str(tuple(v.shape)):<24s} {str(v.dtype):<8s} {_fmt_bytes(nb['data/' + k])}")
        lines.append(f"  {'index tables':<19s} {'':<24s} {'':<8s} {_fmt_bytes(nb['index'])}")
        lines.append(f"  total device memory {_fmt_bytes(sum(nb.values()))}")
        return "\n".join(lines)


def _fmt_bytes(n: int) -> str:
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.2f} {unit}"
    return f"{n} B"


def estimate_footprint(schema: storage.DatasetSchema, num_frames: int, keys: Sequence[str] | None = None) -> int:
    """Device bytes of the frames of a dataset (without the small index tables).

    At the paper's size (20212 frames, 2 cameras of 224x224x3 uint8, P contacts) rgb alone is
    20212 * 2 * 224 * 224 * 3 = 6.08 GB.
    """
    spec = schema.step_spec()
    keys = storage.STEP_KEYS if keys is None else keys
    return int(sum(num_frames * int(np.prod(spec[k][0])) * spec[k][1].itemsize for k in keys))


def make_device_dataset(
    dataset: storage.Dataset,
    n_obs_steps: int = 5,
    horizon: int = 24,
    n_action_steps: int = 16,
    episodes: Sequence[int] | None = None,
    keys: Sequence[str] | None = None,
    device: Any = None,
    pad_after: int | None = None,
) -> DeviceDataset:
    """Copies (a selection of) a host dataset to device and builds the window tables.

    Args:
      dataset: from storage.load_dataset.
      n_obs_steps: T_o (5); pad_before = T_o - 1.
      horizon: action steps per window (24).
      n_action_steps: actions executed per chunk (16); the default pad_after is n_action_steps - 1.
      episodes: episode indices to include (e.g. a train split); all by default.
      keys: data keys to put on device (must include "action"); all by default.
      device: jax device (default device if None).
      pad_after: frames a window may extend after its episode; None: n_action_steps - 1
        (diffusion_policy's). ACT takes horizon - 1 (the original ACT and LeRobot's: every frame
        is an observed step, the chunk past the episode's end padded and masked by `is_pad`);
        at most horizon - 1.
    """
    if not isinstance(dataset, storage.Dataset):
        raise TypeError(f"dataset must be a storage.Dataset, got {type(dataset).__name__}")
    for name, v in (("n_obs_steps", n_obs_steps), ("horizon", horizon), ("n_action_steps", n_action_steps)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{name} must be a positive int, got {v!r}")
    if horizon < n_obs_steps + n_action_steps - 1:
        raise ValueError(
            f"horizon must be >= n_obs_steps + n_action_steps - 1 (executed actions lie in the window), "
            f"got {horizon=}, {n_obs_steps=}, {n_action_steps=}"
        )
    if pad_after is None:
        pad_after = n_action_steps - 1
    elif (
        not isinstance(pad_after, (int, np.integer)) or isinstance(pad_after, bool) or not 0 <= pad_after <= horizon - 1
    ):
        raise ValueError(f"pad_after must be an int in [0, horizon - 1 = {horizon - 1}], got {pad_after!r}")
    keys = tuple(dataset.data) if keys is None else tuple(keys)
    unknown = [k for k in keys if k not in dataset.data]
    if unknown or "action" not in keys:
        raise ValueError(f"keys must include 'action' and be among {list(dataset.data)}; got {list(keys)}")
    n_ep = dataset.num_episodes
    ids = np.arange(n_ep) if episodes is None else np.asarray(episodes, dtype=np.int64).reshape(-1)
    if ids.size == 0 or ids.min() < 0 or ids.max() >= n_ep or np.unique(ids).size != ids.size:
        raise ValueError(f"episodes must be distinct indices in [0, {n_ep}), got {ids.tolist()}")
    starts, ends = dataset.episode_starts[ids], dataset.episode_ends[ids]
    frames = np.concatenate([np.arange(a, b) for a, b in zip(starts, ends)])
    new_ends = np.cumsum(ends - starts)
    win_ep, win_start = window_indices(new_ends, horizon, n_obs_steps - 1, pad_after)
    if win_ep.size == 0:
        raise ValueError(
            f"no windows: every selected episode is shorter than horizon - pad_before - pad_after = "
            f"{horizon - n_obs_steps - pad_after + 1} frames (lengths {(ends - starts).tolist()})"
        )
    contiguous = np.array_equal(frames, np.arange(frames.size))
    put = lambda x: jax.device_put(x, device)  # noqa: E731
    data = {k: put(dataset.data[k][: frames.size] if contiguous else dataset.data[k][frames]) for k in keys}
    ep = dataset.episodes
    return DeviceDataset(
        data=data,
        episode_start=put(np.concatenate([[0], new_ends[:-1]]).astype(np.int32)),
        episode_end=put(new_ends.astype(np.int32)),
        K=put(ep["K"][ids].astype(np.float32)),
        R=put(ep["R"][ids].astype(np.float32)),
        t=put(ep["t"][ids].astype(np.float32)),
        seed=put((ep["seed"][ids] & 0x7FFFFFFF).astype(np.int32)),
        window_episode=put(win_ep),
        window_start=put(win_start),
        n_obs_steps=int(n_obs_steps),
        horizon=int(horizon),
        n_action_steps=int(n_action_steps),
    )


def gather_windows(dd: DeviceDataset, window_ids: jax.Array, normalizer: Normalizer | None = None) -> dict:
    """The batch of the given windows (pure; jit with `dd` as an argument).

    Args:
      dd: the device dataset.
      window_ids: (B,) int indices into the window table.
      normalizer: if given, every obs key and "action" it holds is normalized to [-1, 1].

    Returns a dict:
      "obs": {"rgb": (B, T_o, C, H, W, 3) float32 in [0, 1], "proprio": (B, T_o, 22),
              "tactile": (B, T_o, 44), "contact_pos", "contact_force": (B, T_o, P, 3),
              "contact_mag": (B, T_o, P), "contact_mask": (B, T_o, P) bool}   (keys on device)
      "action": (B, horizon, 22), "is_pad": (B, horizon) bool,
      "camera": {"K": (B, C, 3, 3), "R": (B, C, 3, 3), "t": (B, C, 3)} of each window's episode,
      "episode": (B,) int32 episode index (in dd), "step": (B,) int32 current step t in the episode.
    """
    e = dd.window_episode[window_ids]
    s, end = dd.episode_start[e], dd.episode_end[e]
    pos = dd.window_start[window_ids][:, None] + jnp.arange(dd.horizon, dtype=jnp.int32)[None]  # (B, horizon)
    frames = jnp.clip(pos, s[:, None], end[:, None] - 1)
    obs_frames = frames[:, : dd.n_obs_steps]  # (B, T_o)
    obs = {}
    for key in OBS_KEYS:
        if key in dd.data:
            x = dd.data[key][obs_frames]
            obs[key] = x.astype(jnp.float32) / 255.0 if key == "rgb" else x
    action = dd.data["action"][frames]
    if normalizer is not None:
        obs = {k: normalizer.normalize(k, v) if k in normalizer.stats else v for k, v in obs.items()}
        if "action" in normalizer.stats:
            action = normalizer.normalize("action", action)
    return {
        "obs": obs,
        "action": action,
        "is_pad": (pos < s[:, None]) | (pos >= end[:, None]),
        "camera": {"K": dd.K[e], "R": dd.R[e], "t": dd.t[e]},
        "episode": e,
        "step": pos[:, dd.n_obs_steps - 1] - s,
    }


def sample_batch(dd: DeviceDataset, rng: jax.Array, batch_size: int, normalizer: Normalizer | None = None) -> dict:
    """`batch_size` windows drawn uniformly with replacement (see gather_windows for the batch).

    Pure: `jax.jit(sample_batch, static_argnames="batch_size")`.
    """
    ids = jax.random.randint(rng, (batch_size,), 0, dd.window_start.shape[0])
    return gather_windows(dd, ids, normalizer)
