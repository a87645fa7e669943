"""Tiny training runs for the before/after checks of the training package split.

    python tiny_run.py full  OUT   # 20 steps from scratch -> OUT/runs/full/metrics.csv
    python tiny_run.py half  OUT   # the same config stopped after 10 steps (checkpoint at 10)
    python tiny_run.py resume OUT  # continue OUT/runs/half to step 20
Dataset: OUT/ds/demos.zarr (written by write_dataset when missing)."""
import os, sys
sys.path.insert(0, os.path.join(os.getcwd(), "tests", "train"))
from rgbs_train_testutil import tiny_cfg, write_dataset
from rgbs_jax import train as T

mode, out = sys.argv[1], sys.argv[2]
ds = os.path.join(out, "ds", "demos.zarr")
if not os.path.exists(ds):
    write_dataset(ds)
name = {"full": "full", "half": "half", "resume": "half"}[mode]
cfg = tiny_cfg(os.path.join(out, "runs"), ds, "train.steps=20", "train.save_every=10", "train.log_every=1",
               "train.open_loop_every=10", "train.open_loop_windows=8", name=name)
r = T.train(cfg, stop_after=10 if mode == "half" else None, run_eval=False, export=False, progress=False)
print(r)
