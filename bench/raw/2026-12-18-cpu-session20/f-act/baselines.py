"""Trivial predictors of the demonstrations' actions (normalized units, as val/open_loop_mae_*):
the mean action, and "hold": every action of the window = the previous step's action (a copy of
the current joint targets, what a single-step policy can get by echoing its proprioception).

    PYTHONPATH=$PWD python bench/raw/2026-12-18-cpu-session20/f-act/baselines.py DATASET
"""
import sys

import numpy as np

from rgbs_jax.data import storage
from rgbs_jax.data.normalizer import fit_normalizer

ds = storage.load_dataset(sys.argv[1])
norm = fit_normalizer(ds.data, keys=("action",))
a = np.asarray(norm.normalize("action", ds.data["action"]))
mean = a.mean(0)
starts, ends = ds.episode_starts, ds.episode_ends
for h in (1, 8, 16):
    hold, mae_mean = [], []
    for s, e in zip(starts, ends):
        ep = a[s:e]
        for t in range(1, len(ep)):
            win = ep[np.clip(np.arange(t, t + h), 0, len(ep) - 1)]
            hold.append(np.abs(win - ep[t - 1]).mean())
            mae_mean.append(np.abs(win - mean).mean())
    print(f"horizon {h:2d}: hold-previous-action MAE {np.mean(hold):.4f}, mean-action MAE {np.mean(mae_mean):.4f}")
print("episodes", len(starts), "frames", len(a), "lengths", (ends - starts).min(), (ends - starts).max())
