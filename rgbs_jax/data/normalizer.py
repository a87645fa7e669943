"""Per-dimension min-max normalization to [-1, 1] (state, action, tactile), as diffusion_policy.

For a column with minimum m and maximum M over the training frames:

    scale = 2 / (M - m),  offset = -1 - scale * m       (M - m >= range_eps)
    scale = 1,            offset = -m                   (M - m <  range_eps: constant column)

    normalize(x) = x * scale + offset,   unnormalize(y) = (y - offset) / scale

so m -> -1, M -> +1, and a constant column maps to exactly 0 and back to exactly m. With
`fit_normalizer(..., min_range={key: r})` the [m, M] of each column of `key` is first widened about
its centre to at least r (the training job does this for proprioception and touch, so that an
observation column that barely varies in the demonstrations is not scaled up by ~1000x); the
widened m, M are what is stored. A Normalizer is
a pytree (its arrays are leaves), so `normalize` / `unnormalize` are pure and can be called inside
jit; it serialises to a JSON-able dict (`to_dict` / `from_dict`) stored next to every checkpoint and
in the dataset (`save_normalizer` -> the attributes of the zarr group meta/normalizer).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from rgbs_jax.data import storage

DEFAULT_KEYS = ("proprio", "action", "tactile")
NORMALIZER_FORMAT = "rgbs_jax.normalizer"
NORMALIZER_VERSION = 1
_GROUP = "meta/normalizer"


@struct.dataclass
class Normalizer:
    """Min-max normalizer of named arrays to [-1, 1] along their last axis.

    Attributes:
      stats: {key: {"min", "max", "scale", "offset"}}, each (D_key,) float32.
      range_eps: columns with max - min below this are treated as constant (static).
    """

    stats: dict[str, dict[str, jax.Array]]
    range_eps: float = struct.field(pytree_node=False, default=1e-4)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(self.stats)

    def _get(self, key: str, x) -> dict[str, jax.Array]:
        if key not in self.stats:
            raise KeyError(f"normalizer has no key {key!r}; keys are {list(self.stats)}")
        s = self.stats[key]
        if jnp.shape(x)[-1:] != s["scale"].shape:
            raise ValueError(f"normalize({key!r}): x must have shape (..., {s['scale'].shape[0]}), got {jnp.shape(x)}")
        return s

    def normalize(self, key: str, x: jax.Array) -> jax.Array:
        """x (..., D) in data units -> (..., D) with the fitted range mapped to [-1, 1]."""
        s = self._get(key, x)
        return x * s["scale"] + s["offset"]

    def unnormalize(self, key: str, x: jax.Array) -> jax.Array:
        """Inverse of `normalize`: (..., D) in [-1, 1] -> data units."""
        s = self._get(key, x)
        return (x - s["offset"]) / s["scale"]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (floats are the exact float32 min/max values)."""
        return {
            "format": NORMALIZER_FORMAT,
            "version": NORMALIZER_VERSION,
            "range_eps": float(self.range_eps),
            "stats": {
                k: {"min": np.asarray(v["min"], np.float64).tolist(), "max": np.asarray(v["max"], np.float64).tolist()}
                for k, v in self.stats.items()
            },
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Normalizer:
        if d.get("format") != NORMALIZER_FORMAT or d.get("version") != NORMALIZER_VERSION:
            raise ValueError(
                f"not a normalizer dict of format {NORMALIZER_FORMAT!r} v{NORMALIZER_VERSION}: "
                f"format={d.get('format')!r}, version={d.get('version')!r}"
            )
        stats = {k: (np.asarray(v["min"], np.float32), np.asarray(v["max"], np.float32)) for k, v in d["stats"].items()}
        return _from_min_max(stats, float(d["range_eps"]))


def _from_min_max(stats: Mapping[str, tuple[np.ndarray, np.ndarray]], range_eps: float) -> Normalizer:
    out = {}
    for key, (lo, hi) in stats.items():
        lo64, hi64 = lo.astype(np.float64), hi.astype(np.float64)
        rng = hi64 - lo64
        const = rng < range_eps
        scale = np.where(const, 1.0, 2.0 / np.where(const, 1.0, rng))
        offset = np.where(const, -lo64, -1.0 - scale * lo64)
        out[key] = {
            "min": jnp.asarray(lo, jnp.float32),
            "max": jnp.asarray(hi, jnp.float32),
            "scale": jnp.asarray(scale, jnp.float32),
            "offset": jnp.asarray(offset, jnp.float32),
        }
    return Normalizer(stats=out, range_eps=range_eps)


def fit_normalizer(
    dataset: storage.Dataset | Mapping[str, Any],
    keys: Sequence[str] = DEFAULT_KEYS,
    range_eps: float = 1e-4,
    min_range: Mapping[str, float] | None = None,
) -> Normalizer:
    """Fits per-dimension min/max over all frames.

    Args:
      dataset: a storage.Dataset (its `data`) or a mapping {key: array (N, ..., D)}; statistics are
        taken over every axis but the last.
      keys: which arrays to fit.
      range_eps: columns with max - min < range_eps are treated as constant.
      min_range: {key: r}: the [min, max] of each column of `key` is widened symmetrically about
        its centre to at least r (in the data's units) before the scale is taken, constant
        columns included. Use it for observations: a joint that barely moves in the
        demonstrations (range 6e-4 rad) would otherwise get a scale of ~3500, so a 0.02 rad
        deviation in closed loop reaches the policy as an input of ~70.

    Raises:
      ValueError: a non-finite value (names the key and the dimension), an empty array, or a key
        that is missing.
    """
    data = dataset.data if isinstance(dataset, storage.Dataset) else dataset
    if not isinstance(data, Mapping):
        raise TypeError(f"dataset must be a storage.Dataset or a dict of arrays, got {type(dataset).__name__}")
    if not (isinstance(range_eps, (int, float)) and range_eps >= 0):
        raise ValueError(f"range_eps must be a number >= 0, got {range_eps!r}")
    stats = {}
    for key in keys:
        if key not in data:
            raise ValueError(f"fit_normalizer: dataset has no key {key!r}; keys are {list(data)}")
        x = np.asarray(data[key])
        if x.ndim < 2 or x.shape[0] == 0 or not np.issubdtype(x.dtype, np.floating):
            raise ValueError(
                f"fit_normalizer: {key!r} must be a non-empty float array (N, ..., D), got {x.shape} {x.dtype}"
            )
        x = x.reshape(-1, x.shape[-1])
        finite = np.isfinite(x)
        if not finite.all():
            dim = int(np.argwhere(~finite.all(axis=0))[0, 0])
            row = int(np.argwhere(~finite[:, dim])[0, 0])
            raise ValueError(
                f"fit_normalizer: {key!r} dimension {dim} has non-finite value {x[row, dim]} (frame {row})"
            )
        lo, hi = x.min(axis=0).astype(np.float64), x.max(axis=0).astype(np.float64)
        r = (min_range or {}).get(key)
        if r is not None:
            if not (isinstance(r, (int, float)) and not isinstance(r, bool) and r >= 0):
                raise ValueError(f"fit_normalizer: min_range[{key!r}] must be a number >= 0, got {r!r}")
            half = np.maximum(0.5 * (hi - lo), 0.5 * r)
            centre = 0.5 * (hi + lo)
            lo, hi = centre - half, centre + half
        stats[key] = (lo.astype(np.float32), hi.astype(np.float32))
    unknown = sorted(set(min_range or {}) - set(keys))
    if unknown:
        raise ValueError(f"fit_normalizer: min_range names keys {unknown} that are not fitted ({list(keys)})")
    return _from_min_max(stats, float(range_eps))


def save_normalizer(path: str | os.PathLike, normalizer: Normalizer) -> None:
    """Stores `normalizer` in the dataset at `path` (group meta/normalizer, atomic write).

    The dataset's committed frame count is recorded so that `load_normalizer` can refuse a
    normalizer that predates later appends.
    """
    reader = storage.DatasetReader(path)
    attrs = {"normalizer": normalizer.to_dict(), "num_frames": reader.num_frames, "num_episodes": reader.num_episodes}
    storage._write_group_attrs(reader.path, _GROUP, attrs)


def load_normalizer(path: str | os.PathLike) -> Normalizer:
    """Loads the normalizer stored by `save_normalizer`.

    Raises:
      FileNotFoundError: none stored.
      ValueError: episodes were appended after it was fitted (refit it).
    """
    reader = storage.DatasetReader(path)
    try:
        attrs = storage._read_group_attrs(reader.path, _GROUP)
    except FileNotFoundError:
        raise FileNotFoundError(f"dataset {reader.path} has no stored normalizer ({_GROUP})") from None
    if (attrs["num_frames"], attrs["num_episodes"]) != (reader.num_frames, reader.num_episodes):
        raise ValueError(
            f"normalizer in {reader.path} was fitted on {attrs['num_episodes']} episodes / {attrs['num_frames']} "
            f"frames but the dataset now has {reader.num_episodes} / {reader.num_frames}: refit it"
        )
    return Normalizer.from_dict(attrs["normalizer"])
