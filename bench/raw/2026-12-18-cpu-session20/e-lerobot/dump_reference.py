"""Our venv: the arrays of a zarr dataset as an .npz, the reference for lerobot_reader_check.py.

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session20/e-lerobot/dump_reference.py DATASET.zarr OUT.npz
"""
import sys

import numpy as np

from rgbs_jax.data.storage import load_dataset

ds = load_dataset(sys.argv[1], keys=("rgb", "proprio", "action", "tactile"))
np.savez(sys.argv[2], episode_ends=ds.episode_ends, camera_names=np.asarray(ds.schema.camera_names),
         fps=ds.schema.control_hz, **ds.data)
print(f"{sys.argv[2]}: {ds.num_episodes} episodes, {ds.num_frames} frames")
