"""Demonstration data: the dataset on disk, normalizer, in-jit loader and image augmentation.

Modules: `storage` (zarr store, DatasetWriter/DatasetReader), `normalizer` (min-max to [-1, 1]),
`loader` (DeviceDataset, sample_batch), `augment` (aligned RGB + saliency crop/shift, random erasing of the RGB),
`lerobot` (LeRobot v3 export / import: `python -m rgbs_jax.data.lerobot`, docs/lerobot.md);
`python -m rgbs_jax.bench.data` times sampling and writing against baselines.
Names are imported lazily so that `storage` alone (used by collection workers) does not import JAX.
"""

import importlib

_EXPORTS = {
    "storage": (
        "DatasetSchema",
        "DatasetWriter",
        "DatasetReader",
        "Dataset",
        "load_dataset",
        "STEP_KEYS",
        "EPISODE_KEYS",
    ),
    "normalizer": ("Normalizer", "fit_normalizer", "save_normalizer", "load_normalizer"),
    "loader": (
        "DeviceDataset",
        "make_device_dataset",
        "sample_batch",
        "gather_windows",
        "window_indices",
        "split_episodes",
        "estimate_footprint",
    ),
    "augment": ("AugmentConfig", "augment_images", "crop_size", "erase_images"),
}
_WHERE = {name: mod for mod, names in _EXPORTS.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
