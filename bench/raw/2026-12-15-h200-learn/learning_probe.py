"""Archived one-off probe (session 4): its output here (act.log) was made at commit 2f04e18, from bench/learning_probe.py; the package has changed since.

Probe: how many steps and which optimiser settings each head needs to learn a few recorded windows.

    PYTHONPATH=. python bench/raw/2026-12-15-h200-learn/learning_probe.py      # prints one ROW json line per variant

Trains the tiny CPU-preset policies (RGB-S fusion, 40 px) on the synthetic 2-episode dataset of
tests/train/rgbs_train_testutil.py for each variant below and prints the open-loop action error of
the EMA weights on 32 training windows beside the mean-action predictor's. Its H200 output
(bench/raw/2026-12-15-h200-learn/act.log) holds the first four ACT variants, the rest cut by that
run's time limit; they chose the ACT recipe of tests/train/test_learning.py.
"""
import csv
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, "tests/train")
from rgbs_train_testutil import tiny_cfg, write_dataset

from rgbs_jax import train as T

d = tempfile.mkdtemp()
ds = str(write_dataset(os.path.join(d, "ds.zarr"), image_size=40, episodes=2, length=12))
V = [("act", ["optim.lr=1e-3"], 300), ("act", ["optim.lr=1e-3"], 1000), ("act", ["optim.lr=3e-4"], 1000),
     ("act", ["optim.lr=1e-3", "optim.grad_clip=1.0"], 1000), ("act", ["optim.lr=1e-3", "policy.head_config.dropout=0.0"], 1000),
     ("act", ["optim.lr=1e-3", "policy.head_config.kl_weight=0.0"], 300),
     ("act", ["optim.lr=1e-3", "policy.head_config.use_vae=false"], 300),
     ("dp", ["optim.lr=1e-3", "policy.head_config.prediction_type=epsilon"], 300),
     ("dp", ["optim.lr=1e-3", "policy.head_config.prediction_type=epsilon"], 1000),
     ("dp", ["optim.lr=1e-3", "policy.head_config.prediction_type=epsilon", "policy.head_config.down_dims=[64,128,256]"], 1000),
     ("dp", ["optim.lr=1e-3"], 300)]
for i, (head, extra, steps) in enumerate(V):
    t0 = time.time()
    cfg = tiny_cfg(d, ds, f"train.steps={steps}", "train.batch_size=16", f"train.log_every={steps//3}", f"train.save_every={steps}",
                   f"train.open_loop_every={steps}", "train.open_loop_windows=32", "data.val_episodes=0",
                   "optim.warmup_steps=30", "optim.ema_decay=0.99", *extra, head=head, fusion="rgbs", image_size=40, name=f"v{i}")
    T.train(cfg, run_eval=False, export=False, progress=False)
    rows = list(csv.DictReader(open(os.path.join(cfg.run_dir, "metrics.csv"))))
    r = rows[-1]
    print("ROW", json.dumps({"head": head, "extra": extra, "steps": steps, "s": round(time.time()-t0,1), "loss": [x["train/loss_mean"][:6] for x in rows],
          "ol": r["val/open_loop_mae_train"][:6], "mean": r["val/mean_action_mae_train"][:6]}), flush=True)
